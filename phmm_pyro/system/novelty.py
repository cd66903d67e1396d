"""The novelty flag: is a motion unlike everything the system was taught?

A trained system recognises every motion as one of its primitives, with a posterior that is
often 1.000 even for a motion it never saw (a stationary trajectory, one far from the scene,
one ten times slower or larger). :class:`NoveltyModel` holds what the training
demonstrations reach, calibrated at training (:func:`calibrate_novelty`) and stored in the
model file, and the rule that compares a motion with it:

- **likelihood**: the per-sample log-likelihood under the best primitive's tHMM (the
  likelihood ``describe`` recognises by) below ``threshold[primitive]``, calibrated on
  held-out folds: the demonstrations of each primitive are split into ``folds`` folds, the
  per-primitive tHMMs refitted on all but one fold (all folds of all primitives in one batched
  EM, ``max_iter`` iterations), and each demonstration scored under the model that did not
  see it; the threshold is the ``quantile`` of those held-out scores less ``slack`` times
  their spread (median - quantile);
- **ranges**: duration, peak speed, path length and extent (largest distance from the first
  sample) outside the training demonstrations' range widened by ``factor`` (below
  lowest / factor or above highest x factor);
- **scene**: a sample outside the box of every taught position widened by ``box_margin``
  times its larger side;
- **spread**: the best primitive's posterior below ``min_probability``.

Online (:class:`NoveltyMonitor`, used by :class:`~phmm_pyro.online.OnlineRecognizer`) the
checks are causal: the scene box, the running peak speed, path length and extent against
their highest x ``factor``, the elapsed time against the longest duration x ``factor``, and
"too little motion": an extent below what the slowest demonstration had reached by
``elapsed / factor`` (the :attr:`NoveltyModel.envelope`), once that is over 0.2 % of the
shortest path. The online filter's log-likelihood
increments are not used: on held-out navigation demonstrations their 25-sample mean fell to
-122 nats per sample, below a stationary motion's -43 (benchmarks/novelty.py), so no
threshold separates them; and early in a motion every primitive is alike, so the spread is
not used either.

A model file written before the calibration existed loads with the rule checks built from
its stored demonstration statistics (:func:`novelty_from_summary`): no likelihood threshold
and no online envelope; ``NoveltyModel.calibrated`` is then ``False``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from ..errors import ModelFileError, QueryError
from ..ops.kinematics import path_length, step_speed

__all__ = ["NovelMotionError", "NoveltyModel", "NoveltyMonitor", "calibrate_novelty",
           "motion_statistics", "novelty_from_summary", "query_novelty", "refused"]

RANGES = ("duration", "peak_speed", "path_length", "extent")
_UNITS = {"duration": "s", "peak_speed": "m/s", "path_length": "m", "extent": "m"}


class NovelMotionError(QueryError):
    """``strict=True``: a motion (or query) unlike everything taught is refused."""


def _peak_speed(t, pos, speed=None) -> float:
    if speed is None:  # position features: smoothed first differences
        speed = np.convolve(step_speed(t, pos), np.ones(5) / 5, mode="same")
    return float(np.max(speed)) if len(speed) else 0.0


def motion_statistics(t, pos, speed=None) -> dict:
    """Duration (s), peak speed (of ``speed``, e.g. the encoder's, else smoothed first
    differences), path length and extent (largest distance from the first sample) of a
    motion ``t`` (T,), ``pos`` (T, D)."""
    t = np.asarray(t, dtype=np.float64)
    pos = np.asarray(pos, dtype=np.float64)
    return {"duration": float(t[-1] - t[0]), "peak_speed": _peak_speed(t, pos, speed),
            "path_length": path_length(pos),
            "extent": float(np.max(np.linalg.norm(pos - pos[0], axis=1)))}


@dataclass(frozen=True)
class NoveltyModel:
    """What the training demonstrations reach, and the rule a motion is judged by (see the
    module docstring).

    Attributes
    ----------
    ranges : dict name -> (lowest, highest)
        Of :data:`RANGES` over all training demonstrations.
    box : (lowest (D,), highest (D,))
        Of every taught position.
    thresholds : dict primitive -> float, or None
        Per-sample log-likelihood thresholds (None: not calibrated, an older model file).
    envelope : (times (K,), extents (K,)) or None
        The smallest extent any demonstration had reached by each time.
    heldout : dict primitive -> (quantile, median) of the held-out per-sample scores
    seconds : float
        Time the calibration took.
    """

    ranges: dict
    box: tuple
    thresholds: dict | None = None
    envelope: tuple | None = None
    factor: float = 2.0
    box_margin: float = 0.25
    min_probability: float = 0.5
    heldout: dict = field(default_factory=dict)
    seconds: float = 0.0

    @property
    def calibrated(self) -> bool:
        return self.thresholds is not None

    def scene_box(self) -> tuple[np.ndarray, np.ndarray]:
        """The taught positions' box widened by ``box_margin`` x its larger side."""
        lo, hi = (np.asarray(b, dtype=np.float64) for b in self.box)
        pad = self.box_margin * float(np.max(hi - lo))
        return lo - pad, hi + pad

    def range_reasons(self, stats: Mapping[str, float], keys: Sequence[str] = RANGES,
                      low: bool = True) -> list[str]:
        """A reason per statistic outside its range widened by ``factor`` (only the
        highest bound without ``low``)."""
        out = []
        for k in keys:
            lo, hi = self.ranges[k]
            v = float(stats[k])
            if v > hi * self.factor or (low and v < lo / self.factor):
                out.append(f"{k.replace('_', ' ')} {v:.3g} {_UNITS[k]} far outside the taught "
                           f"{lo:.3g} to {hi:.3g} {_UNITS[k]}")
        return out

    def box_reason(self, pos) -> str | None:
        """A reason when a position of ``pos`` (T, D) lies outside :meth:`scene_box`."""
        lo, hi = self.scene_box()
        pos = np.atleast_2d(np.asarray(pos, dtype=np.float64))
        out = (pos < lo) | (pos > hi)
        if not out.any():
            return None
        p = pos[int(np.argmax(out.any(axis=1)))]
        where = ", ".join(f"{v:.3g}" for v in p)
        box = " x ".join(f"[{a:.3g}, {b:.3g}]" for a, b in zip(lo, hi, strict=True))
        return f"position ({where}) outside the scene {box} (taught positions + margin)"

    def check(self, t, pos, speed=None, best: str | None = None,
              per_sample_log_likelihood: float | None = None,
              probability: float | None = None) -> tuple[str, ...]:
        """The reasons a whole motion is novel (empty: not novel).

        ``per_sample_log_likelihood``: under ``best``'s tHMM; ``probability``: ``best``'s
        posterior."""
        reasons = []
        thr = (self.thresholds or {}).get(best)
        if per_sample_log_likelihood is not None and thr is not None and not (
                per_sample_log_likelihood >= thr):
            reasons.append(f"per-sample log-likelihood {per_sample_log_likelihood:.3g} under "
                           f"{best!r} below its held-out demonstrations' {thr:.3g}")
        reasons += self.range_reasons(motion_statistics(t, pos, speed))
        box = self.box_reason(pos)
        if box is not None:
            reasons.append(box)
        if probability is not None and probability < self.min_probability:
            reasons.append(f"the primitive probability is spread: best {best!r} has "
                           f"p = {probability:.2f} < {self.min_probability:g}")
        return tuple(reasons)

    def monitor(self) -> NoveltyMonitor:
        return NoveltyMonitor(self)

    # State --------------------------------------------------------------------------------
    def state_dict(self) -> dict:
        """JSON-able state (the model file's metadata ``novelty``)."""
        return {"ranges": {k: list(map(float, v)) for k, v in self.ranges.items()},
                "box": [list(map(float, b)) for b in self.box],
                "thresholds": None if self.thresholds is None else
                {k: float(v) for k, v in self.thresholds.items()},
                "envelope": None if self.envelope is None else
                [list(map(float, e)) for e in self.envelope],
                "factor": self.factor, "box_margin": self.box_margin,
                "min_probability": self.min_probability,
                "heldout": {k: list(map(float, v)) for k, v in self.heldout.items()},
                "seconds": float(self.seconds)}

    @classmethod
    def from_state(cls, state: Mapping | None, primitives: Sequence[str],
                   dim: int) -> NoveltyModel | None:
        """Rebuild from :meth:`state_dict` (None: None, a file without calibration),
        checking every value's meaning (finite, ordered ranges, thresholds of the
        primitives); :class:`ModelFileError` names the entry."""
        if state is None:
            return None

        def bad(what):
            return ModelFileError(f"novelty calibration: {what}")

        def finite(v, what, positive=False):
            if isinstance(v, bool) or not isinstance(v, int | float) or not np.isfinite(v) \
                    or (positive and v <= 0):
                raise bad(f"{what} must be a finite{' positive' if positive else ''} "
                          f"number, got {v!r}")
            return float(v)

        if not isinstance(state, Mapping):
            raise bad("not a mapping")
        known = {"ranges", "box", "thresholds", "envelope", "factor", "box_margin",
                 "min_probability", "heldout", "seconds"}
        if set(state) - known or {"ranges", "box"} - set(state):
            raise bad(f"unexpected keys {sorted(set(state) ^ known)}")
        ranges = {}
        if not isinstance(state["ranges"], Mapping) or sorted(state["ranges"]) != sorted(RANGES):
            raise bad(f"ranges must name {list(RANGES)}")
        for k in RANGES:
            r = state["ranges"][k]
            if not isinstance(r, list) or len(r) != 2:
                raise bad(f"range {k!r} is not [lowest, highest]")
            lo, hi = (finite(v, f"range {k!r}") for v in r)
            if not 0 <= lo <= hi:
                raise bad(f"range {k!r} [{lo:g}, {hi:g}] is not ordered and >= 0")
            ranges[k] = (lo, hi)
        box = state["box"]
        if not isinstance(box, list) or len(box) != 2 or any(
                not isinstance(b, list) or len(b) != dim for b in box):
            raise bad(f"box must be [lowest, highest] of {dim} numbers each")
        lo, hi = (np.array([finite(v, "box") for v in b]) for b in box)
        if (lo > hi).any():
            raise bad("box is not ordered")
        thr = state.get("thresholds")
        if thr is not None:
            if not isinstance(thr, Mapping) or not set(thr) <= set(primitives):
                raise bad(f"thresholds must be a mapping over the primitives {list(primitives)}")
            thr = {k: finite(v, f"threshold of {k!r}") for k, v in thr.items()}
        env = state.get("envelope")
        if env is not None:
            if not isinstance(env, list) or len(env) != 2 or any(
                    not isinstance(e, list) for e in env) or len(env[0]) != len(env[1]) \
                    or len(env[0]) < 2:
                raise bad("envelope must be [times, extents] of equal length >= 2")
            times, ext = (np.array([finite(v, "envelope") for v in e]) for e in env)
            if (np.diff(times) <= 0).any() or (np.diff(ext) < 0).any() or (ext < 0).any():
                raise bad("envelope times must increase and extents be >= 0 and not decrease")
            env = (tuple(times.tolist()), tuple(ext.tolist()))
        heldout = state.get("heldout") or {}
        if not isinstance(heldout, Mapping) or not set(heldout) <= set(primitives):
            raise bad("heldout must be a mapping over the primitives")
        heldout = {k: tuple(finite(x, f"heldout of {k!r}") for x in v)
                   for k, v in heldout.items()}
        return cls(ranges, (tuple(lo.tolist()), tuple(hi.tolist())), thr, env,
                   finite(state.get("factor", 2.0), "factor", positive=True),
                   finite(state.get("box_margin", 0.25), "box_margin"),
                   finite(state.get("min_probability", 0.5), "min_probability"),
                   heldout, finite(state.get("seconds", 0.0), "seconds"))


