"""Invariant encoding of planar motion: (t, x, y) <-> (t, speed, curvature | heading | rate).

For planar translation the invariant description reduces to the speed profile and the signed
curvature (De Schutter 2010; the paper's Section V). With ``d_k = p_{k+1} - p_k``:

- speed ``v_k = |d_k| / dt_k`` (``v_{T-1} = 0``: no step follows the last sample);
- tangent ``e_k = d_k / |d_k|`` while moving (speed above ``moving_fraction`` times the demo's
  peak speed, and above ``min_speed``), else the previous tangent held (``e_{-1}`` is the reference direction);
- turning angle ``dphi_k = atan2(e_{k-1} x e_k, e_{k-1} . e_k)``;
- ``curvature``: ``kappa_k = dphi_k / |d_k|`` while moving, else 0;
- ``heading``: relative heading ``psi_k = sum_{j <= k} dphi_j`` (rotation- and
  translation-invariant, first order: errors do not accumulate);
- ``angular_rate``: ``omega_k = dphi_k / dt_k``.

The reference direction comes from the displacement over the first ``ref_distance`` of travel,
not from the first tangent, which at rest is noise (docs/design.md section 4). Positions are smoothed
(Savitzky-Golay, ``smoothing`` seconds) before differentiation unless ``smoothing=None``.

Decoding integrates from a start pose ``(x0, y0, phi0)``::

    phi_k = phi0 + psi_k,   p_{k+1} = p_k + v_k dt_k [cos phi_k, sin phi_k].

With ``smoothing=None`` and ``moving_fraction=0`` the round trip is exact up to rounding.

3-D motions (docs/design.md section 4). ``heading`` extends to 3-D as the direction of travel in
the start frame: the frame turned by the reference heading about the vertical (z) axis, which keeps
what gravity fixes. Each step's direction is its horizontal heading relative to the reference (as
in the plane) and its elevation ``el_k = atan2(dz_k, |dxy_k|)``; the HMM observes ``[speed,
heading, elevation]`` and decoding integrates ``p_{k+1} = p_k + v_k dt_k [cos el_k cos phi_k, cos
el_k sin phi_k, sin el_k]``. This was chosen over speed + curvature + torsion because it is first
order like the planar heading (torsion is a third derivative of noisy positions; errors in it
accumulate twice), and measured: on the 3-D reaching scenario with the default smoothing the round
trip stays well within 1 % of the path length (``tests/test_invariants.py``). The derivative
features (curvature, angular rate) are planar only.

:class:`PositionEncoder` (``features="position"``) skips all of this: the HMM observes the
task-space coordinates themselves, in any dimension, and decoding is the identity. Each encoder's
``kinds(dim)`` says what each observed feature is (speed, angle, signed, position), which the
``effects`` parametrisation's coordinates follow.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ._encoder_state import _settings_from_state, _settings_state
from ._smoothing import curvature_turns, heading_branches, smooth_positions
from .ops.kinematics import path_length

__all__ = [
    "FEATURES",
    "REFERENCES",
    "EncodedTrajectory",
    "InvariantEncoder",
    "PositionEncoder",
    "InvariantTrajectory",
    "encode",
    "decode",
    "mean_start_pose",
    "reference_elevation",
    "reference_heading",
]

FEATURES = ("curvature", "heading", "angular_rate")
REFERENCES = ("demo", "task")


@dataclass(frozen=True)
class InvariantTrajectory:
    """An encoded trajectory.

    Attributes
    ----------
    t : ndarray (T,)
    speed : ndarray (T,)
        m/s; the last entry is 0.
    feature : ndarray (T,)
        Curvature (rad/m), relative heading (rad) or angular rate (rad/s).
    kind : str
        Which of :data:`FEATURES` ``feature`` holds.
    start : ndarray (3,)
        ``(x0, y0, phi_ref)``: start position (after smoothing) and reference heading.
    """

    t: np.ndarray
    speed: np.ndarray
    feature: np.ndarray
    kind: str
    start: np.ndarray
    elevation: np.ndarray | None = None

    @property
    def values(self) -> np.ndarray:
        """``(T, 2)`` array ``[speed, feature]`` (3-D: ``(T, 3)`` with the elevation): the
        HMM's observed features."""
        cols = [self.speed, self.feature] + ([] if self.elevation is None else [self.elevation])
        return np.stack(cols, axis=1)


