"""Smoothing for the invariant encoding (:mod:`phmm_pyro.invariants`): Savitzky-Golay on
positions, and the turning angles of the derivative features (moved out of that module to
keep it under 500 lines)."""

from __future__ import annotations

import math

import numpy as np
from scipy.signal import savgol_filter

__all__ = ["curvature_turns", "heading_branches", "smooth_positions"]


def smooth_positions(t, xy, window: float | None, polyorder: int = 3) -> np.ndarray:
    """Savitzky-Golay smoothing with a window of ``window`` seconds (``None``: unchanged)."""
    if window is None or window <= 0:
        return xy
    dt = float(np.median(np.diff(t)))
    n = int(round(window / dt)) | 1  # odd
    n = min(n, xy.shape[0] if xy.shape[0] % 2 else xy.shape[0] - 1)
    if n <= polyorder + 1:
        return xy
    return savgol_filter(xy, n, polyorder, axis=0, mode="interp")


def curvature_turns(dphi, moving, step, t, smoothing, polyorder):
    """Turning angles for the derivative features (curvature, angular rate).

    Curvature is a derivative of the heading, which is noise at low speed, so (1) the heading
    is smoothed over the moving samples before it is differentiated, and (2) the turn that a
    held tangent accumulates over a run of slow steps is spread over that run in proportion to
    the distance travelled (constant curvature), instead of landing as a spike on the first
    moving step. The total turn, and hence the reconstructed heading, is unchanged.
    """
    psi = np.cumsum(dphi)
    mv = np.flatnonzero(moving)
    if mv.size == 0:
        return np.zeros_like(dphi)
    if smoothing:
        lo, hi = mv[0], mv[-1] + 1
        psi = psi.copy()
        psi[lo:hi] = smooth_positions(t[lo:hi], psi[lo:hi, None], smoothing, polyorder)[:, 0]
        # Held (not moving) steps keep the heading of the last moving one.
        held = np.maximum.accumulate(np.where(moving, np.arange(len(psi)), -1))
        psi = np.where(held >= 0, psi[np.maximum(held, 0)], 0.0)
    turns = np.diff(psi, prepend=0.0)
    # Segment of each step: the next moving step at or after it (trailing rest: none).
    nxt = np.full(len(turns), -1)
    nxt[mv] = mv
    nxt = np.minimum.accumulate(np.where(nxt >= 0, nxt, len(turns))[::-1])[::-1]
    inseg = nxt < len(turns)
    seg_turn = np.bincount(nxt[inseg], weights=turns[inseg], minlength=len(turns))
    seg_len = np.bincount(nxt[inseg], weights=step[inseg], minlength=len(turns))
    out = np.zeros_like(turns)
    share = np.where(seg_len[nxt[inseg]] > 0, step[inseg] / np.where(
        seg_len[nxt[inseg]] > 0, seg_len[nxt[inseg]], 1.0), 0.0)
    out[inseg] = seg_turn[nxt[inseg]] * share
    # A segment with no travel at all keeps its turn on its moving step.
    zero = inseg & (seg_len[np.where(inseg, nxt, 0)] <= 0) & moving
    out[zero] = seg_turn[nxt[zero]]
    return out


def heading_branches(pxy, psi, e_ref, distance):
    """``psi`` moved by whole turns onto the branch of a noise-robust heading (3-D encoding:
    ``InvariantEncoder.branch_distance``).

    ``psi`` (T - 1,) are the per-step relative headings of the planar (horizontal) positions
    ``pxy`` (T, 2), measured from the direction ``e_ref``. At low speed a step's direction is
    noise, and a noisy step that reverses adds a turn of about pi to the accumulated heading:
    two of them leave every later step one full turn (2 pi) off, the same direction but,
    to an HMM averaging headings over demos, a different value. The robust heading is that of
    chords: causally, from the last anchor (the start, then the end of the previous chord)
    to the first point at least ``distance`` away, accumulated chord to chord from
    ``e_ref`` (0 before the first chord). Each step keeps its own direction (so decoding is
    unchanged) on the branch nearest the robust heading. ``distance <= 0``: ``psi``
    unchanged.
    """
    if distance <= 0 or psi.size == 0:
        return psi
    robust = np.empty(psi.shape[0])
    ax, ay = float(pxy[0, 0]), float(pxy[0, 1])
    ex, ey = float(e_ref[0]), float(e_ref[1])
    acc = 0.0
    xs, ys = pxy[1:, 0].tolist(), pxy[1:, 1].tolist()
    for k in range(psi.shape[0]):
        cx, cy = xs[k] - ax, ys[k] - ay
        n = math.hypot(cx, cy)
        if n >= distance:
            cx, cy = cx / n, cy / n
            acc += math.atan2(ex * cy - ey * cx, ex * cx + ey * cy)
            ex, ey, ax, ay = cx, cy, xs[k], ys[k]
        robust[k] = acc
    return psi - 2 * np.pi * np.round((psi - robust) / (2 * np.pi))
