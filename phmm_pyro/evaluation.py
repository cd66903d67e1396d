"""Metrics against ground truth (DESIGN.md section 8)."""

from __future__ import annotations

import numpy as np

__all__ = ["resample_by_arc_length", "path_length", "trajectory_errors"]


def path_length(xy) -> float:
    xy = np.asarray(xy, dtype=np.float64)
    return float(np.linalg.norm(np.diff(xy, axis=0), axis=1).sum())


def resample_by_arc_length(xy, n: int = 200) -> np.ndarray:
    """``n`` points equally spaced in arc length along a polyline (T, 2)."""
    xy = np.asarray(xy, dtype=np.float64)
    seg = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] <= 0:
        return np.repeat(xy[:1], n, axis=0)
    q = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(q, s, xy[:, 0]), np.interp(q, s, xy[:, 1])], axis=1)


def trajectory_errors(xy, duration, true_xy, true_duration, n: int = 200) -> dict:
    """Position error (% of the true path length, mean over ``n`` equal-arc-length points),
    end-point error (m) and duration error (% of the true duration)."""
    a, b = resample_by_arc_length(xy, n), resample_by_arc_length(true_xy, n)
    length = path_length(true_xy)
    return {
        "position_error_pct": 100.0 * float(np.linalg.norm(a - b, axis=1).mean()) / length,
        "endpoint_error_m": float(np.linalg.norm(np.asarray(xy)[-1] - np.asarray(true_xy)[-1])),
        "duration_error_pct": 100.0 * abs(float(duration) - float(true_duration))
        / float(true_duration),
    }


def evaluate_queries(generate, primitives, holdout=(), adverbs=None,
                     boxes=(0.8, 1.0, 2.0, 3.0, 4.0, 5.0)):
    """Metrics of every (primitive, adverb, box size) against the scenario's ground truth.

    ``generate(primitive, sentence, env) -> (xy, duration)`` is the system under test.
    Returns a DataFrame with one row per query: primitive, adverb, box_size, group
    (``seen`` / ``held_out`` for box sizes 1-3, ``extrapolated`` otherwise), duration_s and
    the metrics of :func:`trajectory_errors`.
    """
    import pandas as pd

    from .data.navigation import ADVERBS, PRIMITIVES, ground_truth

    adverbs = ADVERBS if adverbs is None else adverbs
    foreign = [p for p in primitives if p not in PRIMITIVES]
    if foreign:
        raise ValueError("ground-truth evaluation needs a model trained on the navigation "
                         f"scenario; these primitives are not in it: {foreign}")
    rows = []
    for p in primitives:
        for a in adverbs:
            for box in boxes:
                sentence = p if a is None else f"{p} {a}"
                xy, duration = generate(p, sentence, {"box_size": box})
                t, true_xy = ground_truth(p, a, box)
                group = ("extrapolated" if box not in (1.0, 2.0, 3.0)
                         else "held_out" if p in holdout else "seen")
                rows.append({"primitive": p, "adverb": a or "none", "box_size": box,
                             "group": group, "duration_s": duration,
                             **trajectory_errors(xy, duration, true_xy, t[-1])})
    return pd.DataFrame(rows)


def evaluate_navigation(library, holdout=(), adverbs=None, boxes=(0.8, 1.0, 2.0, 3.0, 4.0, 5.0),
                        primitives=None):
    """:func:`evaluate_queries` for a :class:`~phmm_pyro.library.PrimitiveLibrary`."""
    if "box_size" not in library.env_names:
        raise ValueError("ground-truth evaluation needs a model trained on the navigation "
                         f"scenario; this one has environment {list(library.env_names)}")

    def generate(primitive, sentence, env):
        m = library.generate(primitive, library.theta(sentence, env)[0])
        return m.xy, m.duration

    return evaluate_queries(generate, library.primitives if primitives is None else primitives,
                            holdout, adverbs, boxes)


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
