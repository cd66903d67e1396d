"""The embedded synthetic navigation scenario (docs/design.md section 3).

The paper's haptic data is not public; this generator reproduces its design. Seven primitives,
25 demonstrations each, combining no adverb / ``fast`` / ``slow`` with box sizes 1, 2, 3
(``env_box_size``). The start pose is fixed (origin, heading +y); a square box of side
``BOX_UNIT * box_size`` metres sits ahead on the centre line, centred at ``(0, BOX_Y)``.

Geometry (h = half the box side):

- ``go straight``: a straight line of ``STRAIGHT_LENGTH``;
- ``turn left`` / ``turn right``: ``TURN_LEAD`` straight, a quarter circle of radius
  ``TURN_RADIUS``, ``TURN_LEAD`` straight;
- ``go to the left/right of the box``: a smooth sidestep reaching a lateral offset
  ``A = (1 + CLEARANCE) h`` (the box is cleared by a margin proportional to its half-size)
  at the box, then ``BESIDE_LENGTH`` straight alongside it;
- ``go behind the box left/right``: a smooth detour of the same lateral extent ``A`` at the
  box, returning to the centre line behind it at ``y = 2 BOX_Y``.

The box size therefore changes the detours' lateral extent (and length, hence duration) and
leaves the turns and ``go straight`` unchanged. Timing follows a minimum-jerk profile along
the path (at rest at both ends) with the duration ``length / NORMAL_SPEED`` scaled by the
adverb (``fast`` x0.6, ``slow`` x1.6). Each demonstration adds human-like variation: duration
jitter, a smooth asymmetric time warp, smooth low-frequency lateral deviations vanishing at
both ends, and white sensor noise; samples are taken at ``RATE`` Hz.

:func:`ground_truth` gives the noise-free trajectory for any primitive, adverb and box size
(also outside 1-3): what evaluation compares generated motions against.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..ops.kinematics import arc_length as _arc_length
from .format import Demonstration, DemonstrationSet

__all__ = [
    "PRIMITIVES",
    "ADVERBS",
    "BOX_SIZES",
    "ScenarioConfig",
    "sentence_for",
    "ground_truth",
    "ground_truth_path",
    "make_navigation_dataset",
    "box_rectangle",
    "box_obstacles",
]

PRIMITIVES = (
    "go straight",
    "turn right",
    "turn left",
    "go to the right of the box",
    "go to the left of the box",
    "go behind the box left",
    "go behind the box right",
)
ADVERBS = (None, "fast", "slow")
BOX_SIZES = (1.0, 2.0, 3.0)
DETOUR_PRIMITIVES = PRIMITIVES[3:]


@dataclass(frozen=True)
class ScenarioConfig:
    """Constants of the scenario; the defaults are the shipped dataset."""

    rate: float = 50.0  # Hz
    normal_speed: float = 0.5  # mean speed along the path without adverb, m/s
    adverb_factor: tuple = (("fast", 0.6), ("slow", 1.6))  # duration multipliers
    box_unit: float = 0.2  # box side per unit of box_size, m
    box_y: float = 1.2  # box centre ahead of the start, m
    clearance: float = 1.0  # lateral margin as a multiple of the box half-size
    straight_length: float = 2.4
    turn_radius: float = 0.8
    turn_lead: float = 0.4
    beside_length: float = 0.3
    duration_jitter: float = 0.08  # std of log duration
    warp: float = 0.15  # std of the time-warp amplitude (|warp| < 1 keeps time monotone)
    lateral_dev: float = 0.015  # std of the first lateral deviation harmonic, m
    noise: float = 0.0005  # sensor noise std, m

    def factor(self, adverb: str | None) -> float:
        if adverb is None:
            return 1.0
        table = dict(self.adverb_factor)
        if adverb not in table:
            raise ValueError(f"unknown adverb {adverb!r}; expected one of None, {sorted(table)}")
        return table[adverb]


DEFAULT = ScenarioConfig()


def sentence_for(primitive: str, adverb: str | None) -> str:
    """The description of a demonstration, e.g. ``go behind the box left fast``."""
    _check_primitive(primitive)
    return primitive if adverb is None else f"{primitive} {adverb}"


def box_rectangle(box_size: float, cfg: ScenarioConfig = DEFAULT) -> tuple[float, float, float]:
    """(centre_x, centre_y, side) of the box for a given size."""
    return 0.0, cfg.box_y, cfg.box_unit * float(box_size)


def box_obstacles(env, cfg: ScenarioConfig = DEFAULT) -> list[tuple[float, float, float, float]]:
    """The scene's obstacles for an environment ``{"box_size": s}``, as axis-aligned
    rectangles ``(x_min, y_min, x_max, y_max)`` (what generated detours must clear)."""
    box = float(env["box_size"])
    if not np.isfinite(box) or box <= 0:
        return []
    cx, cy, side = box_rectangle(box, cfg)
    return [(cx - side / 2, cy - side / 2, cx + side / 2, cy + side / 2)]


def _check_primitive(primitive: str) -> None:
    if primitive not in PRIMITIVES:
        raise ValueError(f"unknown primitive {primitive!r}; expected one of {list(PRIMITIVES)}")


def _check_box(box_size: float) -> float:
    box_size = float(box_size)
    if not np.isfinite(box_size) or box_size <= 0:
        raise ValueError(f"box_size must be a positive finite number, got {box_size!r}")
    return box_size


def ground_truth_path(
    primitive: str, box_size: float = 2.0, n: int = 2001, cfg: ScenarioConfig = DEFAULT
) -> np.ndarray:
    """The noise-free geometric path as ``n`` points, shape (n, 2), dense and smooth.

    Points are equally spaced in the path's own parameter (not in arc length).
    """
    _check_primitive(primitive)
    h = 0.5 * cfg.box_unit * _check_box(box_size)
    amp = (1.0 + cfg.clearance) * h
    u = np.linspace(0.0, 1.0, n)
    if primitive == "go straight":
        return np.stack([np.zeros_like(u), cfg.straight_length * u], axis=1)
    if primitive.startswith("turn"):
        sign = 1.0 if primitive == "turn left" else -1.0
        lead, r = cfg.turn_lead, cfg.turn_radius
        arc = 0.5 * np.pi * r
        total = 2 * lead + arc
        s = u * total
        pts = np.empty((n, 2))
        a = s <= lead
        pts[a] = np.stack([np.zeros(a.sum()), s[a]], axis=1)
        b = (s > lead) & (s <= lead + arc)
        ang = (s[b] - lead) / r
        # Circle centred at (-sign r, lead): turning left goes towards -x.
        pts[b] = np.stack([-sign * r * (1 - np.cos(ang)), lead + r * np.sin(ang)], axis=1)
        c = s > lead + arc
        pts[c] = np.stack([-sign * (r + (s[c] - lead - arc)), np.full(c.sum(), lead + r)], axis=1)
        return pts
    # Detours: facing +y, "left" is -x and "right" is +x.
    side = -1.0 if primitive.endswith("left") or "left of" in primitive else 1.0
    if primitive.startswith("go behind"):
        y = 2.0 * cfg.box_y * u
        x = side * amp * np.sin(0.5 * np.pi * y / cfg.box_y) ** 2
        return np.stack([x, y], axis=1)
    # go to the left/right of the box: sidestep up to the box, then alongside it.
    y_end = cfg.box_y + cfg.beside_length
    y = y_end * u
    x = side * amp * np.sin(0.5 * np.pi * np.minimum(y / cfg.box_y, 1.0)) ** 2
    return np.stack([x, y], axis=1)


def _min_jerk(tau: np.ndarray) -> np.ndarray:
    tau = np.clip(tau, 0.0, 1.0)
    return 10 * tau**3 - 15 * tau**4 + 6 * tau**5


def nominal_duration(
    primitive: str, adverb: str | None = None, box_size: float = 2.0, cfg: ScenarioConfig = DEFAULT
) -> float:
    """Duration of the noise-free motion in seconds."""
    length = _arc_length(ground_truth_path(primitive, box_size, cfg=cfg))[-1]
    return float(length / cfg.normal_speed * cfg.factor(adverb))


def _trajectory(path, duration, rate, warp=0.0, lateral=None):
    """Sample a path with a minimum-jerk time law; optional warp and lateral deviation."""
    n = int(round(duration * rate)) + 1
    t = np.arange(n) / rate
    tau = t / t[-1]
    # A monotone time warp: tau + w sin(2 pi tau) / (2 pi), derivative 1 + w cos(.) > 0.
    tau_w = tau + warp * np.sin(2 * np.pi * tau) / (2 * np.pi)
    s_path = _arc_length(path)
    s = _min_jerk(tau_w) * s_path[-1]
    xy = np.stack([np.interp(s, s_path, path[:, 0]), np.interp(s, s_path, path[:, 1])], axis=1)
    if lateral is not None:
        # Offset along the path normal by a smooth function of progress vanishing at the ends.
        tang = np.gradient(path, s_path, axis=0)
        tang /= np.linalg.norm(tang, axis=1, keepdims=True)
        normal = np.stack([-tang[:, 1], tang[:, 0]], axis=1)
        nrm = np.stack([np.interp(s, s_path, normal[:, 0]), np.interp(s, s_path, normal[:, 1])],
                       axis=1)
        xy = xy + lateral(s / s_path[-1])[:, None] * nrm
    return t, xy


def ground_truth(
    primitive: str,
    adverb: str | None = None,
    box_size: float = 2.0,
    cfg: ScenarioConfig = DEFAULT,
) -> tuple[np.ndarray, np.ndarray]:
    """The noise-free trajectory ``(t, xy)`` of a primitive for an adverb and box size.

    ``t`` has shape (T,), sampled at ``cfg.rate``; ``xy`` has shape (T, 2). Box sizes outside
    the training range (e.g. 0.8, 4, 5) are allowed: that is what extrapolation is judged on.
    """
    path = ground_truth_path(primitive, box_size, cfg=cfg)
    duration = nominal_duration(primitive, adverb, box_size, cfg)
    return _trajectory(path, duration, cfg.rate)


def make_navigation_dataset(
    seed: int = 0, n_per_primitive: int = 25, cfg: ScenarioConfig = DEFAULT,
    primitives: tuple = PRIMITIVES,
) -> DemonstrationSet:
    """Generate the navigation dataset: ``n_per_primitive`` demos for each primitive.

    Demo ``i`` of a primitive uses combination ``i mod 9`` of (adverb x box size), so with
    25 demos every combination appears at least twice. Deterministic given ``seed``.
    """
    rng = np.random.default_rng(seed)
    combos = [(a, b) for a in ADVERBS for b in BOX_SIZES]
    demos = []
    for primitive in primitives:
        _check_primitive(primitive)
        for i in range(n_per_primitive):
            adverb, box = combos[i % len(combos)]
            path = ground_truth_path(primitive, box, cfg=cfg)
            duration = nominal_duration(primitive, adverb, box, cfg)
            duration *= float(np.exp(cfg.duration_jitter * rng.standard_normal()))
            warp = float(np.clip(cfg.warp * rng.standard_normal(), -0.6, 0.6))
            coef = cfg.lateral_dev * rng.standard_normal(3) / np.arange(1, 4)

            def lateral(p, coef=coef):
                k = np.arange(1, 4)[:, None]
                return (coef[:, None] * np.sin(k * np.pi * p[None, :])).sum(axis=0)

            t, xy = _trajectory(path, duration, cfg.rate, warp=warp, lateral=lateral)
            xy = xy + cfg.noise * rng.standard_normal(xy.shape)
            demos.append(
                Demonstration(
                    demo_id=f"{primitive.replace(' ', '_')}-{i:02d}",
                    sentence=sentence_for(primitive, adverb),
                    primitive=primitive,
                    t=t,
                    xy=xy,
                    env={"box_size": box},
                )
            )
    return DemonstrationSet(demos)
