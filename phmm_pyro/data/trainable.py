"""What a valid file may still lack for training: motion, sane time steps, variation.

:func:`check_trainable` refuses, before any fitting, the demonstrations a trained model could
not be saved and loaded with (the model-file loader requires every primitive's path lengths
and peak speed to be positive finite numbers): a demonstration that never moves or barely
moves, a time step far under the others, positions whose differences overflow.
:func:`teaching_gaps` reports, without refusing, a primitive taught from a single
demonstration or from demonstrations of a single environment value ("the mass was never
varied for this primitive"), for training and generation to warn about.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from ..errors import ModelFileError
from ..ops.kinematics import segment_lengths
from .format import DemonstrationSet
from .validate import DemonstrationFormatError

__all__ = ["MIN_EXTENT_FRACTION", "MIN_STEP_FRACTION", "TeachingGap", "check_trainable",
           "demo_motion", "teaching_gaps"]

#: A demonstration that moves less far from its start than this fraction of its primitive's
#: median demonstration is near-stationary.
MIN_EXTENT_FRACTION = 0.05
#: A time step under this fraction of the dataset's median time step is refused.
MIN_STEP_FRACTION = 1e-3


def demo_motion(demo) -> tuple[float, float]:
    """``(path length, extent)`` of a demonstration in its position units: the summed
    distance between samples and the largest distance from the start (``inf`` when the
    positions' differences overflow)."""
    pos = np.asarray(demo.pos, dtype=np.float64)
    with np.errstate(over="ignore", invalid="ignore"):
        steps = segment_lengths(pos)
        extent = np.linalg.norm(pos - pos[0], axis=1).max()
        length = steps.sum()
    length = float(length) if np.isfinite(steps).all() else np.inf
    return length, float(extent) if np.isfinite(extent) else np.inf


def check_trainable(dataset: DemonstrationSet, min_extent_fraction: float = MIN_EXTENT_FRACTION,
                    min_step_fraction: float = MIN_STEP_FRACTION,
                    source: str | None = None) -> DemonstrationSet:
    """Refuse a dataset the model could be fitted on but not saved and loaded with.

    Raises :class:`~phmm_pyro.data.DemonstrationFormatError` naming the first demonstration
    at fault, with ``problem``:

    - ``stationary``: it never moves (path length 0), or moves less far from its start than
      ``min_extent_fraction`` of its primitive's median extent (near-stationary: noise only);
    - ``time_step_too_small``: one of its time steps is under ``min_step_fraction`` of the
      median time step of the dataset (e.g. 1e-12 s among 0.02 s steps);
    - ``bad_value``: its positions are so large that their differences overflow.

    Returns the dataset, unchanged, when every check passes. The work is linear in the
    number of samples.
    """
    if not isinstance(dataset, DemonstrationSet):
        raise TypeError(f"expected a DemonstrationSet, got {type(dataset).__name__}")
    for name, v in (("min_extent_fraction", min_extent_fraction),
                    ("min_step_fraction", min_step_fraction)):
        if not 0 <= v < 1:
            raise ValueError(f"{name} must be in [0, 1), got {v!r}")

    def err(problem, message, demo):
        return DemonstrationFormatError(problem, message, demo.demo_id, source)

    motion = {id(d): demo_motion(d) for d in dataset}
    for d in dataset:
        length, extent = motion[id(d)]
        if not (np.isfinite(length) and np.isfinite(extent)):
            raise err("bad_value", "positions too large: the distance between samples "
                      "overflows (rescale the positions)", d)
        if length == 0 or extent == 0:
            raise err("stationary", "never moves (the position is the same throughout): "
                      "nothing to learn a motion from; remove it", d)
    for p in dataset.primitives:
        demos = [d for d in dataset if d.primitive == p]
        median = float(np.median([motion[id(d)][1] for d in demos]))
        for d in demos:
            extent = motion[id(d)][1]
            if extent < min_extent_fraction * median:
                raise err("stationary", f"near-stationary: it moves at most {extent:.3g} from "
                          f"its start, under {min_extent_fraction:g} of the {median:.3g} of "
                          f"the median {p!r} demonstration; remove it or check its units", d)
    steps = np.concatenate([np.diff(d.t) for d in dataset])
    floor = min_step_fraction * float(np.median(steps))
    for d in dataset:
        dt = np.diff(d.t)
        k = int(np.argmin(dt))
        if dt[k] < floor:
            raise err("time_step_too_small", f"time step {dt[k]:.3g} s between samples {k} and "
                      f"{k + 1}, under {min_step_fraction:g} of the dataset's median step "
                      f"{np.median(steps):.3g} s; resample it or check its time units", d)
    return dataset


@dataclass(frozen=True)
class TeachingGap:
    """What one primitive's demonstrations never varied.

    Attributes
    ----------
    primitive : str
    n_demos : int
        Its number of demonstrations.
    constant_env : dict[str, float]
        Environment features with one value over all its demonstrations, and that value.
    """

    primitive: str
    n_demos: int
    constant_env: dict = field(default_factory=dict)

    def __bool__(self) -> bool:
        return self.n_demos < 2 or bool(self.constant_env)

    def messages(self) -> list[str]:
        """One warning line per gap (empty when there is none), for training's log."""
        out = []
        if self.n_demos < 2:
            out.append(f"primitive {self.primitive!r} was taught from a single demonstration: "
                       "how it varies with the words and the scene comes from the other "
                       "primitives only")
        for name, v in self.constant_env.items():
            out.append(f"primitive {self.primitive!r}: the {name} was never varied for this "
                       f"primitive (every demonstration has {name} = {v:g}); its effect comes "
                       "from the other primitives only")
        return out

    def query_warnings(self, env: Mapping[str, float]) -> list[str]:
        """Warnings for a query of this primitive in ``env``: one per feature asked at a
        value it was never taught with (none for the value it was taught at)."""
        out = []
        for name, v in self.constant_env.items():
            if name in env and not np.isclose(float(env[name]), v, rtol=1e-9, atol=0.0):
                out.append(f"{name} = {float(env[name]):g}: the {name} was never varied for "
                           f"this primitive ({self.primitive!r} was taught only at {name} = "
                           f"{v:g}); its effect comes from the other primitives only")
        if self.n_demos < 2 and not out:
            out.append(f"{self.primitive!r} was taught from a single demonstration")
        return out

    def to_dict(self) -> dict:
        """JSON-able, for a model file's metadata."""
        return {"primitive": self.primitive, "n_demos": int(self.n_demos),
                "constant_env": {k: float(v) for k, v in self.constant_env.items()}}

    @classmethod
    def from_dict(cls, d) -> TeachingGap:
        """The inverse of :meth:`to_dict`, checked (``ModelFileError`` naming the entry)."""
        if not isinstance(d, Mapping) or set(d) != {"primitive", "n_demos", "constant_env"}:
            raise ModelFileError(f"teaching gap: expected primitive, n_demos, constant_env; "
                                 f"got {d!r}")
        p, n, env = d["primitive"], d["n_demos"], d["constant_env"]
        if not isinstance(p, str) or isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ModelFileError(f"teaching gap: bad primitive or n_demos in {d!r}")
        if not isinstance(env, Mapping) or not all(
                isinstance(k, str) and isinstance(v, int | float) and not isinstance(v, bool)
                and np.isfinite(v) for k, v in env.items()):
            raise ModelFileError(f"teaching gap of {p!r}: constant_env must map names to "
                                 f"finite numbers, got {env!r}")
        return cls(p, n, {k: float(v) for k, v in env.items()})


def teaching_gaps(dataset: DemonstrationSet) -> dict[str, TeachingGap]:
    """Per primitive (dataset order), what its demonstrations never varied.

    A gap is falsy when there is none; ``[m for g in gaps.values() for m in g.messages()]``
    are the warning lines of a training."""
    if not isinstance(dataset, DemonstrationSet):
        raise TypeError(f"expected a DemonstrationSet, got {type(dataset).__name__}")
    out = {}
    for p in dataset.primitives:
        demos = [d for d in dataset if d.primitive == p]
        const = {e: demos[0].env[e] for e in dataset.env_names
                 if all(d.env[e] == demos[0].env[e] for d in demos)}
        out[p] = TeachingGap(p, len(demos), const)
    return out
