"""The model file: a trained system in one safetensors file, and back.

Tensors are stored with safetensors; the metadata (format version, the resolved config,
library versions, vocabulary, each component's settings) as JSON strings, with a sha256 of
every tensor and of the metadata. Writing is atomic (a temporary file renamed over the
path). Reading validates the format, the version, the checksums and every shape, runs the
semantic checks (:mod:`~phmm_pyro.io.semantics`) and never executes anything from the file
(no pickle, no ``_target_`` instantiation).

This module stores a system's parts and knows nothing of the facade: :func:`save_system`
reads a system through its public attributes, :func:`load_system` hands the parts it read
(:class:`SystemState`) to a ``build`` function (the facade's constructor) and checks what
that returns.
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import __version__
from ..dependency import theta_names
from ..infer.env_posterior import EnvCalibration
from ..language import Vocabulary
from .components import (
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
from .errors import ModelFileError
from .files import atomic_write
from .semantics import check_semantics

__all__ = ["FORMAT", "FORMAT_VERSION", "INT_TENSORS", "ModelFileError", "SystemState",
           "check_depth", "check_dtypes", "check_targets", "load_system", "save_system", "state_from_arrays",
           "system_arrays", "tensor_digests", "verify_digests"]

FORMAT = "phmm-pyro-model"
FORMAT_VERSION = 2  # 2: each class's state_dict (tHMM settings include the E-step backend)


@dataclass
class SystemState:
    """What a model file holds: a system's parts, before the facade is built on them.

    ``library`` holds the keyword arguments of
    :class:`~phmm_pyro.system.library.PrimitiveLibrary` (``phmms``, ``encoder``,
    ``vocabulary``, ``env_names``, ``starts``, ``dependency_kind``, ``sharing``, ``holdout``,
    ``dim``); the other fields are the facade's, under its names.
    """

    library: dict
    language_model: object
    bigram: object
    training_sentences: dict
    config: dict
    env_ranges: dict
    demo_stats: dict
    demos: dict
    #: the calibrated environment posterior (an EnvCalibration), None in files without one
    env_posterior: object = None
    novelty: dict | None = None  # the novelty calibration's state (files before it: None)
    #: the length and time scales (``{"length", "time"}``; None: a file written before
    #: them, scale 1): :class:`~phmm_pyro.system.units.Units`
    units: dict | None = None


def check_targets(node, where="config"):
    """Refuse any ``_target_`` outside the library: nothing from a file is instantiated,
    and a file that names one is not a file this library wrote."""
    if isinstance(node, Mapping):
        for k, v in node.items():
            if k == "_target_" and not (isinstance(v, str) and v.startswith("phmm_pyro.")):
                raise ModelFileError(f"{where}: refusing _target_ {v!r} (only phmm_pyro.* "
                                     "targets may appear in a model file, and none is run)")
            check_targets(v, f"{where}.{k}")
    elif isinstance(node, list):
        for i, v in enumerate(node):
            check_targets(v, f"{where}[{i}]")


INT_TENSORS = ("/lengths", "bigram/pairs")
"""The tensors stored as int64 (by the end of their key: the stored demonstrations' lengths,
the bigram's token-index pairs); every other tensor is float64."""


MAX_MAGNITUDE = 1e100
"""No finite value a fit stores is this large (positions of 1e12 units are far below it);
one beyond it, squared or multiplied, would overflow float64 in generation."""


def check_dtypes(arrays: Mapping[str, np.ndarray]) -> None:
    """Refuse a tensor of another dtype than the one this library writes (float64; int64
    for the ``/lengths`` of the stored demonstrations): an edited file with int64 or
    float16 tensors and recomputed digests would load and change every motion."""
    for k, v in arrays.items():
        want = np.dtype(np.int64 if k.endswith(INT_TENSORS) else np.float64)
        if v.dtype != want:
            raise ModelFileError(f"tensor {k!r} is {v.dtype}, expected {want} (an edited "
                                 "file?)")
        if want == np.float64 and np.isnan(v).any():
            raise ModelFileError(f"tensor {k!r} holds NaN")
        finite = np.abs(v[np.isfinite(v)]) if want == np.float64 else np.zeros(0)
        if finite.size and finite.max() > MAX_MAGNITUDE:
            raise ModelFileError(f"tensor {k!r} holds values beyond {MAX_MAGNITUDE:g} in "
                                 "magnitude (no fit produces them; products would overflow)")


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def tensor_digests(arrays: Mapping[str, np.ndarray]) -> dict:
    """sha256 of every tensor: its dtype, shape and bytes (C order)."""
    out = {}
    for k, v in arrays.items():
        a = np.ascontiguousarray(v)
        out[k] = _sha256(f"{a.dtype.str}{a.shape}".encode() + a.tobytes())
    return out


def verify_digests(arrays: Mapping[str, np.ndarray], header: Mapping[str, str]) -> None:
    """Refuse a file whose tensors or metadata differ from the checksums it was saved with."""
    if "sha256" not in header or "meta_sha256" not in header:
        raise ModelFileError("no checksums in the file (written by another program?)")
    try:
        stored = json.loads(header["sha256"])
    except json.JSONDecodeError as e:
        raise ModelFileError("the tensor checksums are corrupted") from e
    if not isinstance(stored, dict) or set(stored) != set(arrays):
        missing = sorted(set(stored) - set(arrays)) if isinstance(stored, dict) else []
        raise ModelFileError(f"the tensors in the file are not those it was saved with "
                             f"(missing {missing[:3]})")
    actual = tensor_digests(arrays)
    bad = [k for k in arrays if actual[k] != stored[k]]
    if bad:
        raise ModelFileError(f"tensor {bad[0]!r} fails its sha256 check: the file is "
                             f"corrupted" + (f" ({len(bad)} tensors differ)" if len(bad) > 1
                                             else ""))
    if _sha256(header.get("meta", "").encode()) != header["meta_sha256"]:
        raise ModelFileError("the metadata fails its sha256 check: the file is corrupted")


def check_depth(node, depth=0, limit=64):
    """Refuse metadata nested deeper than any file this library writes."""
    if depth > limit:
        raise ModelFileError(f"metadata nested deeper than {limit} levels")
    if isinstance(node, Mapping):
        for v in node.values():
            check_depth(v, depth + 1, limit)
    elif isinstance(node, list):
        for v in node:
            check_depth(v, depth + 1, limit)


def system_arrays(system):
    """A system as the model file's ``(arrays, meta)``: every component's state under its
    prefix, the stored demonstration paths and the JSON metadata."""
    arrays, prims = {}, []
    deps, dep_ids = [], {}
    for i, (name, p) in enumerate(system.library.phmms.items()):
        a, m = phmm_state(p, f"primitive/{i}")
        arrays.update(a)
        arrays[f"primitive/{i}/start"] = system.library.starts[name]
        if id(p.dependency) not in dep_ids:
            dep_ids[id(p.dependency)] = len(deps)
            da, dm = dependency_state(p.dependency, f"dependency/{len(deps)}")
            arrays.update(da)
            deps.append(dm)
        m["name"] = name
        m["dependency"] = dep_ids[id(p.dependency)]
        prims.append(m)
    for i, name in enumerate(system.library.phmms):
        paths = system.demos.get(name, [])
        if paths:
            arrays[f"demos/{i}/env"] = np.stack([e for e, _ in paths])
            arrays[f"demos/{i}/xy"] = np.concatenate([xy for _, xy in paths])
            arrays[f"demos/{i}/lengths"] = np.array([len(xy) for _, xy in paths],
                                                    dtype=np.int64)
    la, lmeta = language_state(system.language_model, "language")
    ba, bmeta = bigram_state(system.bigram, "bigram")
    ea, emeta = encoder_state(system.library.encoder, "encoder")
    arrays.update(la)
    arrays.update(ba)
    arrays.update(ea)
    import hydra
    import pyro
    import safetensors
    import torch

    meta = {
        "config": system.config,
        "versions": {"phmm_pyro": __version__, "torch": torch.__version__,
                     "pyro": pyro.__version__, "numpy": np.__version__,
                     "hydra": hydra.__version__, "safetensors": safetensors.__version__,
                     "python": platform.python_version()},
        "vocabulary": list(system.library.vocabulary.words),
        "env_names": list(system.env_names),
        "dim": system.library.dim,
        "env_ranges": {k: list(v) for k, v in system.env_ranges.items()},
        "encoder": emeta,
        "dependency_kind": system.library.dependency_kind,
        "sharing": system.library.sharing, "holdout": list(system.library.holdout),
        "primitives": prims, "dependencies": deps,
        "language": lmeta, "bigram": bmeta,
        "training_sentences": system.training_sentences,
        "demo_stats": system.demo_stats,
        "units": system.units.state(),
    }
    calibration = getattr(system, "env_posterior", None)
    if calibration is not None:
        meta["env_posterior"] = calibration.to_dict()
    novelty = getattr(system, "novelty", None)
    if novelty is not None and novelty.calibrated:  # the rule-only fallback is not stored
        meta["novelty"] = novelty.state_dict()
    return {k: np.ascontiguousarray(v) for k, v in arrays.items()}, meta


def save_system(system, path: str | os.PathLike) -> Path:
    """Write ``system``'s model file atomically (a temporary file renamed over ``path``)."""
    from safetensors.numpy import save

    arrays, meta = system_arrays(system)
    meta_json = json.dumps(meta)
    blob = save(arrays, metadata={"format": FORMAT, "format_version": str(FORMAT_VERSION),
                                  "meta": meta_json,
                                  "sha256": json.dumps(tensor_digests(arrays)),
                                  "meta_sha256": _sha256(meta_json.encode())})
    path = Path(path)
    with atomic_write(path, "wb") as fh:
        fh.write(blob)
    return path


def load_system(path: str | os.PathLike, build: Callable[[SystemState], object],
                device=None):
    """Read a model file, validating its format, version, checksums and every shape, and
    return ``build(state)`` after the semantic checks on it.

    ``device``: where the PHMMs' tensors go (None: the CPU). Raises
    :class:`ModelFileError` (a ``ValueError``) for a truncated, corrupted, foreign or
    inconsistent file, its message starting with the path; nothing in the file is executed.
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
        verify_digests(arrays, header)
        meta = json.loads(header["meta"])
    except ModelFileError as e:
        raise ModelFileError(f"{path}: {e}") from e
    except (KeyError, json.JSONDecodeError, RecursionError) as e:
        raise ModelFileError(f"{path}: metadata is missing or not JSON") from e
    try:
        check_depth(meta)
        check_targets(meta)
        check_dtypes(arrays)
        state = state_from_arrays(arrays, meta, device)
        system = build(state)
        if state.env_posterior is not None:  # the facade's attribute, like its other parts
            system.env_posterior = state.env_posterior
        check_semantics(system)
        return system
    except ModelFileError as e:
        raise ModelFileError(f"{path}: {e}") from e
    except (KeyError, TypeError, ValueError, IndexError, AttributeError) as e:
        raise ModelFileError(f"{path}: inconsistent model file: {type(e).__name__}: "
                             f"{e}") from e


def state_from_arrays(arrays, meta, device=None) -> SystemState:
    """The parts of a system from the file's arrays and metadata, every shape checked;
    the PHMMs' tensors on ``device`` (None: the CPU)."""
    if not meta.get("primitives") or not meta.get("dependencies"):
        raise ModelFileError("the file holds no primitive")
    deps = [dependency_from_state(arrays, dm, f"dependency/{j}")
            for j, dm in enumerate(meta["dependencies"])]
    phmms, starts = {}, {}
    for i, pm in enumerate(meta["primitives"]):
        p = phmm_from_state(arrays, pm, f"primitive/{i}", device=device)
        dep = deps[int(pm["dependency"])]
        p.set_dependency(dep)
        if dep.n_theta_ != p.design.width(p.theta_.shape[1]):  # what the design keeps
            raise ModelFileError(f"primitive {pm['name']!r}: theta has "
                                 f"{p.theta_.shape[1]} components (its design "
                                 f"{p.design.width(p.theta_.shape[1])}), its dependency "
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
    library = {"phmms": phmms, "encoder": encoder_from_state(arrays, meta["encoder"], "encoder"),
               "vocabulary": vocab, "env_names": tuple(meta["env_names"]), "starts": starts,
               "dependency_kind": meta["dependency_kind"], "sharing": meta["sharing"],
               "holdout": tuple(meta["holdout"]), "dim": int(meta.get("dim", 2))}
    n_theta = next(iter(phmms.values())).theta_.shape[1]
    if len(theta_names(vocab.words, library["env_names"])) != n_theta:
        raise ModelFileError("vocabulary and environment do not match theta's size")
    lm = language_from_state(arrays, meta["language"], "language")
    bigram = bigram_from_state(arrays, meta["bigram"], "bigram")
    ranges = {k: tuple(v) for k, v in meta["env_ranges"].items()}
    if "demo_stats" not in meta:
        raise ModelFileError("missing the demonstration statistics generation is "
                             "bounded by (demo_stats)")
    demos = {}
    for i, name in enumerate(phmms):
        if f"demos/{i}/xy" not in arrays:
            continue
        env_arr = np.asarray(arrays[f"demos/{i}/env"], dtype=np.float64)
        lengths = np.asarray(arrays[f"demos/{i}/lengths"], dtype=np.int64)
        xy = np.asarray(arrays[f"demos/{i}/xy"], dtype=np.float64)
        if (env_arr.ndim != 2 or env_arr.shape != (len(lengths), len(meta["env_names"]))
                or (lengths < 1).any() or xy.ndim != 2 or xy.shape[0] != int(lengths.sum())
                or xy.shape[1] != library["dim"]):
            raise ModelFileError(f"demos of {name!r}: inconsistent shapes")
        cuts = np.cumsum(lengths)[:-1]
        demos[name] = list(zip(env_arr, np.split(xy, cuts), strict=True))
    calibration = meta.get("env_posterior")
    if calibration is not None:
        calibration = EnvCalibration.from_dict(calibration)
    units = meta.get("units")  # files written before units have none: scale 1
    if units is not None and not (isinstance(units, dict) and set(units) == {"length", "time"}
                                  and all(isinstance(v, int | float) and not isinstance(v, bool)
                                          and np.isfinite(v) and v > 0
                                          for v in units.values())):
        raise ModelFileError(f"units: expected finite positive length and time scales, got "
                             f"{units!r}")
    return SystemState(library, lm, bigram, meta["training_sentences"], meta["config"], ranges,
                       meta["demo_stats"], demos, calibration, meta.get("novelty"), units)
