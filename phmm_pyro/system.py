"""The trained system: sentence + environment -> trajectory, trajectory -> sentence.

:class:`MotionLanguageSystem` bundles the primitive library (invariant encoder, tHMMs,
PHMMs, dependency model), the motion-language model and the bigram model. It is trained
with :meth:`MotionLanguageSystem.fit`, saved to one safetensors file with :meth:`save`
(tensors plus JSON metadata: format version, the resolved config, library versions,
vocabulary; written atomically) and read back with :meth:`load`, which validates the
version and every shape and never executes anything from the file.
"""

from __future__ import annotations

import hashlib
import json
import numbers
import os
import platform
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from . import __version__
from ._io import atomic_write
from .data import DemonstrationSet
from .describe import Description, describe_motion
from .language import BigramModel, make_language_model, tokenize
from .language.motion_language import Recognition
from .library import PrimitiveLibrary, fit_library
from .ops.kinematics import arc_length, path_length, step_speed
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

__all__ = ["FORMAT", "FORMAT_VERSION", "AmbiguousQueryError", "GenerationError",
           "GenerationPolicy", "GenerationResult", "ModelFileError", "MotionLanguageSystem",
           "STOP_WORDS", "clear_obstacles"]

FORMAT = "phmm-pyro-model"
FORMAT_VERSION = 2  # 2: each class's state_dict (tHMM settings include the E-step backend)


class GenerationError(ValueError):
    """A query the system refuses to turn into a motion (it cannot be honoured safely)."""


class AmbiguousQueryError(GenerationError):
    """A sentence that names no primitive (stop-words only), or an ambiguous query under
    ``strict``."""


# Function words that never name a motion on their own (English); with the words that occur
# in every primitive's training sentences (e.g. the adverbs) they are a system's stop-words.
STOP_WORDS = frozenset(
    "a an the of to and or then please now and at in on by with for from into onto it its "
    "this that is be you robot".split())