class NoveltyMonitor:
    """The causal novelty checks of one streamed motion (see the module docstring): feed
    every sample to :meth:`update`; once a motion is novel it stays novel until
    :meth:`reset`."""

    def __init__(self, model: NoveltyModel):
        self.model = model
        self._lo, self._hi = model.scene_box()
        r = model.ranges
        f = model.factor
        self._limits = {k: r[k][1] * f for k in RANGES}
        # "moved at all": 0.2 % of the shortest path (1 % missed stationary motions shorter
        # than the time the slowest demonstration takes to move that far, about 2 s)
        self._floor = 0.002 * r["path_length"][0]
        self._envelope = None if model.envelope is None else tuple(
            np.asarray(e, dtype=np.float64) for e in model.envelope)
        # np.interp never exceeds the envelope's largest extent: past it, no check to make
        self._env_top = -np.inf if self._envelope is None else float(
            np.max(self._envelope[1], initial=-np.inf))
        self.reset()

    def reset(self) -> None:
        self._t0 = self._p0 = self._prev = None
        self._peak = self._length = self._extent = 0.0
        self.reasons: tuple = ()

    def _flag(self, reason: str) -> None:
        kind = reason.split(" ", 1)[0]
        if all(r.split(" ", 1)[0] != kind for r in self.reasons):
            self.reasons = (*self.reasons, reason)

    def update(self, t: float, coords, speed: float = 0.0) -> tuple:
        """One sample (its D coordinates, and the causal speed estimate at it); returns the
        reasons so far."""
        p = tuple(float(c) for c in coords)
        if self._t0 is None:
            self._t0, self._p0 = t, p
        else:
            self._length += math.dist(p, self._prev)
        self._prev = p
        self._extent = max(self._extent, math.dist(p, self._p0))
        self._peak = max(self._peak, float(speed))
        elapsed = t - self._t0
        lim = self._limits
        if any(not lo <= c <= hi for c, lo, hi in zip(p, self._lo, self._hi, strict=True)):
            self._flag(self.model.box_reason([p]))
        for k, v in (("duration", elapsed), ("peak_speed", self._peak),
                     ("path_length", self._length), ("extent", self._extent)):
            if v > lim[k]:
                self._flag(self.model.range_reasons({k: v}, (k,), low=False)[0])
        env = self._envelope
        if env is not None and self._extent < self._env_top:
            need = float(np.interp(elapsed / self.model.factor, env[0], env[1]))
            if need > self._floor and self._extent < need:
                self._flag(f"too little motion: {self._extent:.3g} m from the start after "
                           f"{elapsed:.3g} s; every demonstration was {need:.3g} m away "
                           f"by {elapsed / self.model.factor:.3g} s")
        return self.reasons


