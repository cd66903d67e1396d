"""What generation refuses, bounds and flags, and the geometry and kinematics it needs.

:class:`GenerationPolicy` holds the limits (README, "What generate refuses");
:func:`bound_motion` holds a generated motion to its primitive's demonstrations;
:func:`clear_obstacles` pushes a path out of rectangular obstacles; :func:`invariant_columns`
and :func:`path_invariants` give the speed and curvature columns of a generated motion;
:func:`demonstration_summary` measures the bounds at fit time.
"""

from __future__ import annotations

import numbers
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from ..data import DemonstrationSet
from ..errors import ConfigError
from ..ops.kinematics import arc_length, path_length, step_speed
from .errors import GenerationError

__all__ = ["GenerationPolicy", "bound_motion", "clear_obstacles", "demonstration_summary",
           "demos_clear_of", "invariant_columns", "nearest_demos", "path_invariants"]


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
                raise ConfigError(f"generation policy: {name} must be a finite number, "
                                 f"got {v!r}")
        if self.extrapolation_limit < 0 or self.obstacle_margin < 0:
            raise ConfigError("generation policy: extrapolation_limit and obstacle_margin "
                             "must be >= 0")
        if not 0 <= self.min_probability <= 1:
            raise ConfigError(f"generation policy: min_probability must be in [0, 1], got "
                             f"{self.min_probability!r}")
        if self.duration_factor < 1 or self.peak_speed_factor < 1:
            raise ConfigError("generation policy: duration_factor and peak_speed_factor must "
                             "be >= 1")
        if not isinstance(self.strict, bool):
            raise ConfigError(f"generation policy: strict must be true or false, got "
                             f"{self.strict!r}")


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
    v = step_speed(t, xy)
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
        if not (x1 >= x0 and y1 >= y0) or not np.isfinite([x0, y0, x1, y1]).all():
            raise ConfigError(f"obstacle {rect!r}: expected (x_min, y_min, x_max, y_max)")
        if x1 == x0 or y1 == y0:
            continue  # no area (a scene of a box 1e-17 wide): nothing a path can pass through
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


def bound_motion(policy: GenerationPolicy, prim: str, stats: Mapping, t, pos, speed, curv,
                 warnings: list, strict: bool):
    """Hold duration, peak speed and path length to the primitive's demonstrations.

    ``stats`` is the primitive's entry of :func:`demonstration_summary`; ``t`` (T,),
    ``pos`` (T, D), ``speed`` (T,) and ``curv`` (T,) or None describe the motion. Returns
    them, slowed down in time (resampled at the same step) when the peak speed exceeds
    ``policy.peak_speed_factor`` times the fastest demonstration's, with a line added to
    ``warnings``; raises :class:`GenerationError` for a duration or path length outside
    ``policy.duration_factor`` of the demonstrations' (or a speed limit under ``strict``).
    """
    pol = policy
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


def nearest_demos(paths: Sequence, demo_theta, theta, n_words: int, k: int = 5
                  ) -> list[np.ndarray]:
    """The ``k`` stored demonstration paths nearest to ``theta``, nearest first.

    ``paths``: a primitive's ``(env values (E,), positions (n, D))`` pairs (from
    :func:`demonstration_summary`); ``demo_theta`` (len(paths), P): their thetas, or None
    to compare the environment only (theta's last E components; ``n_words`` is theta's
    number of word components). The distance runs over theta's components, each scaled by
    its spread in the demonstrations.
    """
    if not paths:
        return []
    th = demo_theta
    if th is None or len(th) != len(paths):
        th = np.stack([e for e, _ in paths])
        theta = np.asarray(theta)[n_words:]
    th = np.asarray(th, dtype=np.float64)
    spread = th.std(0)
    use = spread > 1e-12
    d = (((th[:, use] - np.asarray(theta, dtype=np.float64)[use]) / spread[use]) ** 2
         ).sum(1)
    return [paths[i][1] for i in np.argsort(d, kind="stable")[:k]]


def demos_clear_of(paths: Sequence, env_names: Sequence[str],
                   obstacles: Callable[[Mapping[str, float]], Sequence]) -> bool:
    """Whether every stored demonstration keeps clear of the obstacles of its own scene
    (``obstacles(env)``), and there is at least one demonstration with an obstacle: only
    then are a primitive's generated paths pushed clear (a straight line taught through
    the box is left alone)."""
    clear = bool(paths)
    for env_values, xy in paths:
        env = dict(zip(env_names, map(float, env_values), strict=True))
        rects = list(obstacles(env))
        clear = clear and bool(rects)
        for x0, y0, x1, y1 in rects:
            if ((xy[:, 0] > x0) & (xy[:, 0] < x1) & (xy[:, 1] > y0) & (xy[:, 1] < y1)).any():
                clear = False
    return clear
