"""The options of online recognition, in one frozen object."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from .rule import DisagreementRule

__all__ = ["RecognizerConfig"]


@dataclass(frozen=True)
class RecognizerConfig:
    """Options of :class:`~phmm_pyro.online.OnlineRecognizer` (defaults: the measured best,
    ``benchmarks/online.py``; see the README's "Online recognition").

    Attributes
    ----------
    rule : DisagreementRule
    durations : int or tuple of float
        Number of log-spaced duration hypotheses (phase time axis; 64), or the hypotheses
        themselves in seconds (one value: the duration is known).
    duration_margin : float
        The grid spans the training durations divided / multiplied by this.
    duration_bandwidth : float
        Kernel width (in log duration) of each primitive's duration prior.
    rate_adapt : bool
        Adapt transitions and evidence to a stream period that differs from the training one.
    reference : {"measured", "start"}
        Relative heading from the measured reference direction (as offline) or from each
        primitive's mean start heading (a known task frame; measured no better here).
    feature_noise : float or tuple of F floats
        Standard deviation of the causal features' estimation error added to every state's
        feature variances: a fraction of the typical state spread (float) or absolute
        values. 0 keeps the offline model exactly.
    jacobian : bool
        Include the per-sample 1 / T_j of the phase coordinate (off: measured better).
    duration_aware : bool
        Move each state's speed mean with the duration hypothesis (phase axis only).
    position : bool
        Add the position channel (:class:`~phmm_pyro.online.PositionModel`; phase axis and
        stored demonstrations only).
    position_floor : float
        Standard deviation floor of the position channel, as a fraction of the demos' mean
        path length (one value for all primitives).
    position_weight : float
        Weight of each sample's position evidence relative to its tHMM evidence in the
        posterior (> 0; the rule has its own, ``DisagreementRule.position_weight``).
    paths : bool
        With ``position``, also weigh the motion against every stored demonstration at the
        same time since the start (:class:`~phmm_pyro.online.DemoPaths`).
    paths_sigma : float
        Its standard deviation, as a fraction of the demos' mean path length.
    template : bool
        With ``position``, the phase template of the position model (off: only where the
        motion starts, and the demo paths).
    model : {"thmm", "phmm"}
        The states each primitive is filtered with: lambda_bar (f = 0, the offline
        recognition of :mod:`phmm_pyro.describe`) or its PHMM parameterised for the
        environment and the primitive's name without modifiers (measured no better). Never
        the spoken sentence: the recognition does not assume what it checks.
    window, polyorder, max_samples : float, int, int
        The causal encoder's fit (:class:`~phmm_pyro.online.OnlineInvariantEncoder`).
    moving_speed, ref_distance : float, optional
        The encoder's moving threshold and reference distance; default from the models
        (20 % of the slowest primitive's peak state speed; 10 % of the shortest mean path,
        at most the offline encoder's reference distance).
    """

    rule: DisagreementRule = field(default_factory=DisagreementRule)
    durations: int | tuple = 64
    duration_margin: float = 1.5
    duration_bandwidth: float = 0.1
    rate_adapt: bool = True
    reference: str = "measured"
    feature_noise: float | tuple = 0.25
    jacobian: bool = False
    duration_aware: bool = True
    position: bool = True
    position_floor: float = 0.005
    position_weight: float = 1.0
    paths: bool = True
    paths_sigma: float = 0.02
    template: bool = True
    model: str = "thmm"
    window: float = 0.25
    polyorder: int = 2
    max_samples: int = 64
    moving_speed: float | None = None
    ref_distance: float | None = None

    def __post_init__(self):
        for name in ("durations", "feature_noise"):  # sequences as tuples: hashable, frozen
            v = getattr(self, name)
            if np.ndim(v) > 0:
                object.__setattr__(self, name, tuple(float(x) for x in np.ravel(v)))
        if not isinstance(self.rule, DisagreementRule):
            raise TypeError(f"rule must be a DisagreementRule, got {type(self.rule).__name__}")
        if self.reference not in ("measured", "start"):
            raise ValueError(f"reference must be 'measured' or 'start', got {self.reference!r}")
        if self.model not in ("phmm", "thmm"):
            raise ValueError(f"model must be 'phmm' or 'thmm', got {self.model!r}")
        if not (math.isfinite(self.position_weight) and self.position_weight > 0):
            raise ValueError(f"position_weight must be > 0, got {self.position_weight}")
        if np.ndim(self.durations) == 0 and int(self.durations) < 1:
            raise ValueError(f"durations must be >= 1 hypotheses, got {self.durations}")
        if not self.duration_margin >= 1 or not self.duration_bandwidth > 0:
            raise ValueError("duration_margin must be >= 1 and duration_bandwidth > 0")

    @classmethod
    def from_options(cls, options: Mapping | None = None, **overrides) -> RecognizerConfig:
        """From a mapping of option names (e.g. Hydra's ``recognizer.*``); ``rule`` may be
        a mapping of :class:`DisagreementRule` fields. Unknown names raise ``TypeError``
        naming them."""
        opts = {**dict(options or {}), **overrides}
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(opts) - known)
        if unknown:
            raise TypeError(f"unknown recognizer option(s) {unknown}; known: {sorted(known)}")
        if isinstance(opts.get("rule"), Mapping):
            opts["rule"] = DisagreementRule(**opts["rule"])
        return cls(**opts)

    def replace(self, **changes) -> RecognizerConfig:
        """A copy with ``changes`` (``dataclasses.replace``)."""
        return dataclasses.replace(self, **changes)
