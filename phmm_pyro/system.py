"""The trained system: sentence + environment -> trajectory, trajectory -> sentence.

:class:`MotionLanguageSystem` bundles the primitive library (invariant encoder, tHMMs,
PHMMs, dependency model), the motion-language model and the bigram model. It is trained
with :meth:`MotionLanguageSystem.fit`, saved to one safetensors file with :meth:`save`
(tensors plus JSON metadata: format version, the resolved config, library versions,
vocabulary; written atomically) and read back with :meth:`load`, which validates the
version and every shape and never executes anything from the file.
"""

from __future__ import annotations

import json
import os
import platform
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from . import __version__
from ._io import atomic_write
from .data import DemonstrationSet
from .describe import Description, describe_motion
from .invariants import encode
from .language import BigramModel, make_language_model
from .language.motion_language import Recognition
from .library import PrimitiveLibrary, fit_library
from .serialization import (
    ModelFileError,
    bigram_from_state,
    bigram_state,
    dependency_from_state,
    dependency_state,
    encoder_from_state,
    encoder_state,
    language_from_state,
    language_state,
    phmm_from_state,
    phmm_state,
)

__all__ = ["FORMAT", "FORMAT_VERSION", "GenerationResult", "ModelFileError",
           "MotionLanguageSystem"]

FORMAT = "phmm-pyro-model"
FORMAT_VERSION = 2  # 2: each class's state_dict (tHMM settings include the E-step backend)


@dataclass
class GenerationResult:
    """The answer to "sentence + environment -> trajectory".

    Attributes
    ----------
    primitive : str
        The motion primitive the sentence names.
    probability : float
        Its posterior probability under the motion-language model.
    duration : float
        Seconds.
    unknown_words : tuple of str
        Words of the sentence outside the vocabulary (ignored).
    trajectory : DataFrame
        Columns t, x, y, speed, curvature (3-D models: t, x, y, z, speed).
    theta : ndarray
        The parameter vector used (word vector, environment features).
    extrapolated : list of str
        Components of theta outside their training range.
    recognition : Recognition
        All primitives ranked.
    """

    primitive: str
    probability: float
    duration: float
    unknown_words: tuple
    trajectory: pd.DataFrame
    theta: np.ndarray
    extrapolated: list
    recognition: Recognition = field(repr=False)


def _curvature(t, xy):
    return encode(t, xy, "curvature", smoothing=None, moving_fraction=0.0).feature


def _check_targets(node, where="config"):
    """Refuse any ``_target_`` outside the library: nothing from a file is instantiated,
    and a file that names one is not a file this library wrote."""
    if isinstance(node, Mapping):
        for k, v in node.items():
            if k == "_target_" and not (isinstance(v, str) and v.startswith("phmm_pyro.")):
                raise ModelFileError(f"{where}: refusing _target_ {v!r} (only phmm_pyro.* "
                                     "targets may appear in a model file, and none is run)")
            _check_targets(v, f"{where}.{k}")
    elif isinstance(node, list):
        for i, v in enumerate(node):
            _check_targets(v, f"{where}[{i}]")


