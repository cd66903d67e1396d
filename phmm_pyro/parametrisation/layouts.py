"""phi(lambda): what f is, for each parametrisation, behind one protocol.

Every layout has ``size`` (M), ``names()`` (M labels), ``encode(...) -> f`` (D_demos, M) and
``decode(f, bar) -> (log_durations (Q, N), means (Q, N, K, D), covs (Q, N, K, D, D))``, the
raw parameters before projection (:mod:`phmm_pyro.parametrisation.projection`). ``decode``
is torch end to end (autograd flows from f to the parameters) and creates every tensor on
the device of ``f`` / ``bar``.

- ``state`` (:class:`StateLayout`): f indexed by state, additive (log state durations,
  means, covariances' upper triangles);
- ``relative`` (:class:`RelativeLayout`): indexed by state in relative units (log duration
  ratios, log speed gains, gains on the magnitude of signed features);
- ``effects`` (:class:`~phmm_pyro.parametrisation.effects.EffectsLayout`): a few coordinates
  shared by every primitive, with the primitive's own parameters as loadings.

Self-transitions enter f as log expected state durations, ``-log(1 - a_ii)``: an additive
change keeps them valid (a duration of at least one sample) and averages well, where
logits of demos that pass through a state in one sample sit at -14 and dominate any mean.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from ..ops.chain import stay_of
from ..ops.thmm import THMMParams
from .arrays import expand, namespace

__all__ = ["ADAPTABLE", "PARAMETRISATIONS", "SIGNED_FLOOR", "RelativeLayout", "StateLayout",
           "check_adapt", "log_duration", "make_layout"]

ADAPTABLE = ("transitions", "means", "covariances")
PARAMETRISATIONS = ("state", "relative", "effects")
# Default e of each parametrisation's signed gains. relative: per state mean (radians);
# effects: against the mean square of the trained profile over a whole motion, mostly near
# 0 outside a detour's sidestep, so e = 0.1 shrank a detour's gain a third of the way to 1
# (README).
SIGNED_FLOOR = {"relative": 0.1, "effects": 0.03}
EPS = 1e-6


def log_duration(stay):
    """log of the expected number of samples in a state, ``-log(1 - a_ii)`` (>= 0); torch
    or NumPy."""
    xp = namespace(stay)
    return -xp.log1p(-xp.clip(stay, 0.0, 1 - EPS))


def check_adapt(adapt: Sequence[str]) -> tuple:
    """The adapted blocks in canonical order; ``ValueError`` for an unknown one."""
    unknown = set(adapt) - set(ADAPTABLE)
    if unknown:
        raise ValueError(f"unknown adaptable parameters {sorted(unknown)}; expected a "
                         f"subset of {ADAPTABLE}")
    return tuple(a for a in ADAPTABLE if a in adapt)


def _symmetric(chunk, iu, D: int):
    """(..., D*(D+1)/2) upper triangles -> (..., D, D) symmetric matrices (torch or NumPy,
    ``iu`` in the same namespace)."""
    out = chunk.new_zeros(*chunk.shape[:-1], D, D) if isinstance(chunk, torch.Tensor) else \
        np.zeros((*chunk.shape[:-1], D, D))
    out[..., iu[0], iu[1]] = chunk
    out[..., iu[1], iu[0]] = chunk
    return out


class StateLayout:
    """Per-state additive changes (``state``, the first implementation)."""

    #: f is read off each demo's one-step EM adaptation lambda_d (``encode(lambda_d, bar)``).
    needs_adaptation = True
    #: ``decode`` takes NumPy f and bar too (:mod:`phmm_pyro.parametrisation.arrays`).
    numpy_decode = True

    def __init__(self, bar: THMMParams, adapt: Sequence[str] = ADAPTABLE):
        self.adapt = check_adapt(adapt)
        self.N, self.K, self.D = bar.means.shape[-3:]
        self.iu = torch.triu_indices(self.D, self.D, device=bar.means.device)
        self.iu_np = self.iu.cpu().numpy()
        self.sizes = {"transitions": self.N, "means": self.N * self.K * self.D,
                      "covariances": self.N * self.K * self.iu.shape[1]}

    def to(self, device) -> StateLayout:
        """Move the layout's index tensors to ``device`` (in place; returns self)."""
        self.iu = torch.triu_indices(self.D, self.D, device=device)
        return self

    @property
    def size(self) -> int:
        return sum(self.sizes[a] for a in self.adapt)

    def names(self) -> list[str]:
        out = []
        for a in self.adapt:
            if a == "transitions":
                out += [f"log_duration[{i}]" for i in range(self.N)]
            elif a == "means":
                out += [f"mean[{i},{k},{d}]" for i in range(self.N) for k in range(self.K)
                        for d in range(self.D)]
            else:
                out += [f"cov[{i},{k},{r},{c}]" for i in range(self.N) for k in range(self.K)
                        for r, c in self.iu.T.tolist()]
        return out

    def _chunks(self, f: torch.Tensor) -> dict:
        out, pos = {}, 0
        for a in self.adapt:
            out[a] = f[..., pos:pos + self.sizes[a]]
            pos += self.sizes[a]
        return out

    def flatten(self, p: THMMParams):
        """(..., size) from parameters with leading dimensions ``...`` (torch or NumPy)."""
        numpy = isinstance(p.means, np.ndarray)
        lead = p.means.shape[:-3]
        iu = self.iu_np if numpy else self.iu
        parts = []
        for a in self.adapt:
            if a == "transitions":
                parts.append(log_duration(stay_of(p.trans)))
            elif a == "means":
                parts.append(p.means.reshape(*lead, -1))
            else:
                parts.append(p.covs[..., iu[0], iu[1]].reshape(*lead, -1))
        return np.concatenate(parts, -1) if numpy else torch.cat(parts, -1)

    def encode(self, p: THMMParams, bar: THMMParams, **_) -> torch.Tensor:
        """f of adapted parameters ``p`` (leading dimension D_demos)."""
        return self.flatten(p) - self.flatten(bar)

    def decode(self, f, bar: THMMParams):
        """Raw parameters of the models ``lambda_bar + f`` for f (Q, size); torch, or NumPy
        with a NumPy ``bar``."""
        Q = f.shape[0]
        numpy = isinstance(f, np.ndarray)
        c = self._chunks(f + self._flat_bar(bar) if numpy else f + self.flatten(bar))
        N, K, D = self.N, self.K, self.D
        log_dur = c["transitions"] if "transitions" in c else \
            expand(log_duration(stay_of(bar.trans)), Q, N)
        means = c["means"].reshape(Q, N, K, D) if "means" in c else \
            expand(bar.means, Q, N, K, D)
        covs = _symmetric(c["covariances"].reshape(Q, N, K, -1),
                          self.iu_np if numpy else self.iu, D) \
            if "covariances" in c else expand(bar.covs, Q, N, K, D, D)
        return log_dur, means, covs

    def _flat_bar(self, bar: THMMParams):
        """:meth:`flatten` of a NumPy ``bar``, once per bar object."""
        cached = self.__dict__.get("_flat_cache")
        if cached is None or cached[0] is not bar.means:
            cached = self._flat_cache = (bar.means, self.flatten(bar))
        return cached[1]