def _envelope(demos, k: int = 64) -> tuple[np.ndarray, np.ndarray]:
    """The smallest extent any demonstration had reached by each of ``k`` times up to the
    longest duration."""
    tmax = max(float(d.t[-1] - d.t[0]) for d in demos)
    grid = np.linspace(0.0, tmax, k)
    lows = np.full(k, np.inf)
    for d in demos:
        ext = np.maximum.accumulate(np.linalg.norm(d.pos - d.pos[0], axis=1))
        lows = np.minimum(lows, np.interp(grid, d.t - d.t[0], ext))
    return tuple(map(float, grid)), tuple(map(float, lows))


def calibrate_novelty(dataset, encoder, thmm_kwargs: Mapping | None = None, folds: int = 3,
                      max_iter: int = 12, quantile: float = 0.01, slack: float = 0.5,
                      **options) -> NoveltyModel:
    """The :class:`NoveltyModel` of a training set (see the module docstring).

    ``encoder``: the library's invariant encoder; ``thmm_kwargs``: the training's
    :class:`~phmm_pyro.models.TimeBasedHMM` hyper-parameters (``n_states``,
    ``time_axis``, ...; ``max_iter`` is lowered to ``max_iter`` for the fold refits).
    ``options`` go to :class:`NoveltyModel` (``factor``, ``box_margin``,
    ``min_probability``).
    """
    from ..models import TimeBasedHMM, fit_thmms

    start = time.perf_counter()
    demos = list(dataset)
    stats, seqs = [], {}
    for d in demos:
        z = encoder.encode(d.t, d.pos)
        stats.append(motion_statistics(d.t, d.pos, getattr(z, "speed", None)))
        seqs.setdefault(d.primitive, []).append(np.column_stack([d.t, z.values]))
    ranges = {k: (min(s[k] for s in stats), max(s[k] for s in stats)) for k in RANGES}
    allpos = np.concatenate([d.pos for d in demos])
    box = (tuple(allpos.min(0).tolist()), tuple(allpos.max(0).tolist()))
    kw = dict(thmm_kwargs or {})
    kw.update(max_iter=min(int(kw.get("max_iter", max_iter)), int(max_iter)), verbose=False)
    tmpl = TimeBasedHMM(**kw)
    fold_seqs = {}
    for p, s in seqs.items():
        k = min(folds, len(s))
        for f in range(k if k >= 2 else 0):
            fold_seqs[(p, f)] = [x for i, x in enumerate(s) if i % k != f]
    models = fit_thmms(fold_seqs, template=tmpl) if fold_seqs else {}
    thresholds, heldout = {}, {}
    for p, s in seqs.items():
        k = min(folds, len(s))
        if k < 2:
            continue  # one demonstration: nothing held out; the rule checks only
        h = np.concatenate([  # each fold's held-out demonstrations in one batched pass
            models[(p, f)].score_samples(s[f::k]) / np.array([len(x) for x in s[f::k]])
            for f in range(k)])
        h = h[np.isfinite(h)]  # a threshold of -inf would check nothing (and not load)
        if not len(h):
            continue
        q, med = float(np.quantile(h, quantile)), float(np.median(h))
        thresholds[p] = q - slack * max(med - q, 0.0)
        heldout[p] = (q, med)
    return NoveltyModel(ranges, box, thresholds, _envelope(demos), heldout=heldout,
                        seconds=time.perf_counter() - start, **options)