class MotionLanguageSystem:
    """The whole trained pipeline (usable without Hydra)."""

    def __init__(self, library: PrimitiveLibrary, language_model, bigram: BigramModel,
                 training_sentences: Mapping[str, Sequence[str]], config: Mapping | None = None,
                 env_ranges: Mapping[str, tuple] | None = None):
        self.library = library
        self.language_model = language_model
        self.bigram = bigram
        self.training_sentences = {k: list(v) for k, v in training_sentences.items()}
        self.config = dict(config or {})
        self.env_ranges = dict(env_ranges or {})

    # Training ---------------------------------------------------------------------------------
    @classmethod
    def fit(cls, dataset: DemonstrationSet, features="heading", n_states: int = 8,
            time_axis: str = "phase", dependency="gmm", sharing: str = "shared",
            holdout: Sequence[str] = (), language="latent",
            dependency_kwargs: Mapping | None = None, language_kwargs: Mapping | None = None,
            thmm_kwargs: Mapping | None = None, phmm_kwargs: Mapping | None = None,
            config: Mapping | None = None) -> MotionLanguageSystem:
        """Train every component from demonstrations.

        ``features``: a feature name or an :class:`~phmm_pyro.invariants.InvariantEncoder`;
        ``dependency`` and ``language``: a name or a factory of a new unfitted model.
        """
        if not isinstance(dataset, DemonstrationSet):
            raise TypeError(f"expected a DemonstrationSet, got {type(dataset).__name__}")
        lib = fit_library(dataset, features=features, n_states=n_states, time_axis=time_axis,
                          dependency=dependency, sharing=sharing, holdout=holdout,
                          thmm_kwargs=thmm_kwargs, phmm_kwargs=phmm_kwargs,
                          dependency_kwargs=dependency_kwargs)
        lm = (make_language_model(language, **(language_kwargs or {})) if isinstance(
            language, str) else language()).fit([d.primitive for d in dataset],
                                                dataset.sentences)
        bigram = BigramModel().fit(dataset.sentences)
        sentences = {p: [d.sentence for d in dataset.by_primitive(p)]
                     for p in dataset.primitives}
        ranges = {e: (min(d.env[e] for d in dataset), max(d.env[e] for d in dataset))
                  for e in dataset.env_names}
        return cls(lib, lm, bigram, sentences, config, ranges)

    @property
    def primitives(self) -> tuple:
        return self.library.primitives

    @property
    def env_names(self) -> tuple:
        return self.library.env_names

    # Sentence -> motion -----------------------------------------------------------------------
    def generate(self, sentence: str, env: Mapping[str, float] | None = None,
                 primitive: str | None = None) -> GenerationResult:
        """Choose the primitive the sentence names and generate its trajectory for ``env``.

        Raises ``TypeError`` / ``ValueError`` for non-text, empty or wordless sentences and
        for missing, unknown or non-finite environment features.
        """
        env = dict(env or {})
        recog = self.language_model.recognize(sentence)
        theta, unknown = self.library.theta(sentence, env)
        prim = primitive or recog.best
        return self._result(recog, self.library.generate(prim, theta), theta, unknown)

    def generate_batch(self, queries: Sequence[tuple[str, Mapping[str, float]]]) -> list:
        """Many ``(sentence, env)`` queries; each primitive's parameters in one batch."""
        prepared = []
        for sentence, env in queries:
            recog = self.language_model.recognize(sentence)
            theta, unknown = self.library.theta(sentence, dict(env))
            prepared.append((recog, theta, unknown))
        out = [None] * len(prepared)
        by_prim = {}
        for i, (recog, _, _) in enumerate(prepared):
            by_prim.setdefault(recog.best, []).append(i)
        for prim, idx in by_prim.items():
            motions = self.library.generate_many(prim, np.array([prepared[i][1] for i in idx]))
            for i, motion in zip(idx, motions, strict=True):
                recog, theta, unknown = prepared[i]
                out[i] = self._result(recog, motion, theta, unknown)
        return out

    @staticmethod
    def _result(recog, motion, theta, unknown) -> GenerationResult:
        pos_cols = ["x", "y", "z"] if "z" in motion.trajectory.columns else ["x", "y"]
        traj = motion.trajectory[["t", *pos_cols, "speed"]].copy()
        if len(pos_cols) == 2:
            traj["curvature"] = _curvature(traj["t"].to_numpy(), motion.xy)
        prob = float(recog.probabilities[list(recog.symbols).index(motion.primitive)])
        return GenerationResult(motion.primitive, prob, motion.duration, tuple(unknown), traj,
                                theta, motion.extrapolated, recog)

    # Motion -> sentence -----------------------------------------------------------------------
    def describe(self, trajectory, env: Mapping[str, float] | None = None,
                 unknown: Mapping[str, Sequence[float]] | None = None) -> Description:
        """Primitive, estimated theta and a sentence for an observed trajectory.

        ``trajectory``: a DataFrame with columns t, x, y (and z for a 3-D model), or a tuple
        ``(t, positions)``.
        Environment features not in ``env`` are estimated by maximum likelihood over
        ``unknown[name]`` (default: 25 values over the training range widened by 25 %).
        """
        if isinstance(trajectory, pd.DataFrame):
            pos_cols = ["x", "y", "z"][: self.library.dim]
            missing = [c for c in ("t", *pos_cols) if c not in trajectory.columns]
            if missing:
                raise ValueError(f"trajectory is missing column(s) {missing}")
            t = trajectory["t"].to_numpy(np.float64)
            xy = trajectory[pos_cols].to_numpy(np.float64)
        else:
            t, xy = trajectory
        env = dict(env or {})
        grids = dict(unknown or {})
        for name in self.env_names:
            if name not in env and name not in grids:
                lo, hi = self.env_ranges.get(name, (0.0, 1.0))
                pad = 0.25 * (hi - lo)
                grids[name] = np.linspace(lo - pad, hi + pad, 25)
        return describe_motion(self.library, self.language_model, self.bigram, t, xy,
                               env=env, unknown=grids,
                               training_sentences=self.training_sentences)

    # Files ------------------------------------------------------------------------------------
    def _state(self):
        arrays, prims = {}, []
        deps, dep_ids = [], {}
        for i, (name, p) in enumerate(self.library.phmms.items()):
            a, m = phmm_state(p, f"primitive/{i}")
            arrays.update(a)
            arrays[f"primitive/{i}/start"] = self.library.starts[name]
            if id(p.dependency) not in dep_ids:
                dep_ids[id(p.dependency)] = len(deps)
                da, dm = dependency_state(p.dependency, f"dependency/{len(deps)}")
                arrays.update(da)
                deps.append(dm)
            m["name"] = name
            m["dependency"] = dep_ids[id(p.dependency)]
            prims.append(m)
        la, lmeta = language_state(self.language_model, "language")
        ba, bmeta = bigram_state(self.bigram, "bigram")
        arrays.update(la)
        arrays.update(ba)
        import hydra
        import pyro
        import safetensors
        import torch

        meta = {
            "config": self.config,
            "versions": {"phmm_pyro": __version__, "torch": torch.__version__,
                         "pyro": pyro.__version__, "numpy": np.__version__,
                         "hydra": hydra.__version__, "safetensors": safetensors.__version__,
                         "python": platform.python_version()},
            "vocabulary": list(self.library.vocabulary.words),
            "env_names": list(self.env_names),
            "dim": self.library.dim,
            "env_ranges": {k: list(v) for k, v in self.env_ranges.items()},
            "encoder": encoder_state(self.library.encoder),
            "dependency_kind": self.library.dependency_kind,
            "sharing": self.library.sharing, "holdout": list(self.library.holdout),
            "primitives": prims, "dependencies": deps,
            "language": lmeta, "bigram": bmeta,
            "training_sentences": self.training_sentences,
        }
        return {k: np.ascontiguousarray(v) for k, v in arrays.items()}, meta

    def save(self, path: str | os.PathLike) -> Path:
        """Write the model file atomically (a temporary file renamed over ``path``)."""
        from safetensors.numpy import save

        arrays, meta = self._state()
        blob = save(arrays, metadata={"format": FORMAT, "format_version": str(FORMAT_VERSION),
                                      "meta": json.dumps(meta)})
        path = Path(path)
        with atomic_write(path, "wb") as fh:
            fh.write(blob)
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> MotionLanguageSystem:
        """Read a model file, validating its format, version and every shape.

        Raises :class:`ModelFileError` (a ``ValueError``) for a truncated, corrupted,
        foreign or inconsistent file; nothing in the file is executed.
        """
        from safetensors import SafetensorError, safe_open

        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"no model file at {path}")
        try:
            with safe_open(str(path), framework="numpy") as fh:
                header = fh.metadata() or {}
                arrays = {k: fh.get_tensor(k) for k in fh.keys()}
        except (SafetensorError, OSError, ValueError, RuntimeError) as e:
            raise ModelFileError(f"{path}: not a readable model file (truncated or "
                                 f"corrupted?): {e}") from e
        if header.get("format") != FORMAT:
            raise ModelFileError(f"{path}: not a phmm-pyro model file")
        if header.get("format_version") == "1":
            raise ModelFileError(f"{path}: written by format 1 (an older phmm-pyro); this "
                                 f"library reads format {FORMAT_VERSION}: train and save the "
                                 "model again")
        if header.get("format_version") != str(FORMAT_VERSION):
            raise ModelFileError(f"{path}: model file format version "
                                 f"{header.get('format_version')!r}; this library reads "
                                 f"version {FORMAT_VERSION}")
        try:
            meta = json.loads(header["meta"])
        except (KeyError, json.JSONDecodeError) as e:
            raise ModelFileError(f"{path}: metadata is missing or not JSON") from e
        try:
            _check_targets(meta)
            return cls._from_state(arrays, meta)
        except ModelFileError as e:
            raise ModelFileError(f"{path}: {e}") from e
        except (KeyError, TypeError, ValueError, IndexError) as e:
            raise ModelFileError(f"{path}: inconsistent model file: {type(e).__name__}: "
                                 f"{e}") from e

    @classmethod
    def _from_state(cls, arrays, meta):
        from .language import Vocabulary

        deps = [dependency_from_state(arrays, dm, f"dependency/{j}")
                for j, dm in enumerate(meta["dependencies"])]
        phmms, starts = {}, {}
        for i, pm in enumerate(meta["primitives"]):
            p = phmm_from_state(arrays, pm, f"primitive/{i}")
            dep = deps[int(pm["dependency"])]
            p.set_dependency(dep)
            if dep.n_theta_ != p.theta_.shape[1]:
                raise ModelFileError(f"primitive {pm['name']!r}: theta has "
                                     f"{p.theta_.shape[1]} components, its dependency "
                                     f"{dep.n_theta_}")
            phmms[pm["name"]] = p
            start = np.asarray(arrays.get(f"primitive/{i}/start"), dtype=np.float64)
            dim = int(meta.get("dim", 2))
            expected = (dim,) if meta["encoder"].get("features") == "position" else (dim + 1,)
            if start.shape != expected:
                raise ModelFileError(f"primitive {pm['name']!r}: start pose has shape "
                                     f"{start.shape}, expected {expected}")
            starts[pm["name"]] = start
        vocab = Vocabulary(meta["vocabulary"])
        lib = PrimitiveLibrary(phmms, encoder_from_state(meta["encoder"]), vocab,
                               meta["env_names"], starts, meta["dependency_kind"],
                               meta["sharing"], meta["holdout"], dim=int(meta.get("dim", 2)))
        if len(lib.theta_names) != next(iter(deps)).n_theta_:
            raise ModelFileError("vocabulary and environment do not match theta's size")
        lm = language_from_state(arrays, meta["language"], "language")
        bigram = bigram_from_state(arrays, meta["bigram"], "bigram")
        ranges = {k: tuple(v) for k, v in meta["env_ranges"].items()}
        return cls(lib, lm, bigram, meta["training_sentences"], meta["config"], ranges)