class RelativeLayout(StateLayout):
    """Per-state changes in units that mean the same in every primitive (``relative``).

    - transitions: log ratio of each state's expected duration (as in ``state``);
    - means: the time (phase) dimension additively; the speed (dimension 1, positive) as a
      log gain ``log(mu_d / mu_bar)``; every signed feature (heading, curvature) as a gain on
      its magnitude ``c - 1`` with ``c = (mu_d mu_bar + e^2) / (mu_bar^2 + e^2)``
      (``e = signed_floor``), so that mirrored primitives (left / right) agree in sign;
    - covariances: in the units of the primitive's own spread (signed by the mean, for the
      same reason), after removing the mean gains, which scale them already.
    """

    def __init__(self, bar: THMMParams, adapt: Sequence[str] = ADAPTABLE,
                 signed_floor: float = 0.1):
        super().__init__(bar, adapt)  # the same blocks and sizes as the state layout
        if self.D < 3:
            raise ValueError("relative parametrisations need time, speed and a signed feature")
        self.e2 = float(signed_floor) ** 2

    numpy_decode = False  # torch only: NumPy queries decode in torch (converted)

    def names(self) -> list[str]:
        out = []
        for a in self.adapt:
            if a == "transitions":
                out += [f"log_duration_ratio[{i}]" for i in range(self.N)]
            elif a == "means":
                kinds = ["phase_shift", "log_speed_gain"] + ["gain"] * (self.D - 2)
                out += [f"{kinds[d]}[{i},{k},{d}]" for i in range(self.N)
                        for k in range(self.K) for d in range(self.D)]
            else:
                out += [f"rel_cov[{i},{k},{r},{c}]" for i in range(self.N)
                        for k in range(self.K) for r, c in self.iu.T.tolist()]
        return out

    def _gains(self, means, bar):
        """Per-state gain of each dimension (..., N, K, D): 1 (time), speed ratio, gains."""
        mb = bar.means
        speed = means[..., 1:2].clamp_min(EPS) / mb[..., 1:2].clamp_min(EPS)
        signed = (means[..., 2:] * mb[..., 2:] + self.e2) / (mb[..., 2:] ** 2 + self.e2)
        return torch.cat([torch.ones_like(speed), speed, signed], -1)

    @staticmethod
    def _cov_scale(g):
        return g.abs().clamp_min(0.05)

    @staticmethod
    def _unit(bar):
        """The primitive's own signed spread per dimension (N, K, D)."""
        sd = torch.sqrt(torch.diagonal(bar.covs, dim1=-2, dim2=-1))
        one = torch.ones_like(sd)
        sign = torch.where(bar.means < 0, -one, one)
        return sd * torch.cat([one[..., :2], sign[..., 2:]], -1)

    def encode(self, p: THMMParams, bar: THMMParams, **_) -> torch.Tensor:
        lead = p.means.shape[:-3]
        parts = []
        g = self._gains(p.means, bar)
        for a in self.adapt:
            if a == "transitions":
                parts.append(log_duration(torch.diagonal(p.trans, dim1=-2, dim2=-1)) -
                             log_duration(torch.diagonal(bar.trans)))
            elif a == "means":
                m = torch.cat([p.means[..., :1] - bar.means[..., :1], torch.log(g[..., 1:2]),
                               g[..., 2:] - 1.0], -1)
                parts.append(m.reshape(*lead, -1))
            else:
                s = self._cov_scale(g) if "means" in self.adapt else torch.ones_like(g)
                u = self._unit(bar)
                c = p.covs / (s[..., :, None] * s[..., None, :])
                rel = (c - bar.covs) / (u[..., :, None] * u[..., None, :])
                parts.append(rel[..., self.iu[0], self.iu[1]].reshape(*lead, -1))
        return torch.cat(parts, -1)

    def decode(self, f: torch.Tensor, bar: THMMParams):
        Q = f.shape[0]
        N, K, D = self.N, self.K, self.D
        c = self._chunks(f)
        log_dur = log_duration(torch.diagonal(bar.trans)).expand(Q, N)
        if "transitions" in c:
            log_dur = log_dur + c["transitions"]
        means = bar.means.expand(Q, N, K, D)
        g = torch.ones_like(means)
        if "means" in c:
            m = c["means"].reshape(Q, N, K, D)
            g = torch.cat([g[..., :1], torch.exp(m[..., 1:2]), 1.0 + m[..., 2:]], -1)
            means = torch.cat([bar.means[..., :1] + m[..., :1], bar.means[..., 1:] * g[..., 1:]],
                              -1)
        covs = bar.covs.expand(Q, N, K, D, D)
        if "covariances" in c:
            u = self._unit(bar)
            r = _symmetric(c["covariances"].reshape(Q, N, K, -1), self.iu, D)
            covs = bar.covs + r * (u[..., :, None] * u[..., None, :])
        s = self._cov_scale(g)
        return log_dur, means, covs * (s[..., :, None] * s[..., None, :])


def make_layout(bar: THMMParams, adapt: Sequence[str] = ADAPTABLE,
                parametrisation: str = "state", signed_floor: float = 0.1,
                signed_gain: str = "slope", kinds: Sequence[str] | None = None,
                path: str = "free", thmm=None):
    """The map between tHMM parameters and f for a parametrisation (module docstring);
    ``kinds`` (``effects`` only): what each observed feature is, as its encoder declares;
    ``path`` (``effects`` only, :class:`~.effects.EffectsLayout`): ``geometric`` (or
    ``auto`` where the features allow it) needs ``thmm``, whose profile (of ``bar``) gives
    the path length of a slope gain."""
    if parametrisation == "state":
        return StateLayout(bar, adapt)
    if parametrisation == "relative":
        return RelativeLayout(bar, adapt, signed_floor)
    if parametrisation == "effects":
        from .effects import EffectsLayout

        profile = None if thmm is None or path == "free" else thmm.generate(params=bar)[:2]
        return EffectsLayout(bar, adapt, signed_floor, signed_gain, kinds, path, profile)
    raise ValueError(f"unknown parametrisation {parametrisation!r}; expected one of "
                     f"{list(PARAMETRISATIONS)}")
