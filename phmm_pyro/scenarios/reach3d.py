"""A 3-D reaching task: four primitives of an end effector, one environment feature.

``reach forward``, ``reach up``, ``reach left`` and ``reach over the obstacle`` (which lifts
over an obstacle of height ``height``, the environment feature; the others ignore it), each
with no adverb, ``slow`` or ``fast``. Paths are minimum-jerk in time, start at a jittered
pose turned by a small random yaw about the vertical axis, and carry Gaussian position
noise: a stand-in for recorded end-effector data with ``x, y, z`` columns (docs/design.md
section 3), used by the test suite for the 3-D path through every component.
"""

from __future__ import annotations

import numpy as np

from ..data import Demonstration, DemonstrationSet
from .base import Scenario

__all__ = ["REACH_PRIMITIVES", "Reach3DScenario", "make_reach_dataset"]

REACH_PRIMITIVES = ("reach forward", "reach up", "reach left", "reach over the obstacle")
HEIGHTS = (0.1, 0.2, 0.3)
_SPEED = {None: 1.0, "slow": 1.5, "fast": 0.65}


def _path(primitive: str, height: float, s: np.ndarray) -> np.ndarray:
    """Positions (T, 3) along path parameter s in [0, 1], before rotation and offset."""
    if primitive == "reach forward":
        return np.stack([0.5 * s, 0.02 * np.sin(np.pi * s), 0.05 * np.sin(np.pi * s)], 1)
    if primitive == "reach up":
        return np.stack([0.15 * s, 0.0 * s, 0.4 * s], 1)
    if primitive == "reach left":
        return np.stack([0.3 * s, 0.3 * s ** 1.5, 0.1 * np.sin(np.pi * s)], 1)
    if primitive == "reach over the obstacle":
        return np.stack([0.6 * s, 0.0 * s, (height + 0.05) * np.sin(np.pi * s)], 1)
    raise KeyError(primitive)


def make_reach_dataset(seed: int = 0, n_per_primitive: int = 12, rate: float = 50.0,
                       noise: float = 0.001) -> DemonstrationSet:
    """``n_per_primitive`` demos of each primitive, cycling through adverbs and heights."""
    rng = np.random.default_rng(seed)
    demos = []
    for p in REACH_PRIMITIVES:
        for i in range(n_per_primitive):
            adverb = (None, "slow", "fast")[i % 3]
            height = HEIGHTS[(i // 3) % len(HEIGHTS)]
            duration = 2.0 * _SPEED[adverb] * rng.uniform(0.93, 1.07)
            t = np.arange(0.0, duration + 1e-9, 1.0 / rate)
            tau = t / t[-1]
            s = 10 * tau ** 3 - 15 * tau ** 4 + 6 * tau ** 5  # minimum jerk
            pos = _path(p, height, s) * rng.uniform(0.95, 1.05)
            yaw = rng.normal(0.0, 0.15)
            c, si = np.cos(yaw), np.sin(yaw)
            rot = np.array([[c, -si, 0.0], [si, c, 0.0], [0.0, 0.0, 1.0]])
            pos = pos @ rot.T + rng.normal(0.0, 0.01, size=3)
            pos = pos + rng.normal(0.0, noise, size=pos.shape)
            sentence = p if adverb is None else f"{p} {adverb}"
            demos.append(Demonstration(f"{p.replace(' ', '_')}-{i}", sentence, p, t, pos,
                                       {"height": height}))
    return DemonstrationSet(demos)


class Reach3DScenario(Scenario):
    """:func:`make_reach_dataset` as a scenario (cross-validated: no ground-truth metric)."""

    name = "reach3d"

    def __init__(self, seed: int = 0, n_per_primitive: int = 12, **kwargs):
        self.seed = int(seed)
        self.n_per_primitive = int(n_per_primitive)
        self.kwargs = dict(kwargs)

    def load(self):
        return make_reach_dataset(self.seed, self.n_per_primitive, **self.kwargs)
