"""Causal invariant encoding of a position stream, one sample at a time."""

from __future__ import annotations

import math
from collections import deque

import numpy as np

__all__ = ["OnlineInvariantEncoder"]

class OnlineInvariantEncoder:
    """Causal invariant encoding of a position stream, one sample at a time.

    Parameters
    ----------
    features : {"heading", "curvature", "angular_rate"}
    window : float
        Seconds of past samples in the one-sided polynomial fit.
    polyorder : int
        Degree of the fit (2: position, velocity, acceleration).
    moving_speed : float
        m/s above which the tangent is defined (below it the previous one is held).
    ref_distance : float
        Travel (m) over which the reference heading is measured.
    max_samples : int
        At most this many past samples in the fit (bounds the work at high rates).
    reference_heading : float, optional
        A fixed reference heading (radians; the offline encoder's ``reference="task"``):
        the relative heading is then measured from it as soon as the motion moves, instead
        of from the displacement over the first ``ref_distance``.

    ``update(t, x, y)`` returns ``(speed, feature)``; ``position`` is the smoothed current
    position, ``heading`` the current absolute heading, ``reference`` the reference heading
    (``None`` until established).
    """

    def __init__(self, features: str = "heading", window: float = 0.25, polyorder: int = 2,
                 moving_speed: float = 0.02, ref_distance: float = 0.03,
                 max_samples: int = 64, reference_heading: float | None = None):
        if features not in ("heading", "curvature", "angular_rate"):
            raise ValueError(f"unknown invariant feature {features!r}")
        if not window > 0 or polyorder < 1 or max_samples < 2:
            raise ValueError("window must be > 0, polyorder >= 1, max_samples >= 2")
        self.features = features
        self.window = float(window)
        self.polyorder = int(polyorder)
        self.moving_speed = float(moving_speed)
        self.ref_distance = float(ref_distance)
        self.max_samples = int(max_samples)
        self.reference_heading = None if reference_heading is None else float(reference_heading)
        self.reset()

    def reset(self):
        self._buf = deque(maxlen=self.max_samples)
        self.position = None
        self.start = None
        self.reference = self.reference_heading
        self.heading = None  # absolute heading of the held tangent
        self._psi = 0.0
        self._prev_pos = None
        self.speed = 0.0
        self.feature = 0.0

    def update(self, t: float, x: float, y: float):
        buf = self._buf
        buf.append((t, x, y))
        while len(buf) > 2 and buf[0][0] < t - self.window:
            buf.popleft()
        a = np.asarray(buf)
        n = a.shape[0]
        if n == 1:
            pos, vel = a[0, 1:], np.zeros(2)
        else:
            # A full-degree fit through a handful of samples amplifies noise at the end
            # point: at least three samples per coefficient beyond the line.
            deg = min(self.polyorder, max(1, (n - 1) // 3))
            u = (a[:, 0] - t) / self.window
            V = u[:, None] ** np.arange(deg + 1)
            coef = np.linalg.solve(V.T @ V, V.T @ a[:, 1:])
            pos, vel = coef[0], coef[1] / self.window
        if self.start is None:
            self.start = pos.copy()
        speed = float(np.hypot(vel[0], vel[1]))
        moving = speed > self.moving_speed
        dphi = 0.0
        if self.reference is None:
            # Until the reference direction is known the tangent is the reference (as
            # offline, where the tangent before moving is the reference): psi = 0.
            disp = pos - self.start
            if math.hypot(disp[0], disp[1]) >= self.ref_distance:
                self.reference = math.atan2(disp[1], disp[0])
                self.heading = math.atan2(vel[1], vel[0]) if moving else self.reference
                self._psi = math.remainder(self.heading - self.reference, 2 * math.pi)
        elif self.heading is None:  # a fixed reference: the tangent is it until moving
            if moving:
                self.heading = math.atan2(vel[1], vel[0])
                self._psi = math.remainder(self.heading - self.reference, 2 * math.pi)
        elif moving:
            dphi = math.remainder(math.atan2(vel[1], vel[0]) - self.heading, 2 * math.pi)
            self.heading += dphi
            self._psi += dphi
        if self.features == "heading":
            feat = self._psi if self.reference is not None else 0.0
        elif self.features == "curvature":
            step = 0.0 if self._prev_pos is None else float(np.hypot(*(pos - self._prev_pos)))
            feat = dphi / step if step > 0 else 0.0
        else:
            dt = t - buf[-2][0] if n > 1 else 0.0
            feat = dphi / dt if dt > 0 else 0.0
        self._prev_pos = pos
        self.position = pos
        self.speed, self.feature = speed, float(feat)
        return self.speed, self.feature

