"""The units of a trained system: what the user's positions and times are divided by.

The library's fixed lengths and times (the first few centimetres that set an invariant
encoder's reference heading, moving thresholds, regularisers, floors) were set on
demonstrations whose median path length lies between 1 cm and 10 m (LASA 9 cm, the 3-D
reaches 58 cm, navigation 2.1 m) and whose median duration lies between 10 ms and 10 s (2-5 s).
:meth:`Units.of` reads two scales off the training demonstrations: the power of 1000 (one SI
prefix step) that brings their median path length into [0.01, 10), and the one that brings
their median duration there; :meth:`MotionLanguageSystem.fit
<phmm_pyro.system.MotionLanguageSystem.fit>` divides every position by the first and every
time by the second before any model sees them, and every output (generated positions and
times, speed, curvature, durations, the online recognizer's times and remainders) is
multiplied back. Demonstrations that differ by a power of 1000, in micrometres, millimetres,
metres or kilometres, in microseconds, milliseconds or seconds, therefore train the same
models on the same numbers (up to rounding) and generate the same motions up to the scale.
Data whose medians already lie in the working range (every shipped scenario) have scales 1
and are used exactly as they are.

A power of 1000, not the median itself: it keeps every model on data in the range it was
tuned for without moving data already in that range (the scenarios' results are unchanged),
and makes a change of units by an SI prefix exact. A factor that is not a power of 1000
(centimetres, inches, minutes) is brought into the working range, not removed: the answers
are close to, not the same as, those in metres.

Environment features stay in the user's units (the PHMM standardises theta); the scene's
obstacles are positions and are divided like them.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from ..data import Demonstration, DemonstrationSet
from ..errors import DataError
from ..ops.kinematics import path_length

__all__ = ["UNIT", "WORKING_RANGE", "Units", "prefix_step"]

#: [low, high) of the median path length and median duration the models are given
#: (high = 1000 low: one SI prefix step wide)
WORKING_RANGE = (0.01, 10.0)

#: The components of a generated motion's columns and how each scales: name -> (length
#: power, time power). Headings and phases do not scale.
COLUMN_POWERS = {"t": (0, 1), "x": (1, 0), "y": (1, 0), "z": (1, 0), "speed": (1, -1),
                 "curvature": (-1, 0), "angular_rate": (0, -1), "elapsed": (0, 1),
                 "duration": (0, 1)}


def prefix_step(value: float, what: str) -> float:
    """The power of 1000 ``s`` with ``value / s`` in :data:`WORKING_RANGE` (``value`` > 0,
    finite); ``DataError`` otherwise."""
    if not (np.isfinite(value) and value > 0):
        raise DataError(f"the demonstrations' median {what} is {value!r}: the units cannot "
                        "be read off them (a positive, finite median is needed)")
    low, high = WORKING_RANGE
    k = math.floor(math.log10(value / low) / 3)
    # log10 rounds: make low <= value / 1000**k < high hold exactly
    if value / 1000.0 ** k < low:
        k -= 1
    elif value / 1000.0 ** k >= high:
        k += 1
    return 1000.0 ** k


@dataclass(frozen=True)
class Units:
    """Length and time scales (user units per model unit); ``Units()`` is the identity."""

    length: float = 1.0
    time: float = 1.0

    def __post_init__(self):
        for name in ("length", "time"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not (
                    math.isfinite(v) and v > 0):
                raise ValueError(f"units: {name} scale must be a finite positive number, "
                                 f"got {v!r}")

    @classmethod
    def of(cls, dataset: DemonstrationSet) -> Units:
        """The scales of a training set: the powers of 1000 that bring its demonstrations'
        median path length and median duration into :data:`WORKING_RANGE` (module
        docstring)."""
        lengths = [path_length(np.asarray(d.pos, dtype=np.float64)) for d in dataset]
        durations = [float(d.t[-1] - d.t[0]) for d in dataset]
        return cls(prefix_step(float(np.median(lengths)), "path length"),
                   prefix_step(float(np.median(durations)), "duration"))

    @property
    def identity(self) -> bool:
        return self.length == 1.0 and self.time == 1.0

    def scale(self, name: str) -> float:
        """The factor from model units to the user's for a column ``name`` (1 for one that
        does not scale: headings, phases, probabilities)."""
        a, b = COLUMN_POWERS.get(name, (0, 0))
        return self.length ** a * self.time ** b

    # In: the user's units -> the model's --------------------------------------------------
    def dataset(self, dataset: DemonstrationSet) -> DemonstrationSet:
        """The demonstrations in the model's units (the same object when the identity)."""
        if self.identity:
            return dataset
        return DemonstrationSet([
            Demonstration(d.demo_id, d.sentence, d.primitive,
                          np.asarray(d.t, dtype=np.float64) / self.time,
                          np.asarray(d.pos, dtype=np.float64) / self.length, dict(d.env))
            for d in dataset])

    def trajectory(self, t, pos) -> tuple[np.ndarray, np.ndarray]:
        """``(t, positions)`` in the model's units."""
        t, pos = np.asarray(t, dtype=np.float64), np.asarray(pos, dtype=np.float64)
        if self.identity:
            return t, pos
        return t / self.time, pos / self.length

    def sample(self, t, x, y, z=None):
        """One online sample ``(t, x, y, z)`` in the model's units (non-numbers are left
        for the recognizer's own checks to refuse)."""
        if self.identity:
            return t, x, y, z
        try:
            return (float(t) / self.time, float(x) / self.length, float(y) / self.length,
                    None if z is None else float(z) / self.length)
        except (TypeError, ValueError):
            return t, x, y, z

    def obstacles(self, boxes: Sequence | None) -> list | None:
        """Axis-aligned boxes ``(x_min, y_min, x_max, y_max)`` in the model's units."""
        if boxes is None or self.identity:
            return boxes if boxes is None else list(boxes)
        return [tuple(float(v) / self.length for v in b) for b in boxes]

    # Out: the model's units -> the user's --------------------------------------------------
    def columns(self, columns: Mapping[str, np.ndarray]) -> dict:
        """A motion's columns in the user's units (:data:`COLUMN_POWERS`)."""
        if self.identity:
            return dict(columns)
        return {k: np.asarray(v) * self.scale(k) for k, v in columns.items()}

    def frame(self, frame):
        """A DataFrame's columns in the user's units (a copy; the same one when identity)."""
        if self.identity:
            return frame
        out = frame.copy()
        for c in out.columns:
            if self.scale(c) != 1.0:
                out[c] = out[c] * self.scale(c)
        return out

    def estimate(self, estimate):
        """An online estimate with its times (t, elapsed, duration) in the user's units."""
        if self.identity or estimate is None:
            return estimate
        fields = {f.name for f in dataclasses.fields(estimate)}
        return dataclasses.replace(estimate, **{
            k: getattr(estimate, k) * self.time for k in ("t", "elapsed", "duration")
            if k in fields and getattr(estimate, k) is not None})

    def scene(self, obstacles):
        """A scene's obstacles function (env -> boxes in the user's units) giving boxes in
        the model's units; None stays None."""
        if obstacles is None or self.identity:
            return obstacles
        return lambda env: self.obstacles(obstacles(env))

    def positions(self, paths: Sequence) -> list:
        """Paths (n, D) of the model's units in the user's."""
        return list(paths) if self.identity else [np.asarray(xy) * self.length for xy in paths]

    def paths(self, demos: Sequence, model_units: bool = False) -> list:
        """Stored demonstrations ``[(env, positions)]`` with positions in the user's units
        (as stored with ``model_units``)."""
        if self.identity or model_units:
            return list(demos)
        return [(env, np.asarray(xy) * self.length) for env, xy in demos]

    def statistics(self, stats: Mapping, model_units: bool = False) -> dict:
        """Stored demonstration statistics in the user's units (as stored with
        ``model_units``)."""
        out = dict(stats)
        if self.identity or model_units:
            return out
        time_keys, length_keys = ("duration", "durations"), ("path_length",)
        for k, v in stats.items():
            f = (self.time if k in time_keys else self.length if k in length_keys
                 else self.length / self.time if k == "peak_speed" else None)
            if f is not None:
                out[k] = (np.asarray(v, dtype=np.float64) * f).tolist() if isinstance(
                    v, list | tuple) else float(v) * f
        return out

    # File ----------------------------------------------------------------------------------
    def state(self) -> dict:
        return {"length": self.length, "time": self.time}

    @classmethod
    def from_state(cls, state: Mapping | None) -> Units:
        """From a model file's ``units`` entry; files written before it have none (scale
        1). ``ValueError`` for anything but finite positive ``length`` and ``time``."""
        if state is None:
            return cls()
        if not isinstance(state, Mapping) or set(state) != {"length", "time"}:
            raise ValueError(f"units: expected {{'length': ..., 'time': ...}}, got {state!r}")
        return cls(state["length"], state["time"])


UNIT = Units()
