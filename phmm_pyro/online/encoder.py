"""Causal encoding of a position stream, one sample at a time (the offline encoders'
features: planar or 3-D invariants, or the positions themselves)."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["OnlineInvariantEncoder"]

FEATURES = ("heading", "curvature", "angular_rate", "position")


class OnlineInvariantEncoder:
    """Causal encoding of a position stream, one sample at a time.

    Parameters
    ----------
    features : {"heading", "curvature", "angular_rate", "position"}
        ``heading`` in 3-D: the horizontal heading relative to the reference and the
        elevation of the direction of travel (as :class:`~phmm_pyro.invariants.InvariantEncoder`
        on x, y, z); ``position``: the coordinates themselves
        (:class:`~phmm_pyro.invariants.PositionEncoder`).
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
    dim : {2, 3}
        Coordinates per sample.
    smooth_positions : bool
        ``features="position"``: the fitted (smoothed) position as the feature; off, the
        sample as given (the offline ``PositionEncoder(smoothing=None)``).
    reference_heading : float, optional
        A fixed reference heading (radians; the offline encoder's ``reference="task"``):
        the relative heading is then measured from it as soon as the motion moves, instead
        of from the displacement over the first ``ref_distance``.

    ``update(t, *coords)`` returns ``values``, the observed features (F,): ``(speed,
    feature)`` in the plane, ``(speed, heading, elevation)`` in 3-D, the position with
    ``position``. ``speed`` and ``feature`` are its first two entries for the invariants;
    ``position`` is the smoothed current position, ``heading`` the current absolute
    (horizontal) heading, ``reference`` the reference heading (``None`` until established).
    """

    def __init__(self, features: str = "heading", window: float = 0.25, polyorder: int = 2,
                 moving_speed: float = 0.02, ref_distance: float = 0.03,
                 max_samples: int = 64, dim: int = 2, smooth_positions: bool = False,
                 reference_heading: float | None = None):
        if features not in FEATURES:
            raise ValueError(f"unknown online feature {features!r}; expected one of {FEATURES}")
        if not window > 0 or polyorder < 1 or max_samples < 2:
            raise ValueError("window must be > 0, polyorder >= 1, max_samples >= 2")
        if dim not in (2, 3) or (dim == 3 and features in ("curvature", "angular_rate")):
            raise ValueError(f"features={features} takes planar (2-D) motions, got {dim}-D")
        self.features = features
        self.window = float(window)
        self.polyorder = int(polyorder)
        self.moving_speed = float(moving_speed)
        self.ref_distance = float(ref_distance)
        self.max_samples = int(max_samples)
        self.dim = int(dim)
        self.smooth_positions = bool(smooth_positions)
        # A ring of past samples (t, coords) in one array: the fit's rows are a contiguous
        # slice of it, as they were of the array built from a queue (the same arithmetic).
        self._a = np.empty((2 * self.max_samples, 1 + self.dim))
        self._powers = [np.arange(d + 1) for d in range(self.polyorder + 1)]
        self.reference_heading = None if reference_heading is None else float(reference_heading)
        self.reset()

    def reset(self):
        self._lo = self._hi = 0
        self.position = None
        self.start = None
        self.reference = self.reference_heading
        self.heading = None  # absolute heading of the held tangent
        self._psi = 0.0
        self._el = 0.0
        self._el_set = False
        self._prev_pos = None
        self.speed = 0.0
        self.feature = 0.0
        self.values = None

    def _append(self, t, coords):
        a = self._a
        if self._hi == len(a):  # full: move the kept rows to the front
            n = self._hi - self._lo
            a[:n] = a[self._lo:self._hi]
            self._lo, self._hi = 0, n
        a[self._hi, 0] = t
        a[self._hi, 1:] = coords
        self._hi += 1
        if self._hi - self._lo > self.max_samples:
            self._lo += 1
        lim = t - self.window
        while self._hi - self._lo > 2 and a[self._lo, 0] < lim:
            self._lo += 1
        return a[self._lo:self._hi]

    def update(self, t: float, *coords):
        """Take one sample (``t``, then ``dim`` coordinates); returns :attr:`values`."""
        if len(coords) != self.dim:
            raise ValueError(f"expected {self.dim} coordinates, got {len(coords)}")
        a = self._append(t, coords)
        n = a.shape[0]
        if n == 1:
            pos, vel = a[0, 1:].copy(), np.zeros(self.dim)
        else:
            # A full-degree fit through a handful of samples amplifies noise at the end
            # point: at least three samples per coefficient beyond the line.
            deg = min(self.polyorder, max(1, (n - 1) // 3))
            u = (a[:, 0] - t) / self.window
            V = u[:, None] ** self._powers[deg]
            coef = np.linalg.solve(V.T @ V, V.T @ a[:, 1:])
            pos, vel = coef[0], coef[1] / self.window
        if self.start is None:
            self.start = pos.copy()
        if self.dim == 2:
            speed = float(np.hypot(vel[0], vel[1]))
            hspeed = speed
        else:
            hspeed = math.hypot(vel[0], vel[1])
            speed = math.sqrt(hspeed * hspeed + vel[2] * vel[2])
        moving = speed > self.moving_speed
        # 3-D: the horizontal tangent only where the step is not (numerically) vertical.
        turning = moving and (self.dim == 2 or hspeed > 1e-9 * speed)
        dphi = 0.0
        # 3-D: the elevation before moving is the start displacement's (as offline),
        # whatever gives the heading's reference.
        elevation_pending = self.dim == 3 and not self._el_set and (
            self.reference is None or self.reference_heading is not None)
        if self.reference is None:
            # Until the reference direction is known the tangent is the reference (as
            # offline, where the tangent before moving is the reference): psi = 0.
            disp = pos - self.start
            if math.hypot(disp[0], disp[1]) >= self.ref_distance:
                self.reference = math.atan2(disp[1], disp[0])
                self.heading = math.atan2(vel[1], vel[0]) if turning else self.reference
                self._psi = math.remainder(self.heading - self.reference, 2 * math.pi)
        elif self.heading is None:  # a fixed reference: the tangent is it until moving
            if turning:
                self.heading = math.atan2(vel[1], vel[0])
                self._psi = math.remainder(self.heading - self.reference, 2 * math.pi)
        elif turning:
            dphi = math.remainder(math.atan2(vel[1], vel[0]) - self.heading, 2 * math.pi)
            self.heading += dphi
            self._psi += dphi
        if elevation_pending:
            disp = pos - self.start
            if math.sqrt(disp @ disp) >= self.ref_distance:
                self._el = math.atan2(disp[2], math.hypot(disp[0], disp[1]))
        if self.features == "heading":
            feat = self._psi if self.reference is not None else 0.0
        elif self.features == "curvature":
            step = 0.0 if self._prev_pos is None else float(np.hypot(*(pos - self._prev_pos)))
            feat = dphi / step if step > 0 else 0.0
        elif self.features == "angular_rate":
            dt = t - a[-2, 0] if n > 1 else 0.0
            feat = dphi / dt if dt > 0 else 0.0
        else:
            feat = 0.0
        self._prev_pos = pos
        self.position = pos
        self.speed, self.feature = speed, float(feat)
        if self.features == "position":
            self.values = pos.copy() if self.smooth_positions else \
                np.array(coords, dtype=np.float64)
        elif self.dim == 2:
            self.values = np.array((self.speed, self.feature))
        else:
            if moving:
                self._el, self._el_set = math.atan2(vel[2], hspeed), True
            self.values = np.array((self.speed, self.feature, self._el))
        return self.values