@dataclass(frozen=True)
class EncodedTrajectory:
    """A trajectory as the HMM sees it: ``values`` (T, F) named ``names``, and the ``start``
    that decoding needs (for :class:`PositionEncoder`: the first position)."""

    t: np.ndarray
    values: np.ndarray
    start: np.ndarray
    names: tuple


def _check_kind(kind: str) -> str:
    if kind not in FEATURES:
        raise ValueError(f"unknown invariant feature {kind!r}; expected one of {FEATURES}")
    return kind


def _check_path(t, xy, dims=(2,)):
    t = np.asarray(t, dtype=np.float64)
    xy = np.asarray(xy, dtype=np.float64)
    if t.ndim != 1 or t.shape[0] < 2:
        raise ValueError(f"expected t of shape (T,) with T >= 2, got {t.shape}")
    if xy.ndim != 2 or xy.shape[0] != t.shape[0] or xy.shape[1] not in dims:
        shapes = " or ".join(f"({t.shape[0]}, {d})" for d in dims)
        raise ValueError(f"expected positions of shape {shapes}, got {xy.shape}")
    if not (np.isfinite(t).all() and np.isfinite(xy).all()):
        raise ValueError("t and xy must be finite")
    if (np.diff(t) <= 0).any():
        raise ValueError("t must be strictly increasing")
    return t, xy


def reference_heading(xy: np.ndarray, ref_distance: float = 0.03, ref_fraction: float = 0.1):
    """Heading of the displacement from the start to the first point at least ``d`` away.

    ``d = min(ref_distance, ref_fraction * path length)`` so that small motions (LASA, in
    metres) still get a meaningful reference. Returns 0 for a path that never moves.
    """
    disp = xy - xy[0]
    dist = np.linalg.norm(disp, axis=1)
    length = path_length(xy)
    if length <= 1e-9 or dist.max() <= 1e-9:
        return 0.0
    d = min(ref_distance, ref_fraction * length)
    far = np.flatnonzero(dist >= d)
    j = int(far[0]) if far.size else int(np.argmax(dist))
    return float(np.arctan2(disp[j, 1], disp[j, 0]))


def reference_elevation(xyz: np.ndarray, ref_distance: float = 0.03,
                        ref_fraction: float = 0.1) -> float:
    """Elevation of the displacement from the start to the first point at least ``d`` away
    (``d`` as in :func:`reference_heading`): the direction the slow first steps are given."""
    disp = xyz - xyz[0]
    dist = np.linalg.norm(disp, axis=1)
    length = path_length(xyz)
    if length <= 1e-9 or dist.max() <= 1e-9:
        return 0.0
    far = np.flatnonzero(dist >= min(ref_distance, ref_fraction * length))
    j = int(far[0]) if far.size else int(np.argmax(dist))
    return float(np.arctan2(disp[j, 2], np.linalg.norm(disp[j, :2])))


