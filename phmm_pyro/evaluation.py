"""Metrics: trajectory errors, and cross-validation on held-out demonstrations for any
dataset (docs/design.md section 8).

:func:`trajectory_errors` compares a trajectory with a reference (arc-length resampled, any
dimension). :func:`cross_validate` needs no generator behind the data: it holds out whole
demonstrations (stratified k-fold by demo within each primitive), retrains, and scores each
held-out demo against what the system trained without it makes of its sentence and
environment. Ground truth, where a scenario has it, lives with that scenario
(:mod:`phmm_pyro.scenarios`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .ops.kinematics import arc_length, path_length  # path_length: re-exported

__all__ = ["CV_METRICS", "CrossValidation", "cross_validate", "markdown_table",
           "path_length", "resample_by_arc_length", "stratified_folds", "summarise",
           "trajectory_errors"]

CV_METRICS = ("position_error_pct", "duration_error_pct", "endpoint_error",
              "log_likelihood_per_sample", "sentence_recognition_pct", "motion_recognition_pct")
"""The figures of the ``cross_validation`` block of ``metrics.json``."""


def resample_by_arc_length(xy, n: int = 200) -> np.ndarray:
    """``n`` points equally spaced in arc length along a polyline (T, D), any D."""
    xy = np.asarray(xy, dtype=np.float64)
    s = arc_length(xy)
    if s[-1] <= 0:
        return np.repeat(xy[:1], n, axis=0)
    q = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(q, s, xy[:, j]) for j in range(xy.shape[1])], axis=1)


def trajectory_errors(xy, duration, true_xy, true_duration, n: int = 200) -> dict:
    """Position error (% of the true path length, mean over ``n`` equal-arc-length points),
    end-point error (m) and duration error (% of the true duration); paths (T, D), any D."""
    if np.shape(xy)[1] != np.shape(true_xy)[1]:
        raise ValueError(f"paths of different dimension: {np.shape(xy)} and "
                         f"{np.shape(true_xy)}")
    a, b = resample_by_arc_length(xy, n), resample_by_arc_length(true_xy, n)
    length = path_length(true_xy)
    return {
        "position_error_pct": 100.0 * float(np.linalg.norm(a - b, axis=1).mean()) / length,
        "endpoint_error_m": float(np.linalg.norm(np.asarray(xy)[-1] - np.asarray(true_xy)[-1])),
        "duration_error_pct": 100.0 * abs(float(duration) - float(true_duration))
        / float(true_duration),
    }


def summarise(table):
    """Mean metrics per group of an :func:`evaluate_navigation` table."""
    cols = ["position_error_pct", "endpoint_error_m", "duration_error_pct"]
    out = table.groupby("group")[cols].mean()
    out["n"] = table.groupby("group").size()
    return out.reset_index()


def markdown_table(frame, digits: int = 3) -> str:
    """A DataFrame as a GitHub Markdown table (no extra dependency)."""
    def cell(v):
        if isinstance(v, float):
            return f"{v:.{digits}f}"
        return str(v)

    cols = list(frame.columns)
    lines = ["| " + " | ".join(map(str, cols)) + " |", "|" + "---|" * len(cols)]
    for row in frame.itertuples(index=False):
        lines.append("| " + " | ".join(cell(v) for v in row) + " |")
    return "\n".join(lines) + "\n"


# Cross-validation ------------------------------------------------------------------------------


def stratified_folds(dataset, n_folds: int = 5, seed: int = 0) -> np.ndarray:
    """Fold index (0..n_folds-1) of every demonstration, stratified by primitive.

    Within each primitive the demos are shuffled (seeded) and dealt to the folds in turn, so
    every fold holds out about ``1 / n_folds`` of each primitive's demos and no fold holds out
    all of them. A primitive with a single demo is never held out (fold ``-1``): nothing would
    be left to train it.
    """
    if n_folds < 2:
        raise ValueError(f"cv_folds must be >= 2, got {n_folds}")
    rng = np.random.default_rng(seed)
    folds = np.full(len(dataset), -1)
    prims = np.array([d.primitive for d in dataset])
    for p in dataset.primitives:
        idx = np.flatnonzero(prims == p)
        if len(idx) < 2:
            continue
        k = min(n_folds, len(idx))
        order = rng.permutation(idx)
        offset = int(rng.integers(n_folds))  # small primitives do not all fill fold 0 first
        folds[order] = (np.arange(len(order)) % k + offset) % n_folds
    return folds


@dataclass
class CrossValidation:
    """Held-out-demonstration metrics.

    ``table``: one row per held-out demo (demo_id, primitive, fold and the metrics of
    :data:`CV_METRICS`, recognition as 0/100); ``per_primitive`` and ``overall``: their means.
    """

    table: object
    per_primitive: dict
    overall: dict
    n_folds: int

    def to_dict(self) -> dict:
        """The ``cross_validation`` block of ``metrics.json``."""
        return {"n_folds": self.n_folds, "n_held_out": len(self.table), **self.overall,
                "per_primitive": self.per_primitive}


def cross_validate(dataset, fit: Callable, n_folds: int = 5, seed: int = 0,
                   progress: Callable | None = None) -> CrossValidation:
    """Stratified k-fold cross-validation by demonstration (docs/design.md section 8).

    Parameters
    ----------
    dataset : DemonstrationSet
    fit : callable
        ``fit(train_set) -> MotionLanguageSystem``, trained with the settings under test.
    n_folds : int
    seed : int
        Seeds the assignment of demos to folds.
    progress : callable, optional
        Called as ``progress(fold, n_folds)`` after each fold.

    For each held-out demo, with the system trained on the other folds:

    - ``position_error_pct``, ``duration_error_pct``, ``endpoint_error``: the demo's own
      primitive generated from its own sentence and environment, against the demo
      (:func:`trajectory_errors`; the end-point error is in the data's length unit);
    - ``log_likelihood_per_sample``: log-likelihood of the demo's invariant features under its
      primitive's PHMM at the demo's theta, divided by its number of samples;
    - ``sentence_recognition_pct``: the language model names the demo's primitive from its
      sentence (a sentence with no known word counts as wrong);
    - ``motion_recognition_pct``: the tHMM likelihoods name it from the motion alone.
    """
    import pandas as pd

    from .data import DemonstrationSet

    folds = stratified_folds(dataset, n_folds, seed)
    demos = list(dataset)
    rows = []
    for f in range(n_folds):
        test = [d for d, k in zip(demos, folds, strict=True) if k == f]
        if not test:
            continue
        train = DemonstrationSet.from_demos(d for d, k in zip(demos, folds, strict=True)
                                            if k != f)
        system = fit(train)
        for d in test:
            rows.append({"demo_id": d.demo_id, "primitive": d.primitive, "fold": f,
                         **held_out_metrics(system, d)})
        if progress is not None:
            progress(f + 1, n_folds)
    table = pd.DataFrame(rows)
    cols = list(CV_METRICS)
    per_prim = {p: {k: float(v) for k, v in g[cols].mean().items()} | {"n": len(g)}
                for p, g in table.groupby("primitive", sort=False)}
    overall = {k: float(table[k].mean()) for k in cols}
    # the mean log-likelihood is dominated by the worst demo; the median says what is typical
    overall["log_likelihood_per_sample_median"] = float(table["log_likelihood_per_sample"]
                                                        .median())
    return CrossValidation(table, per_prim, overall, n_folds)


def held_out_metrics(system, demo) -> dict:
    """The :data:`CV_METRICS` of one demonstration against a system trained without it."""
    lib = system.library
    units = system.units  # the library works in the model's units (README, "Units")
    t, pos = units.trajectory(demo.t, demo.pos)
    theta, _ = lib.theta(demo.sentence, demo.env)
    motion = lib.generate(demo.primitive, theta)
    errors = trajectory_errors(motion.positions, motion.duration, pos, float(t[-1] - t[0]))
    z = lib.encoder.encode(t, pos)
    seq = np.column_stack([t, z.values])
    phmm = lib.phmms[demo.primitive]
    ll = float(phmm.thmm.score_under(seq, phmm.parameters(theta[None]).params)[0])
    scores = {p: lib.phmms[p].thmm.score(seq) for p in lib.primitives}
    try:
        said = system.language_model.recognize(demo.sentence).best
    except ValueError:  # no known word in the held-out sentence
        said = None
    return {"position_error_pct": errors["position_error_pct"],
            "duration_error_pct": errors["duration_error_pct"],
            "endpoint_error": errors["endpoint_error_m"] * units.length,
            "log_likelihood_per_sample": ll / len(demo),
            "sentence_recognition_pct": 100.0 * (said == demo.primitive),
            "motion_recognition_pct": 100.0 * (max(scores, key=scores.get) == demo.primitive)}
