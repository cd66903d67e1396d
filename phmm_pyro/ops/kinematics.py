"""Path length, arc length and speed of sampled paths (NumPy; positions (T, D), any D)."""

from __future__ import annotations

import numpy as np

__all__ = ["arc_length", "path_length", "segment_lengths", "step_speed"]


def segment_lengths(xy) -> np.ndarray:
    """Lengths of the T - 1 segments of a polyline (T, D)."""
    xy = np.asarray(xy, dtype=np.float64)
    return np.linalg.norm(np.diff(xy, axis=0), axis=1)


def arc_length(xy) -> np.ndarray:
    """Cumulative arc length at each of the T points, starting at 0, (T,)."""
    return np.concatenate([[0.0], np.cumsum(segment_lengths(xy))])


def path_length(xy) -> float:
    """Total length of a polyline (T, D)."""
    return float(segment_lengths(xy).sum())


def step_speed(t, xy) -> np.ndarray:
    """Speed over each of the T - 1 sample intervals, |p_{k+1} - p_k| / (t_{k+1} - t_k)."""
    return segment_lengths(xy) / np.diff(np.asarray(t, dtype=np.float64))