@dataclass(frozen=True)
class InvariantEncoder:
    """Encode/decode trajectories with fixed settings (what a config selects).

    Parameters
    ----------
    features : {"curvature", "heading", "angular_rate"}
    smoothing : float or None
        Savitzky-Golay window in seconds (``None`` disables smoothing).
    polyorder : int
        Savitzky-Golay polynomial order.
    moving_fraction : float
        A step counts as moving when its speed exceeds this fraction of the peak speed.
    ref_distance : float
        Travel (m) over which the reference heading is measured.
    min_speed : float
        Absolute floor (m/s) below which a step never counts as moving (rounding noise).
    reference : {"demo", "task"}
        The direction headings are measured from: ``"demo"``, each demonstration's own
        (the displacement over its first ``ref_distance``); ``"task"``, one direction of
        the task frame for every motion, ``task_heading`` (fitted by
        :meth:`fit_reference` as the training demos' mean start heading). The per-demo
        reference is rotation-invariant but takes each demo's onset deviation as a
        rotation of the whole demo (docs/design.md, "Reference direction").
    task_heading : float or None
        Radians; the task frame's reference heading (``reference="task"``).
    branch_distance : float
        ``features="heading"``: travel (m; at most a tenth of the path) of the chords whose
        accumulated heading picks each step's whole turn (``_smoothing.heading_branches``),
        so that noisy slow steps cannot leave the rest of a demo 2 pi off; decoding is
        unchanged. 0 (default): off.
    """

    features: str = "heading"
    smoothing: float | None = 0.5
    polyorder: int = 3
    moving_fraction: float = 0.2
    ref_distance: float = 0.03
    min_speed: float = 1e-6
    reference: str = "demo"
    task_heading: float | None = None
    branch_distance: float = 0.0

    def __post_init__(self):
        _check_kind(self.features)
        if not 0 <= self.moving_fraction < 1:
            raise ValueError(f"moving_fraction must be in [0, 1), got {self.moving_fraction}")
        if self.reference not in REFERENCES:
            raise ValueError(f"reference must be one of {REFERENCES}, got {self.reference!r}")
        if self.task_heading is not None and not np.isfinite(self.task_heading):
            raise ValueError(f"task_heading must be finite, got {self.task_heading!r}")
        if not (np.isfinite(self.branch_distance) and self.branch_distance >= 0):
            raise ValueError(f"branch_distance must be >= 0, got {self.branch_distance!r}")

    def fit_reference(self, paths) -> InvariantEncoder:
        """With ``reference="task"`` and no ``task_heading``: this encoder with
        ``task_heading`` the circular mean of the start headings of ``paths`` (an iterable
        of ``(t, positions)``: the training demos); otherwise ``self``."""
        if self.reference != "task" or self.task_heading is not None:
            return self
        phi = [reference_heading(smooth_positions(*_check_path(t, p, dims=(2, 3)),
                                                  self.smoothing, self.polyorder)[:, :2],
                                 self.ref_distance) for t, p in paths]
        if not phi:
            raise ValueError("fit_reference needs at least one demonstration")
        mean = float(np.arctan2(np.mean(np.sin(phi)), np.mean(np.cos(phi))))
        return replace(self, task_heading=mean)

    def _phi_ref(self, p) -> float:
        if self.reference == "demo":
            return reference_heading(p[:, :2], self.ref_distance)
        if self.task_heading is None:
            raise ValueError("reference='task' needs task_heading: fit it to the training "
                             "demonstrations with fit_reference(paths)")
        return float(self.task_heading)

    def _branches(self, p, psi, e_ref):
        dist = min(self.branch_distance, 0.1 * path_length(p))
        return heading_branches(p[:, :2], psi, e_ref, dist) if dist > 0 else psi

    def state_dict(self) -> tuple[dict, dict]:
        """``({}, settings)``: an encoder has no fitted arrays; its settings (every field)
        are JSON-able metadata. Raises ``RuntimeError`` for an attribute that is not a
        field, so that a new setting cannot be lost silently."""
        return _settings_state(self)

    @classmethod
    def from_state(cls, arrays, meta) -> InvariantEncoder:
        """The encoder of :meth:`state_dict`'s output (``ValueError`` for an unknown or
        invalid setting, or for any tensor)."""
        return _settings_from_state(cls, arrays, meta)

    @property
    def names(self) -> tuple:
        """Names of the observed features of planar motions."""
        return ("speed", self.features)

    def value_names(self, dim: int = 2) -> tuple:
        """Names of the observed features for ``dim``-D motions."""
        return self.names + (("elevation",) if dim == 3 else ())

    def kinds(self, dim: int = 2) -> tuple:
        """What each of :meth:`value_names` is (``parametrisation.effects.KINDS``): speed
        ``"speed"``, heading and elevation ``"angle"``, curvature and rate ``"signed"``;
        ``ValueError`` (one line) for 3-D derivative features or another dimension."""
        if dim not in (2, 3) or (dim == 3 and self.features != "heading"):
            raise ValueError(f"features={self.features} is planar only; {dim}-D motions take "
                             "features=direction3d (or heading, 3-D) or features=position")
        angle = "angle" if self.features == "heading" else "signed"
        return ("speed", angle) + (("angle",) if dim == 3 else ())

    def mean_start(self, starts) -> np.ndarray:
        """The mean of start poses ``(n, D + 1)``: positions averaged, reference heading by
        circular mean."""
        return mean_start_pose(starts)

    def decode_values(self, t, values, start) -> np.ndarray:
        """Positions (T, D) from the observed features (T, F) of :meth:`encode`."""
        values = np.asarray(values, dtype=np.float64)
        elevation = values[:, 2] if values.shape[1] == 3 else None
        return decode(t, values[:, 0], values[:, 1], self.features, start, elevation)

    def encode(self, t, xy) -> InvariantTrajectory:
        t, xy = _check_path(t, xy, dims=(2, 3))
        if xy.shape[1] == 3:
            return self._encode_3d(t, xy)
        p = smooth_positions(t, xy, self.smoothing, self.polyorder)
        dt = np.diff(t)
        d = np.diff(p, axis=0)
        step = np.linalg.norm(d, axis=1)
        v = step / dt
        peak = v.max()
        moving = v > max(self.moving_fraction * peak, self.min_speed)
        phi_ref = self._phi_ref(p)
        e_ref = np.array([np.cos(phi_ref), np.sin(phi_ref)])
        # Tangent: defined while moving, the previous one held elsewhere (e_{-1} = e_ref).
        safe = np.where(step > 0, step, 1.0)[:, None]
        e_raw = d / safe
        idx = np.where(moving, np.arange(len(v)), -1)
        idx = np.maximum.accumulate(idx)
        e = np.where((idx >= 0)[:, None], e_raw[np.maximum(idx, 0)], e_ref)
        e_prev = np.vstack([e_ref, e[:-1]])
        cross = e_prev[:, 0] * e[:, 1] - e_prev[:, 1] * e[:, 0]
        dot = (e_prev * e).sum(axis=1)
        dphi = np.arctan2(cross, dot)
        if self.features != "heading":
            dphi = curvature_turns(dphi, moving, step, t, self.smoothing, self.polyorder)
        if self.features == "heading":
            f = self._branches(p, np.cumsum(dphi), e_ref)
            f = np.append(f, f[-1])
        elif self.features == "curvature":
            f = np.where(step > 0, dphi / safe[:, 0], 0.0)
            f = np.append(f, 0.0)
        else:
            f = np.append(dphi / dt, 0.0)
        speed = np.append(v, 0.0)
        return InvariantTrajectory(
            t=t, speed=speed, feature=f, kind=self.features,
            start=np.array([p[0, 0], p[0, 1], phi_ref]),
        )

    def _encode_3d(self, t, xyz) -> InvariantTrajectory:
        if self.features != "heading":
            raise ValueError(f"3-D motions are encoded with features=heading (direction in the "
                             f"start frame) or features=position, not {self.features!r}")
        p = smooth_positions(t, xyz, self.smoothing, self.polyorder)
        dt = np.diff(t)
        d = np.diff(p, axis=0)
        step = np.linalg.norm(d, axis=1)
        v = step / dt
        moving = v > max(self.moving_fraction * v.max(), self.min_speed)
        horiz = np.linalg.norm(d[:, :2], axis=1)
        phi_ref = self._phi_ref(p)
        e_ref = np.array([np.cos(phi_ref), np.sin(phi_ref)])
        # Horizontal tangent where the step moves and is not (numerically) vertical; the
        # previous one held elsewhere, as in the plane. Elevation held while not moving.
        has_h = moving & (horiz > 1e-9 * np.maximum(step, 1e-300))
        e_raw = d[:, :2] / np.where(horiz > 0, horiz, 1.0)[:, None]
        idx = np.maximum.accumulate(np.where(has_h, np.arange(len(v)), -1))
        e = np.where((idx >= 0)[:, None], e_raw[np.maximum(idx, 0)], e_ref)
        e_prev = np.vstack([e_ref, e[:-1]])
        cross = e_prev[:, 0] * e[:, 1] - e_prev[:, 1] * e[:, 0]
        dphi = np.arctan2(cross, (e_prev * e).sum(axis=1))
        psi = self._branches(p, np.cumsum(dphi), e_ref)
        el_raw = np.arctan2(d[:, 2], horiz)
        jdx = np.maximum.accumulate(np.where(moving, np.arange(len(v)), -1))
        el = np.where(jdx >= 0, el_raw[np.maximum(jdx, 0)], reference_elevation(p,
                                                                                self.ref_distance))
        return InvariantTrajectory(
            t=t, speed=np.append(v, 0.0), feature=np.append(psi, psi[-1]), kind=self.features,
            start=np.array([p[0, 0], p[0, 1], p[0, 2], phi_ref]),
            elevation=np.append(el, el[-1]),
        )

    def decode(self, t, speed, feature, start=(0.0, 0.0, 0.0), elevation=None) -> np.ndarray:
        return decode(t, speed, feature, self.features, start, elevation)