def novelty_from_summary(demo_stats: Mapping, demos: Mapping, dim: int) -> NoveltyModel | None:
    """The rule checks of a model file without calibration (an older file), from its stored
    demonstration statistics and thinned paths: no likelihood thresholds, no envelope, and
    the peak speed bounded above only; None when the file stores no paths."""
    paths = [xy for v in demos.values() for _, xy in v]
    if not paths or not demo_stats:
        return None
    allpos = np.concatenate(paths)[:, :dim]
    ext = [float(np.max(np.linalg.norm(xy - xy[0], axis=1))) for xy in paths]
    st = list(demo_stats.values())
    ranges = {"duration": (min(s["duration"][0] for s in st), max(s["duration"][1] for s in st)),
              "peak_speed": (0.0, max(s["peak_speed"] for s in st)),
              "path_length": (min(s["path_length"][0] for s in st),
                              max(s["path_length"][1] for s in st)),
              "extent": (min(ext), max(ext))}
    return NoveltyModel(ranges, (tuple(allpos.min(0).tolist()), tuple(allpos.max(0).tolist())))


def refused(result, strict: bool):
    """``result`` (anything with ``novel`` and ``novelty``), or under ``strict`` a
    :class:`NovelMotionError` for a novel one."""
    if strict and result.novel:
        raise NovelMotionError(f"novel motion (strict): {'; '.join(result.novelty)}")
    return result


def query_novelty(ambiguity: str | None, clamped: Mapping) -> tuple[str, ...]:
    """Why a generation query is unlike everything taught: what the query checks already
    flag (:meth:`~phmm_pyro.system.query.QueryParser.prepare`): an ambiguous sentence (the
    primitive probability spread, or contradictory words) and environment features beyond
    the extrapolation limit (clamped)."""
    out = [] if ambiguity is None else [f"ambiguous sentence: {ambiguity}"]
    out += [f"{k} = {a:g} far outside the taught environment (clamped to {u:g})"
            for k, (a, u) in clamped.items()]
    return tuple(out)
