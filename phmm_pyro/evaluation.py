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
