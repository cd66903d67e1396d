"""The ``effects`` parametrisation: a few effect coordinates shared by every primitive.

Per demo, measured on the demonstration itself against the trained model's mean profile at
the demo's phases (a common phase grid, so no state index is involved):

- ``log_duration_ratio``: ``log(T_d / T_bar)``, T_bar the trained model's expected duration;
- ``log_speed_gain``: log of the demo's mean speed over the trained profile's;
- ``gain[j] - 1`` per signed feature j: the least-squares gain of the demo's feature on the
  trained profile, ``c = (sum u_d u_bar + e^2) / (sum u_bar^2 + e^2)`` (shrunk to 1 where the
  feature is ~0, e.g. going straight), with ``u = tan(feature)`` for ``signed_gain="slope"``
  (heading: the lateral slope relative to the start direction, which a detour scales in
  proportion to its lateral extent; 0 and +-90 degrees are fixed points, so a turn keeps its
  angle) or ``u = feature`` for ``"scale"``.

The primitive's own trained parameters are the loadings: the query's model is the trained
one with every state's expected duration scaled by the duration ratio, the speed means and
the signed feature means scaled by their gains (covariances by the local derivative of the
same maps), the phase means unchanged.

The coordinates are measured on the demos, not read off a per-demo EM adaptation: one EM
step from lambda_bar mis-estimates such global gains (a fast demo's samples are pulled
towards the trained model's fast states: the adapted speed gain came out at 0.2 where the
demo's is 0.5, and the path length with it). So this layout needs no adaptation
(``needs_adaptation = False``): its demo models lambda_d are ``decode(f_d)``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch

from ..ops.thmm import DTYPE, THMMParams
from .layouts import ADAPTABLE, check_adapt, log_duration

__all__ = ["EffectsLayout", "profile_speed"]


def profile_speed(thmm, params: THMMParams | None = None) -> float:
    """Mean speed of a tHMM's generated profile (what log speed gains are relative to)."""
    t_bar, mean_bar, _ = thmm.generate(params=params if params is not None else thmm.params_)
    return float(np.trapezoid(mean_bar[:, 0], t_bar) / t_bar[-1])


class EffectsLayout:
    """See the module docstring."""

    _SLOPE_CLIP = 1.4  # rad: |heading| beyond ~80 degrees enters the slope fit as 80
    needs_adaptation = False

    def __init__(self, bar: THMMParams, adapt: Sequence[str] = ADAPTABLE,
                 signed_floor: float = 0.1, signed_gain: str = "slope"):
        self.adapt = check_adapt(adapt)
        if signed_gain not in ("slope", "scale"):
            raise ValueError(f"signed_gain must be 'slope' or 'scale', got {signed_gain!r}")
        self.N, self.K, self.D = bar.means.shape[-3:]
        if self.D < 3:
            raise ValueError("relative parametrisations need time, speed and a signed feature")
        self.e2 = float(signed_floor) ** 2
        self.signed_gain = signed_gain

    def to(self, device) -> EffectsLayout:
        return self

    @property
    def size(self) -> int:
        return self.D

    def names(self) -> list[str]:
        return ["log_duration_ratio", "log_speed_gain"] + [
            f"{self.signed_gain}_gain_minus_1[{d}]" for d in range(2, self.D)]

    profile_speed = staticmethod(profile_speed)

    def _u(self, x):
        if self.signed_gain == "scale":
            return x
        return np.tan(np.clip(x, -self._SLOPE_CLIP, self._SLOPE_CLIP))

    def encode(self, adapted, bar: THMMParams, thmm=None, sequences=None) -> torch.Tensor:
        """(D_demos, size) coordinates of each demo (``sequences``: [t, features] arrays),
        measured against ``bar`` (``adapted`` is not used: see the module docstring)."""
        if thmm is None or sequences is None:
            raise ValueError("the effects parametrisation measures its coordinates on the "
                             "demonstrations: pass thmm and sequences")
        t_bar, mean_bar, _ = thmm.generate(params=bar)
        T_bar = float(t_bar[-1])
        phase_bar = t_bar / T_bar
        v_bar = profile_speed(thmm, bar)
        rows = []
        for seq in sequences:
            seq = np.asarray(seq, dtype=np.float64)
            t = seq[:, 0] - seq[0, 0]
            T = float(t[-1])
            v = float(np.trapezoid(seq[:, 1], t) / T)
            gains = []
            for j in range(2, self.D):
                ref = np.interp(t / T, phase_bar, mean_bar[:, j - 1])
                ud, ub = self._u(seq[:, j]), self._u(ref)
                c = (float(np.mean(ud * ub)) + self.e2) / (float(np.mean(ub ** 2)) + self.e2)
                gains.append(max(c, 0.05) - 1.0)
            rows.append([math.log(T / T_bar), math.log(max(v, 1e-12) / v_bar), *gains])
        return torch.as_tensor(np.array(rows), dtype=DTYPE, device=bar.means.device)

    def _loadings(self, bar: THMMParams):
        """What decode needs of ``bar`` alone (computed once per bar): its log durations
        (N,), time means (N, K, 1), speed means (N, K, 1), signed means (N, K, D-2), the
        mask of signed means inside (-90, 90) degrees and their tangents."""
        cached = self.__dict__.get("_bar_cache")
        if cached is not None and cached[0] is bar.means and cached[1] is bar.trans:
            return cached[2]
        h = bar.means[..., 2:]
        inside = h.abs() < 0.5 * math.pi
        out = (log_duration(torch.diagonal(bar.trans)), bar.means[..., :1],
               bar.means[..., 1:2], h, inside,
               torch.tan(torch.where(inside, h, torch.zeros_like(h))))
        self._bar_cache = (bar.means, bar.trans, out)
        return out

    def decode(self, f: torch.Tensor, bar: THMMParams):
        """Raw parameters for f (Q, size), torch end to end (see the module docstring)."""
        Q = f.shape[0]
        N, K, D = self.N, self.K, self.D
        bar_log_dur, time, speed, h, inside, tan = self._loadings(bar)
        log_dur = bar_log_dur + f[:, :1]  # (Q, N)
        c = (1.0 + f[:, 2:]).clamp_min(0.05)[:, None, None, :]  # (Q, 1, 1, D-2)
        speed_gain = torch.exp(f[:, 1:2])[:, None, None, :]  # (Q, 1, 1, 1)
        if self.signed_gain == "scale":
            signed, dsigned = h * c, c.expand(Q, N, K, D - 2)
        else:
            ct = c * tan
            signed = torch.where(inside, torch.atan(ct), h)
            dsigned = torch.where(inside, c * (1 + tan ** 2) / (1 + ct ** 2), 1.0)
        means = torch.cat([time.expand(Q, N, K, 1), speed * speed_gain, signed], -1)
        scale = torch.cat([torch.ones_like(speed_gain).expand(Q, N, K, 1),
                           speed_gain.expand(Q, N, K, 1), dsigned], -1)
        covs = bar.covs * (scale[..., :, None] * scale[..., None, :])
        return log_dur, means, covs