@dataclass(frozen=True)
class PositionEncoder:
    """Task-space coordinates as the HMM's features (``features="position"``), any dimension.

    No invariance: a primitive is learnt where it was demonstrated. ``smoothing`` as for
    :class:`InvariantEncoder` (``None``: the positions as recorded).
    """

    features: str = "position"
    smoothing: float | None = None
    polyorder: int = 3

    def __post_init__(self):
        if self.features != "position":
            raise ValueError(f"PositionEncoder has features='position', got {self.features!r}")

    def state_dict(self) -> tuple[dict, dict]:
        """``({}, settings)``, as :meth:`InvariantEncoder.state_dict`."""
        return _settings_state(self)

    @classmethod
    def from_state(cls, arrays, meta) -> PositionEncoder:
        """The encoder of :meth:`state_dict`'s output, as :meth:`InvariantEncoder.from_state`."""
        return _settings_from_state(cls, arrays, meta)

    def value_names(self, dim: int = 2) -> tuple:
        return ("x", "y", "z")[:dim] if dim <= 3 else tuple(f"p{i}" for i in range(dim))

    def kinds(self, dim: int = 2) -> tuple:  # every feature a task-frame coordinate
        return ("position",) * int(dim)

    def encode(self, t, pos) -> EncodedTrajectory:
        t = np.asarray(t, dtype=np.float64)
        pos = np.asarray(pos, dtype=np.float64)
        if pos.ndim != 2 or pos.shape[0] != t.shape[0] or t.ndim != 1 or t.shape[0] < 2:
            raise ValueError(f"expected t (T,) and positions (T, D) with T >= 2, got "
                             f"{t.shape} and {pos.shape}")
        if not (np.isfinite(t).all() and np.isfinite(pos).all()):
            raise ValueError("t and positions must be finite")
        p = smooth_positions(t, pos, self.smoothing, self.polyorder)
        return EncodedTrajectory(t, p, p[0].copy(), self.value_names(p.shape[1]))

    def mean_start(self, starts) -> np.ndarray:
        return np.asarray(starts, dtype=np.float64).mean(axis=0)

    def decode_values(self, t, values, start=None) -> np.ndarray:
        return np.asarray(values, dtype=np.float64).copy()