@dataclass(frozen=True)
class GenerationPolicy:
    """What generation refuses, bounds and flags (README, "What generate refuses").

    Attributes
    ----------
    extrapolation_limit : float
        Each environment feature is clamped to its training range widened by this fraction
        of the range on each side (1.0: box sizes 1-3 allow -1..5, so the paper's
        extrapolation queries 0.8-5 are not clamped). A clamp is reported, never silent.
    min_probability : float
        A best primitive less probable than this under the motion-language model makes the
        query ambiguous.
    duration_factor : float
        The motion's duration must lie within [shortest demo / f, longest demo * f] of the
        primitive's demonstrations, and so must its path length.
    peak_speed_factor : float
        The peak speed is limited to this multiple of the fastest demonstration's (the
        motion is slowed down in time, its path unchanged).
    obstacle_margin : float
        Obstacles are inflated by this fraction of their half-size before the path is
        pushed clear of them.
    strict : bool
        Refuse (raise) rather than flag: ambiguous queries, clamped features, speed limits
        and obstacle corrections.
    """

    extrapolation_limit: float = 1.0
    min_probability: float = 0.6
    duration_factor: float = 3.0
    peak_speed_factor: float = 2.0
    obstacle_margin: float = 0.1
    strict: bool = False

    def __post_init__(self):
        for name in ("extrapolation_limit", "min_probability", "duration_factor",
                     "peak_speed_factor", "obstacle_margin"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, numbers.Real) or not np.isfinite(v):
                raise ValueError(f"generation policy: {name} must be a finite number, "
                                 f"got {v!r}")
        if self.extrapolation_limit < 0 or self.obstacle_margin < 0:
            raise ValueError("generation policy: extrapolation_limit and obstacle_margin "
                             "must be >= 0")
        if not 0 <= self.min_probability <= 1:
            raise ValueError(f"generation policy: min_probability must be in [0, 1], got "
                             f"{self.min_probability!r}")
        if self.duration_factor < 1 or self.peak_speed_factor < 1:
            raise ValueError("generation policy: duration_factor and peak_speed_factor must "
                             "be >= 1")
        if not isinstance(self.strict, bool):
            raise ValueError(f"generation policy: strict must be true or false, got "
                             f"{self.strict!r}")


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
        Columns t, x, y, speed (m/s, >= 0), curvature (1/m) (3-D models: t, x, y, z,
        speed). Speed and curvature are the generated invariants (curvature = d heading /
        d arc length while moving, 0 at rest), not derivatives of the decoded path (except
        for a path moved clear of an obstacle, or position features: first differences).
    theta : ndarray
        The parameter vector used (word vector, environment features after clamping).
    extrapolated : list of str
        Components of theta outside their training range (as asked, before clamping).
    recognition : Recognition
        All primitives ranked.
    clamped : dict
        Feature -> (asked, used) for each environment feature clamped to the
        extrapolation limit.
    ambiguous : bool
        The best primitive's probability is below ``min_probability``, or the sentence
        names more than one primitive (``ambiguity`` says which).
    ambiguity : str or None
    warnings : list of str
        One line per flag (ambiguity, clamp, speed limit, obstacle correction,
        extrapolation); empty when the query was honoured as asked within the training range.
    """

    primitive: str
    probability: float
    duration: float
    unknown_words: tuple
    trajectory: pd.DataFrame
    theta: np.ndarray
    extrapolated: list
    recognition: Recognition = field(repr=False)
    clamped: dict = field(default_factory=dict)
    ambiguous: bool = False
    ambiguity: str | None = None
    warnings: list = field(default_factory=list)


def check_env_values(env, env_names, require_all: bool = True) -> dict:
    """Environment features as floats; refuses booleans, text, None and non-finite values,
    naming the feature (``env`` must be a mapping of feature name -> number), names outside
    ``env_names`` and, with ``require_all``, missing ones."""
    if env is None:
        env = {}
    if not isinstance(env, Mapping):
        raise TypeError(f"env must be a mapping of feature name -> number, got "
                        f"{type(env).__name__}")
    out = {}
    for k, v in env.items():
        if isinstance(v, bool | np.bool_) or not isinstance(v, numbers.Real):
            raise TypeError(f"environment feature {k!r} must be a number, got "
                            f"{type(v).__name__} {v!r}")
        out[k] = float(v)
    missing = [e for e in env_names if e not in out]
    if missing and require_all:
        raise ValueError(f"missing environment feature(s) {missing}; expected "
                         f"{list(env_names)}")
    extra = [e for e in out if e not in env_names]
    if extra:
        raise ValueError(f"unknown environment feature(s) {extra}; expected {list(env_names)}")
    bad = {k: v for k, v in out.items() if not np.isfinite(v)}
    if bad:
        raise ValueError(f"environment features must be finite, got {bad}")
    return out


def invariant_columns(t, speed, feature, kind: str, moving_fraction: float):
    """Output speed (clipped at 0) and curvature from generated invariants.

    Curvature is the turning rate per metre while moving (speed above ``moving_fraction``
    of the peak), 0 at rest, so the slow ends of a motion give no spikes. ``kind`` is the
    encoder's feature (``heading``, ``curvature`` or ``angular_rate``).
    """
    t = np.asarray(t, dtype=np.float64)
    v = np.clip(np.asarray(speed, dtype=np.float64), 0.0, None)
    f = np.asarray(feature, dtype=np.float64)
    moving = v > max(moving_fraction * (v.max() if v.size else 0.0), 1e-9)
    step = v[:-1] * np.diff(t)
    if kind == "heading":
        turn = np.diff(f)
        k = np.where(moving[:-1] & (step > 0), turn / np.where(step > 0, step, 1.0), 0.0)
        k = np.append(k, 0.0)
    elif kind == "curvature":
        k = np.where(moving, f, 0.0)
    else:
        k = np.where(moving, f / np.where(v > 0, v, 1.0), 0.0)
    return v, k


def path_invariants(t, xy, moving_fraction: float):
    """Speed (first differences) and curvature of a path that was moved after decoding."""
    t = np.asarray(t, dtype=np.float64)
    d = np.diff(np.asarray(xy, dtype=np.float64), axis=0)
    step = np.linalg.norm(d, axis=1)
    v = step / np.diff(t)
    phi = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    heading = np.append(phi, phi[-1])
    speed = np.append(v, 0.0)
    return invariant_columns(t, speed, heading, "heading", moving_fraction)


def clear_obstacles(xy, obstacles, margin: float = 0.1, max_rounds: int = 6):
    """Push a path out of axis-aligned rectangular obstacles, smoothly.

    ``obstacles``: sequence of ``(x_min, y_min, x_max, y_max)``. Each rectangle is inflated
    by ``margin`` times its half-size. For the samples inside, the path is displaced along
    the outward normal of the one face it intrudes least through (over all its intruding
    samples), by a smoothed raised-cosine envelope over arc length (width 15 % of the path)
    that reaches each sample's penetration depth at that sample and eases in from the
    start, so the correction is smooth and the start point never moves. Returns ``(xy, max displacement in m)``;
    raises :class:`GenerationError` if the path cannot be cleared.
    """
    xy = np.array(xy, dtype=np.float64, copy=True)
    moved = 0.0
    s = None
    for rect in obstacles:
        x0, y0, x1, y1 = (float(v) for v in rect)
        if not (x1 > x0 and y1 > y0):
            raise ValueError(f"obstacle {rect!r}: expected (x_min, y_min, x_max, y_max)")
        mx, my = margin * 0.5 * (x1 - x0), margin * 0.5 * (y1 - y0)
        x0, x1, y0, y1 = x0 - mx, x1 + mx, y0 - my, y1 + my
        for _ in range(max_rounds):
            inside = (xy[:, 0] > x0) & (xy[:, 0] < x1) & (xy[:, 1] > y0) & (xy[:, 1] < y1)
            inside[0] = False
            if not inside.any():
                break
            if s is None:  # arc length of the path as given (only when it intrudes)
                s = arc_length(xy)
                length = max(s[-1], 1e-12)
            p = xy[inside]
            exits = np.stack([p[:, 0] - x0, x1 - p[:, 0], p[:, 1] - y0, y1 - p[:, 1]], 1)
            normals = np.array([[-1.0, 0.0], [1.0, 0.0], [0.0, -1.0], [0.0, 1.0]])
            face = int(np.argmin(exits.sum(0)))
            depth = exits[:, face] + 1e-6 * length
            si = s[inside]
            width = max(0.15 * length, np.ptp(si))
            u = np.abs(s[None, :] - si[:, None]) / width
            bump = np.where(u < 1, 0.5 * (1 + np.cos(np.pi * np.minimum(u, 1))), 0.0)
            envelope = (depth[:, None] * bump).max(0)
            # Smooth the envelope's corners, then scale it back up to every depth.
            kern = np.exp(-0.5 * ((s[:, None] - s[None, :]) / (0.25 * width)) ** 2)
            disp = kern @ envelope / kern.sum(1)
            disp *= max(1.0, float((depth / np.maximum(disp[inside], 1e-300)).max()))
            # Ease in from the start, which never moves (no sample before si.min() is inside).
            ramp = np.clip(s / max(si.min(), 1e-12), 0.0, 1.0)
            disp *= ramp * ramp * (3 - 2 * ramp)
            xy = xy + disp[:, None] * normals[face]
            moved = max(moved, float(disp.max()))
        inside = (xy[:, 0] > x0) & (xy[:, 0] < x1) & (xy[:, 1] > y0) & (xy[:, 1] < y1)
        if inside.any():
            raise GenerationError(f"the motion cannot be kept clear of the obstacle "
                                  f"{tuple(rect)}: {int(inside.sum())} samples stay inside")
    return xy, moved


def demonstration_summary(dataset: DemonstrationSet, encoder) -> tuple[dict, dict]:
    """Per primitive: the bounds generation is held to, and the demonstrations to plot.

    Returns ``(stats, demos)``: ``stats[p]`` has ``duration`` (min, max) s, ``peak_speed``
    (max over demos of the encoder's smoothed speed) m/s and ``path_length`` (min, max) m;
    ``demos[p]`` is a list of ``(env values (E,), positions (<= 80, D))`` paths, thinned
    uniformly in sample index; ``stats[p]["durations"]`` their durations, in that order.
    """
    stats, demos = {}, {}
    for name in dataset.primitives:
        dur, peak, length, paths = [], [], [], []
        for d in dataset.by_primitive(name):
            dur.append(float(d.t[-1] - d.t[0]))
            pos = np.asarray(d.pos, dtype=np.float64)
            speed = getattr(encoder.encode(d.t, pos), "speed", None)
            if speed is None:  # position features: smoothed first differences
                step = step_speed(d.t, pos)
                speed = np.convolve(step, np.ones(5) / 5, mode="same")
            peak.append(float(np.max(speed)))
            length.append(path_length(pos))
            keep = np.unique(np.linspace(0, len(d.t) - 1, min(80, len(d.t))).round().astype(int))
            paths.append((np.array([d.env[e] for e in dataset.env_names], dtype=np.float64),
                          pos[keep]))
        stats[name] = {"duration": [min(dur), max(dur)], "peak_speed": max(peak),
                       "path_length": [min(length), max(length)], "durations": dur}
        demos[name] = paths
    return stats, demos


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


def _check_depth(node, depth=0, limit=64):
    """Refuse metadata nested deeper than any file this library writes."""
    if depth > limit:
        raise ModelFileError(f"metadata nested deeper than {limit} levels")
    if isinstance(node, Mapping):
        for v in node.values():
            _check_depth(v, depth + 1, limit)
    elif isinstance(node, list):
        for v in node:
            _check_depth(v, depth + 1, limit)


def _check_probabilities(p, what, axis=-1, sub_stochastic_last=False, tol=1e-6):
    p = np.asarray(p, dtype=np.float64)
    if not np.isfinite(p).all() or (p < -tol).any() or (p > 1 + tol).any():
        raise ModelFileError(f"{what}: probabilities outside [0, 1]")
    sums = p.sum(axis)
    ok = np.abs(sums - 1.0) <= 1e-6 * max(p.shape[axis], 1)
    if sub_stochastic_last:
        ok[..., -1] = sums[..., -1] <= 1 + 1e-6
    if not ok.all():
        bad = np.argwhere(~ok)[0].tolist()
        raise ModelFileError(f"{what}: row {bad} sums to {float(sums[tuple(bad)]):.6g}, "
                             f"expected 1")


def _check_pd(covs, what):
    c = np.asarray(covs, dtype=np.float64)
    if not np.allclose(c, np.swapaxes(c, -1, -2), rtol=1e-8, atol=1e-12):
        raise ModelFileError(f"{what}: covariance not symmetric")
    ev = np.linalg.eigvalsh(c)
    if not (ev > 0).all():
        bad = np.argwhere(~(ev > 0).all(-1))[0].tolist()
        raise ModelFileError(f"{what}: covariance {bad} is not positive definite")


def check_semantics(system) -> None:
    """Meaning checks on a loaded system, each naming the part: probabilities in [0, 1]
    with rows summing to one, positive-definite covariances, and the same primitives in
    the library, the language model, the training sentences and the bounds."""
    lib = system.library
    prims = list(lib.primitives)
    for other, names in (("language model", list(system.language_model.symbols_)),
                         ("training sentences", list(system.training_sentences)),
                         ("demonstration statistics", list(system.demo_stats))):
        if sorted(names) != sorted(prims):
            raise ModelFileError(f"primitive names differ between the library {sorted(prims)} "
                                 f"and the {other} {sorted(names)}")
    deps = {}
    for name, p in lib.phmms.items():
        par = p.thmm.params_
        _check_probabilities(par.trans.numpy(), f"primitive {name!r} transition matrix",
                             sub_stochastic_last=bool(p.thmm.end_state))
        _check_probabilities(par.weights.numpy(), f"primitive {name!r} mixture weights")
        _check_pd(par.covs.numpy(), f"primitive {name!r} tHMM")
        lo, hi = (r.numpy() for r in p.state_duration_range_)
        if not ((lo >= 1 - 1e-9).all() and (hi >= lo).all()):
            raise ModelFileError(f"primitive {name!r}: state duration range invalid")
        deps[id(p.dependency)] = p.dependency
        st = system.demo_stats[name]
        vals = [*st["duration"], st["peak_speed"], *st["path_length"]]
        if not all(isinstance(v, int | float) and np.isfinite(v) and v > 0 for v in vals):
            raise ModelFileError(f"demonstration statistics of {name!r}: not positive numbers")
        durs = st.get("durations")  # per stored demo (files before it lack them)
        if durs is not None and (
                len(durs) != len(system.demos.get(name, [])) or not all(
                    isinstance(v, int | float) and np.isfinite(v) and v > 0 for v in durs)):
            raise ModelFileError(f"demonstration statistics of {name!r}: durations are not "
                                 "one positive number per stored demonstration")
    for dep in deps.values():
        if getattr(dep, "kind", None) == "gmm":
            _check_probabilities(dep.weights_, "dependency GMM weights", axis=0)
            _check_pd(dep.covs_, "dependency GMM")
    lm = system.language_model
    _check_probabilities(np.exp(lm.log_prior_), "language model prior P(symbol)", axis=0)
    _check_probabilities(np.exp(lm.log_pw_), "language model P(word | symbol)")
    if (np.asarray(system.bigram.counts_) < 0).any():
        raise ModelFileError("bigram: negative counts")


def check_fit_inputs(dataset, holdout: Sequence[str] = (), sharing: str = "shared") -> None:
    """What :meth:`MotionLanguageSystem.fit` checks before any fitting: a dataset with at
    least one primitive, and held-out names that are its primitives (with the nearest
    name suggested for a misspelt one)."""
    import difflib

    if not isinstance(dataset, DemonstrationSet):
        raise TypeError(f"expected a DemonstrationSet, got {type(dataset).__name__}")
    prims = list(dataset.primitives)
    if not prims:
        raise ValueError("the dataset has no primitive (no demonstrations to learn from)")
    if isinstance(holdout, str) or not all(isinstance(h, str) for h in holdout):
        raise TypeError(f"holdout must be a list of primitive names, got {holdout!r}")
    for h in holdout:
        if h not in prims:
            near = difflib.get_close_matches(h, prims, n=1)
            hint = f"; did you mean {near[0]!r}?" if near else f"; have {prims}"
            raise ValueError(f"holdout names an unknown primitive {h!r}{hint}")
    if sharing not in ("shared", "per_primitive"):
        raise ValueError(f"sharing must be 'shared' or 'per_primitive', got {sharing!r}")
    if sharing == "shared" and set(prims) <= set(holdout):
        raise ValueError("every primitive is held out; nothing to fit the shared model on")


class MotionLanguageSystem:
    """The whole trained pipeline (usable without Hydra)."""

    def __init__(self, library: PrimitiveLibrary, language_model, bigram: BigramModel,
                 training_sentences: Mapping[str, Sequence[str]], config: Mapping | None = None,
                 env_ranges: Mapping[str, tuple] | None = None,
                 demo_stats: Mapping[str, Mapping] | None = None,
                 demos: Mapping[str, Sequence] | None = None,
                 policy: GenerationPolicy | None = None,
                 obstacles: Callable[[Mapping[str, float]], Sequence] | None = None):
        self.library = library
        self.language_model = language_model
        self.bigram = bigram
        self.training_sentences = {k: list(v) for k, v in training_sentences.items()}
        self.config = dict(config or {})
        self.env_ranges = dict(env_ranges or {})
        self.demo_stats = {k: dict(v) for k, v in (demo_stats or {}).items()}
        self.demos = {k: list(v) for k, v in (demos or {}).items()}
        #: what generation refuses, bounds and flags (a :class:`GenerationPolicy`)
        self.policy = policy or GenerationPolicy()
        #: env -> obstacles ``(x_min, y_min, x_max, y_max)`` generated paths must clear;
        #: None: those of the scenario the model was trained on (not saved)
        self.obstacles = obstacles
        self._words_index = None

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
        check_fit_inputs(dataset, holdout, sharing)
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
        stats, demos = demonstration_summary(dataset, lib.encoder)
        return cls(lib, lm, bigram, sentences, config, ranges, stats, demos)

    @property
    def primitives(self) -> tuple:
        return self.library.primitives

    @property
    def env_names(self) -> tuple:
        return self.library.env_names

    # Sentence -> motion -----------------------------------------------------------------------
    def generate(self, sentence: str, env: Mapping[str, float] | None = None,
                 primitive: str | None = None, strict: bool | None = None,
                 obstacles: Sequence | None = None) -> GenerationResult:
        """Choose the primitive the sentence names and generate its trajectory for ``env``.

        The motion is held to :attr:`policy` (README, "What generate refuses"): features
        beyond the extrapolation limit are clamped, the peak speed is limited, duration and
        path length must stay near the demonstrations', the path is pushed clear of
        ``obstacles`` (default: :attr:`obstacles` of ``env``), and ambiguous sentences are
        flagged. Every flag is in the result's ``warnings``; ``strict`` (default
        ``policy.strict``) raises instead.

        Raises ``TypeError`` / ``ValueError`` for non-text, empty or wordless sentences and
        for missing, unknown, non-numeric or non-finite environment features;
        :class:`AmbiguousQueryError` for a sentence of stop-words only;
        :class:`GenerationError` for a motion that cannot be honoured.
        """
        q = self._prepare(sentence, env, primitive, strict)
        motion = self.library.generate(q["primitive"], q["theta"])
        return self._result(q, motion, obstacles)

    def generate_batch(self, queries: Sequence[tuple[str, Mapping[str, float]]],
                       strict: bool | None = None) -> list:
        """Many ``(sentence, env)`` queries; each primitive's parameters in one batch.

        Same policy as :meth:`generate`; the first refused query raises."""
        prepared = [self._prepare(sentence, env, None, strict) for sentence, env in queries]
        out = [None] * len(prepared)
        by_prim = {}
        for i, q in enumerate(prepared):
            by_prim.setdefault(q["primitive"], []).append(i)
        for prim, idx in by_prim.items():
            motions = self.library.generate_many(prim, np.array([prepared[i]["theta"]
                                                                 for i in idx]))
            for i, motion in zip(idx, motions, strict=True):
                out[i] = self._result(prepared[i], motion, None)
        return out

    def _word_sets(self):
        """Per primitive its core words (in every training sentence), per word the
        primitives it occurs with, and the stop-words of this vocabulary."""
        if self._words_index is None:
            sets = {p: [set(tokenize(s)) for s in ss] for p, ss in
                    self.training_sentences.items()}
            core = {p: set.intersection(*v) for p, v in sets.items() if v}
            occurs = {}
            for p, v in sets.items():
                for w in set.union(*v) if v else ():
                    occurs.setdefault(w, set()).add(p)
            everywhere = {w for w, ps in occurs.items() if len(ps) == len(sets)}
            self._words_index = (core, occurs, STOP_WORDS | everywhere)
        return self._words_index

    def ambiguity(self, sentence: str, recognition: Recognition | None = None) -> str | None:
        """Why a sentence is ambiguous, or None.

        Ambiguous: the best primitive's probability is below ``policy.min_probability``,
        or the sentence names more than one primitive - it contains all the core words of
        two primitives neither of which contains the other (``turn left and go straight``),
        or a word only another primitive's sentences use. Raises
        :class:`AmbiguousQueryError` for a sentence whose known words are all stop-words.
        """
        recog = recognition or self.language_model.recognize(sentence)
        core, occurs, stop = self._word_sets()
        words = [w for w in recog.tokens if w in occurs]
        if words and all(w in stop for w in words):
            raise AmbiguousQueryError(
                f"ambiguous: {sentence!r} names no primitive (only stop-words "
                f"{sorted(set(words))}); say which motion, e.g. {recog.best!r}")
        named = {p for p, c in core.items() if c and c <= set(words)}
        named = {p for p in named if not any(core[p] < core[o] for o in named)}
        named |= {next(iter(occurs[w])) for w in words if len(occurs[w]) == 1}
        if len(named) > 1:
            return (f"the sentence names more than one primitive: {sorted(named)} "
                    f"(best {recog.best!r}, p = {recog.probability:.2f})")
        if recog.probability < self.policy.min_probability:
            return (f"best primitive {recog.best!r} has p = {recog.probability:.2f} < "
                    f"min_probability {self.policy.min_probability:g}; runner-up "
                    f"{recog.symbols[1]!r} p = {float(recog.probabilities[1]):.2f}"
                    if len(recog.symbols) > 1 else
                    f"best primitive {recog.best!r} has p = {recog.probability:.2f} < "
                    f"min_probability {self.policy.min_probability:g}")
        return None

    def _prepare(self, sentence, env, primitive, strict):
        strict = self.policy.strict if strict is None else strict
        if not isinstance(strict, bool):
            raise TypeError(f"strict must be True or False, got {strict!r}")
        env = check_env_values(env, self.env_names)
        recog = self.language_model.recognize(sentence)
        warnings = []
        if primitive is None:
            prim = recog.best
            why = self.ambiguity(sentence, recog)
        else:
            if primitive not in self.library.phmms:
                raise KeyError(f"unknown primitive {primitive!r}; have {list(self.primitives)}")
            prim, why = primitive, None
        if why is not None:
            if strict:
                raise AmbiguousQueryError(f"ambiguous (strict): {why}")
            warnings.append(f"ambiguous: {why}")
        theta, unknown = self.library.theta(sentence, env)
        asked = dict(env)
        clamped, extrapolated = {}, []
        lim = self.policy.extrapolation_limit
        for j, name in enumerate(self.env_names):
            if name not in self.env_ranges:
                continue
            lo, hi = (float(v) for v in self.env_ranges[name])
            v = asked[name]
            if v < lo - 1e-12 or v > hi + 1e-12:
                extrapolated.append(f"env:{name}")
            if lo > 0 and v <= 0:
                raise GenerationError(
                    f"environment feature {name!r} = {v:g}: every demonstration had it "
                    f"positive ({lo:g} to {hi:g}); a value <= 0 is not a scene the system "
                    f"was taught")
            a, b = lo - lim * (hi - lo), hi + lim * (hi - lo)
            if lo > 0:
                a = max(a, 0.0)
            used = min(max(v, a), b)
            if used != v:
                clamped[name] = (v, used)
                theta[len(self.library.vocabulary) + j] = used
                warnings.append(f"clamped {name} = {v:g} to {used:g} (training range "
                                f"{lo:g} to {hi:g}, extrapolation_limit {lim:g})")
        if clamped and strict:
            raise GenerationError("strict: " + "; ".join(w for w in warnings
                                                          if w.startswith("clamped")))
        for name in extrapolated:
            if name[4:] not in clamped:
                lo, hi = self.env_ranges[name[4:]]
                warnings.append(f"extrapolating in {name} = {asked[name[4:]]:g} (training "
                                f"range {lo:g} to {hi:g})")
        return {"sentence": sentence, "env": env, "recognition": recog, "primitive": prim,
                "theta": theta, "unknown": tuple(unknown), "clamped": clamped,
                "extrapolated": extrapolated, "ambiguity": why, "warnings": warnings,
                "strict": strict}

    def _result(self, q, motion, obstacles) -> GenerationResult:
        tr = motion.trajectory
        enc = self.library.encoder
        moving_fraction = float(getattr(enc, "moving_fraction", 0.2))
        values = tr.to_numpy(dtype=np.float64)  # one conversion: column lookups cost more
        names = tr.columns.tolist()
        col = {c: values[:, j] for j, c in enumerate(names)}
        t = col["t"]
        cols = ["x", "y", "z"] if "z" in col else ["x", "y"]
        pos = values[:, [names.index(c) for c in cols]]
        planar = len(cols) == 2
        if planar and enc.features in ("heading", "curvature", "angular_rate"):
            speed, curv = invariant_columns(t, col["speed"], col[enc.features], enc.features,
                                            moving_fraction)
        elif planar:
            speed, curv = path_invariants(t, pos, moving_fraction)
        else:
            speed, curv = np.clip(col["speed"], 0.0, None), None
        warnings, strict, prim = list(q["warnings"]), q["strict"], motion.primitive
        stats = self.demo_stats.get(prim)
        if stats is not None:
            t, pos, speed, curv = self._bound(prim, stats, t, pos, speed, curv, warnings,
                                              strict)
        if obstacles is None and planar and self.avoids_obstacles(prim):
            obstacles = self.scene_obstacles(q["env"])
        if obstacles and planar:
            new_pos, moved = clear_obstacles(pos, obstacles, self.policy.obstacle_margin)
            if moved > 0:
                if strict:
                    raise GenerationError(f"strict: the motion passes through an obstacle "
                                          f"(it would have to move {moved:.3f} m)")
                warnings.append(f"path moved by up to {moved:.3f} m to clear the obstacles")
                pos = new_pos
                speed, curv = path_invariants(t, pos, moving_fraction)
        data = {"t": t, **dict(zip(cols, pos.T, strict=True)), "speed": speed}
        if curv is not None:
            data["curvature"] = curv
        traj = pd.DataFrame(np.column_stack(list(data.values())), columns=list(data))
        recog = q["recognition"]
        prob = float(recog.probabilities[recog.symbols.index(prim)])
        return GenerationResult(prim, prob, float(t[-1]), q["unknown"], traj, q["theta"],
                                list(q["extrapolated"]), recog, dict(q["clamped"]),
                                q["ambiguity"] is not None, q["ambiguity"], warnings)

    def _bound(self, prim, stats, t, pos, speed, curv, warnings, strict):
        """Hold duration, peak speed and path length to the primitive's demonstrations."""
        pol = self.policy
        f = pol.duration_factor
        d_lo, d_hi = (float(v) for v in stats["duration"])
        l_lo, l_hi = (float(v) for v in stats["path_length"])
        length = path_length(pos)
        if not (l_lo / f <= length <= l_hi * f):
            raise GenerationError(
                f"the {prim!r} motion would be {length:.2f} m long; its demonstrations are "
                f"{l_lo:.2f} to {l_hi:.2f} m (allowed within a factor {f:g})")
        v_max = pol.peak_speed_factor * float(stats["peak_speed"])
        peak = float(speed.max())
        scale = peak / v_max if peak > v_max else 1.0  # slow down in time, same path
        duration = float(t[-1]) * scale
        if not (d_lo / f <= duration <= d_hi * f):
            raise GenerationError(
                f"the {prim!r} motion would last {duration:.2f} s; its demonstrations last "
                f"{d_lo:.2f} to {d_hi:.2f} s (allowed within a factor {f:g})")
        if scale > 1.0:
            if strict:
                raise GenerationError(f"strict: peak speed {peak:.3f} m/s exceeds "
                                      f"{v_max:.3f} m/s")
            warnings.append(f"peak speed {peak:.3f} m/s limited to {v_max:.3f} m/s "
                            f"({pol.peak_speed_factor:g} x the fastest demonstration); "
                            f"duration {t[-1]:.2f} -> {duration:.2f} s")
            dt = float(t[1] - t[0])
            t_new = np.linspace(0.0, duration, max(int(round(duration / dt)) + 1, 2))
            ts = t * scale
            pos = np.column_stack([np.interp(t_new, ts, c) for c in pos.T])
            speed = np.interp(t_new, ts, speed) / scale
            curv = None if curv is None else np.interp(t_new, ts, curv)
            t = t_new
        return t, pos, speed, curv

    def scene_obstacles(self, env: Mapping[str, float]) -> list:
        """Obstacles of the scene ``env`` (:attr:`obstacles`, else the scenario the model
        was trained on, from its config); empty when neither knows any."""
        if self.obstacles is not None:
            return list(self.obstacles(env))
        scenario = self._scenario()
        fn = getattr(scenario, "obstacles", None)
        return list(fn(env)) if fn is not None else []

    def _scenario(self):
        if "_scenario_obj" not in self.__dict__:
            from .scenarios import scenario_from_config  # the layer above: imported late

            self._scenario_obj = scenario_from_config(self.config)
        return self._scenario_obj

    def nearest_demos(self, primitive: str, theta, k: int = 5) -> list[np.ndarray]:
        """Paths (thinned, (n, 2)) of the ``k`` demonstrations of ``primitive`` nearest to
        ``theta`` (distance over theta's components, each scaled by its spread in the
        primitive's demonstrations), nearest first; empty if none were stored."""
        paths = self.demos.get(primitive, [])
        th = getattr(self.library.phmms[primitive], "theta_", None)
        if not paths:
            return []
        if th is None or len(th) != len(paths):
            th = np.stack([e for e, _ in paths])
            theta = np.asarray(theta)[len(self.library.vocabulary):]
        th = np.asarray(th, dtype=np.float64)
        spread = th.std(0)
        use = spread > 1e-12
        d = (((th[:, use] - np.asarray(theta, dtype=np.float64)[use]) / spread[use]) ** 2
             ).sum(1)
        return [paths[i][1] for i in np.argsort(d, kind="stable")[:k]]

    def avoids_obstacles(self, primitive: str) -> bool:
        """Whether every stored demonstration of ``primitive`` keeps clear of the
        obstacles of its own scene (:attr:`obstacles`): only then are its generated paths
        pushed clear (a straight line taught through the box is left alone)."""
        key = (primitive, id(self.obstacles))
        cache = self.__dict__.setdefault("_avoids", {})
        if key not in cache:
            clear = bool(self.demos.get(primitive))
            for env_values, xy in self.demos.get(primitive, []):
                env = dict(zip(self.env_names, map(float, env_values), strict=True))
                obstacles = self.scene_obstacles(env)
                clear = clear and bool(obstacles)
                for x0, y0, x1, y1 in obstacles:
                    if ((xy[:, 0] > x0) & (xy[:, 0] < x1) & (xy[:, 1] > y0)
                            & (xy[:, 1] < y1)).any():
                        clear = False
            cache[key] = clear
        return cache[key]

    # Motion -> sentence -----------------------------------------------------------------------
    def describe(self, trajectory, env: Mapping[str, float] | None = None,
                 unknown: Mapping[str, Sequence[float]] | None = None,
                 uncertainty: bool = False, temperature: float = 1.0,
                 num_samples: int = 100, seed: int = 0) -> Description:
        """Primitive, estimated theta and a sentence for an observed trajectory.

        ``trajectory``: a DataFrame with columns t, x, y (and z for a 3-D model), or a tuple
        ``(t, positions)``.
        Environment features not in ``env`` are estimated by maximum likelihood over
        ``unknown[name]`` (default: 25 values over the training range widened by 25 %).
        ``uncertainty=True`` refines them by Pyro inference on the PHMM's ``pyro_model``
        (SVI MAP, then NUTS: ``Description.env_interval`` holds the posterior mean and 90 %
        interval per feature); ``temperature`` tempers the likelihood (see
        :func:`phmm_pyro.describe.describe_motion`).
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
        env = check_env_values(env, self.env_names, require_all=False)
        grids = dict(unknown or {})
        for name in self.env_names:
            if name not in env and name not in grids:
                lo, hi = self.env_ranges.get(name, (0.0, 1.0))
                pad = 0.25 * (hi - lo)
                grids[name] = np.linspace(lo - pad, hi + pad, 25)
        return describe_motion(self.library, self.language_model, self.bigram, t, xy,
                               env=env, unknown=grids,
                               training_sentences=self.training_sentences,
                               uncertainty=uncertainty, temperature=temperature,
                               num_samples=num_samples, seed=seed)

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
        for i, name in enumerate(self.library.phmms):
            paths = self.demos.get(name, [])
            if paths:
                arrays[f"demos/{i}/env"] = np.stack([e for e, _ in paths])
                arrays[f"demos/{i}/xy"] = np.concatenate([xy for _, xy in paths])
                arrays[f"demos/{i}/lengths"] = np.array([len(xy) for _, xy in paths],
                                                        dtype=np.int64)
        la, lmeta = language_state(self.language_model, "language")
        ba, bmeta = bigram_state(self.bigram, "bigram")
        ea, emeta = encoder_state(self.library.encoder, "encoder")
        arrays.update(la)
        arrays.update(ba)
        arrays.update(ea)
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
            "encoder": emeta,
            "dependency_kind": self.library.dependency_kind,
            "sharing": self.library.sharing, "holdout": list(self.library.holdout),
            "primitives": prims, "dependencies": deps,
            "language": lmeta, "bigram": bmeta,
            "training_sentences": self.training_sentences,
            "demo_stats": self.demo_stats,
        }
        return {k: np.ascontiguousarray(v) for k, v in arrays.items()}, meta

    def save(self, path: str | os.PathLike) -> Path:
        """Write the model file atomically (a temporary file renamed over ``path``)."""
        from safetensors.numpy import save

        arrays, meta = self._state()
        meta_json = json.dumps(meta)
        blob = save(arrays, metadata={"format": FORMAT, "format_version": str(FORMAT_VERSION),
                                      "meta": meta_json,
                                      "sha256": json.dumps(tensor_digests(arrays)),
                                      "meta_sha256": _sha256(meta_json.encode())})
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
            verify_digests(arrays, header)
            meta = json.loads(header["meta"])
        except ModelFileError as e:
            raise ModelFileError(f"{path}: {e}") from e
        except (KeyError, json.JSONDecodeError, RecursionError) as e:
            raise ModelFileError(f"{path}: metadata is missing or not JSON") from e
        try:
            _check_depth(meta)
            _check_targets(meta)
            system = cls._from_state(arrays, meta)
            check_semantics(system)
            return system
        except ModelFileError as e:
            raise ModelFileError(f"{path}: {e}") from e
        except (KeyError, TypeError, ValueError, IndexError) as e:
            raise ModelFileError(f"{path}: inconsistent model file: {type(e).__name__}: "
                                 f"{e}") from e

    @classmethod
    def _from_state(cls, arrays, meta):
        from .language import Vocabulary

        if not meta.get("primitives") or not meta.get("dependencies"):
            raise ModelFileError("the file holds no primitive")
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
        lib = PrimitiveLibrary(phmms, encoder_from_state(arrays, meta["encoder"], "encoder"), vocab,
                               meta["env_names"], starts, meta["dependency_kind"],
                               meta["sharing"], meta["holdout"], dim=int(meta.get("dim", 2)))
        if len(lib.theta_names) != next(iter(deps)).n_theta_:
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
                    or xy.shape[1] != lib.dim):
                raise ModelFileError(f"demos of {name!r}: inconsistent shapes")
            cuts = np.cumsum(lengths)[:-1]
            demos[name] = list(zip(env_arr, np.split(xy, cuts), strict=True))
        return cls(lib, lm, bigram, meta["training_sentences"], meta["config"], ranges,
                   meta["demo_stats"], demos)

    # Public contract for callers (online recognition): the stored demonstrations.
    def demo_statistics(self, primitive: str) -> dict:
        """The statistics of ``primitive``'s demonstrations stored with the model
        (``duration`` (min, max) s, ``peak_speed``, ``path_length`` (min, max), and
        ``durations``, one per stored demo where the file has them); ``{}`` if none."""
        return dict(self.demo_stats.get(primitive) or {})

    def demo_paths(self, primitive: str) -> list:
        """``primitive``'s stored demonstrations, ``[(env values (E,), positions (n, D))]``
        (thinned uniformly in time); ``[]`` if the model file has none."""
        return list(self.demos.get(primitive) or [])