def mean_start_pose(starts) -> np.ndarray:
    """Mean of start poses (n, D + 1) ``(x0, y0[, z0], phi0)``; the heading by circular
    mean."""
    st = np.asarray(starts, dtype=np.float64)
    phi = float(np.arctan2(np.mean(np.sin(st[:, -1])), np.mean(np.cos(st[:, -1]))))
    return np.append(st[:, :-1].mean(axis=0), phi)


def encode(t, xy, features: str = "heading", **kwargs) -> InvariantTrajectory:
    """Functional form of :meth:`InvariantEncoder.encode`."""
    return InvariantEncoder(features=features, **kwargs).encode(t, xy)


def decode(t, speed, feature, features: str = "heading", start=(0.0, 0.0, 0.0),
           elevation=None) -> np.ndarray:
    """Integrate an invariant description back to positions, shape (T, 2) (with
    ``elevation``: (T, 3)).

    Parameters
    ----------
    t, speed, feature : array (T,)
        Time (s), speed (m/s, may be slightly negative from regression: clipped at 0) and the
        feature of kind ``features``; ``speed[k]`` and ``feature[k]`` drive the step k -> k+1.
    start : (x0, y0, phi0), or (x0, y0, z0, phi0) with ``elevation``
        Start position and reference heading (radians).
    elevation : array (T,), optional
        3-D motions: the elevation of each step (radians; ``features="heading"`` only).
    """
    _check_kind(features)
    t = np.asarray(t, dtype=np.float64)
    speed = np.asarray(speed, dtype=np.float64)
    feature = np.asarray(feature, dtype=np.float64)
    if not (t.shape == speed.shape == feature.shape) or t.ndim != 1:
        raise ValueError(
            f"expected t, speed, feature of one shape (T,), got {t.shape}, {speed.shape}, "
            f"{feature.shape}"
        )
    if not (np.isfinite(t).all() and np.isfinite(speed).all() and np.isfinite(feature).all()):
        raise ValueError("decode: t, speed and feature must be finite")
    if elevation is not None:
        return _decode_3d(t, speed, feature, features, start, elevation)
    x0, y0, phi0 = (float(s) for s in start)
    dt = np.diff(t)
    v = np.clip(speed[:-1], 0.0, None)
    step = v * dt
    if features == "heading":
        psi = feature[:-1]
    elif features == "curvature":
        psi = np.cumsum(feature[:-1] * step)
    else:
        psi = np.cumsum(feature[:-1] * dt)
    phi = phi0 + psi
    dxy = step[:, None] * np.stack([np.cos(phi), np.sin(phi)], axis=1)
    out = np.empty((t.shape[0], 2))
    out[0] = (x0, y0)
    out[1:] = out[0] + np.cumsum(dxy, axis=0)
    return out


def _decode_3d(t, speed, feature, features, start, elevation) -> np.ndarray:
    elevation = np.asarray(elevation, dtype=np.float64)
    if features != "heading":
        raise ValueError("3-D decoding needs features='heading'")
    if elevation.shape != t.shape or not np.isfinite(elevation).all():
        raise ValueError(f"decode: elevation must be finite with shape {t.shape}, got "
                         f"{elevation.shape}")
    x0, y0, z0, phi0 = (float(s) for s in start)
    step = np.clip(speed[:-1], 0.0, None) * np.diff(t)
    phi, el = phi0 + feature[:-1], elevation[:-1]
    dxyz = step[:, None] * np.stack([np.cos(el) * np.cos(phi), np.cos(el) * np.sin(phi),
                                     np.sin(el)], axis=1)
    out = np.empty((t.shape[0], 3))
    out[0] = (x0, y0, z0)
    out[1:] = out[0] + np.cumsum(dxyz, axis=0)
    return out
