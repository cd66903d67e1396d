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

The path (``path="geometric"``; heading features: one speed and one angle of slope gain):
a lateral-slope gain ``c`` is a path whose lateral displacement from the start direction is
``c`` times the trained one at the same forward progress, so its length is
``L(c) = sum_k w_k sqrt(cos^2 phi_k + c^2 sin^2 phi_k)`` over the trained profile
(``phi_k`` its heading, ``w_k`` its share of the path length, ``L(1) = 1``). The first
coordinate is then the log duration ratio less ``log L(c)``, the part of the duration the
geometry does not explain, and ``decode`` adds ``log L(c)`` back: a dependency model
linear in the box extrapolates the gain, which is linear in a detour's width, and the path
length follows from the geometry (a detour's length is convex in its width: linear in
``log(T_d / T_bar)``, box 5 from boxes 1-3 came out 8 % short). ``path="free"``: the first
coordinate is the log duration ratio itself (the original layout).

The coordinates are measured on the demos, not read off a per-demo EM adaptation: one EM
step from lambda_bar mis-estimates such global gains (a fast demo's samples are pulled
towards the trained model's fast states: the adapted speed gain came out at 0.2 where the
demo's is 0.5, and the path length with it). So this layout needs no adaptation
(``needs_adaptation = False``): its demo models lambda_d are ``decode(f_d)``.

Which coordinate a feature gets is what the encoder declares it to be (``kinds``, one of
:data:`KINDS` per observed feature, e.g. ``InvariantEncoder.kinds(dim)``), not its index:

- ``"speed"`` (positive, at most one): the log speed gain;
- ``"angle"``: a gain per ``signed_gain`` (``"slope"``: on tan(angle), ``"scale"``: on the angle);
- ``"signed"`` (curvature, angular rate): a gain on the value (``"scale"``);
- ``"position"`` (a task-frame coordinate): a gain on the displacement from the trained
  profile's start, ``u = x - x_bar(0)`` (a detour's extent scales about where the motion
  begins; ``decode`` maps a state mean ``mu`` to ``x_bar(0) + c (mu - x_bar(0))``).

Without ``kinds`` the layout is the original one: speed first, every further feature per
``signed_gain`` (what the heading encoder declares, so its numbers are unchanged).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch

from ..ops.thmm import DTYPE, THMMParams
from .layouts import ADAPTABLE, check_adapt, log_duration

__all__ = ["EffectsLayout", "KINDS", "PATHS", "profile_speed"]

KINDS = ("speed", "angle", "signed", "position")
PATHS = ("auto", "geometric", "free")


def profile_speed(thmm, params: THMMParams | None = None) -> float:
    """Mean speed of a tHMM's generated profile (what log speed gains are relative to)."""
    t_bar, mean_bar, _ = thmm.generate(params=params if params is not None else thmm.params_)
    return float(np.trapezoid(mean_bar[:, 0], t_bar) / t_bar[-1])


class EffectsLayout:
    """See the module docstring."""

    _SLOPE_CLIP = 1.4  # rad: |heading| beyond ~80 degrees enters the slope fit as 80
    needs_adaptation = False

    def __init__(self, bar: THMMParams, adapt: Sequence[str] = ADAPTABLE,
                 signed_floor: float = 0.1, signed_gain: str = "slope",
                 kinds: Sequence[str] | None = None, path: str = "free", profile=None):
        self.adapt = check_adapt(adapt)
        if signed_gain not in ("slope", "scale"):
            raise ValueError(f"signed_gain must be 'slope' or 'scale', got {signed_gain!r}")
        self.N, self.K, self.D = bar.means.shape[-3:]
        self.e2 = float(signed_floor) ** 2
        self.signed_gain = signed_gain
        self.kinds = check_kinds(kinds, self.D)
        if self.kinds is None:
            if self.D < 3:
                raise ValueError("relative parametrisations need time, speed and a signed "
                                 "feature")
            self.kinds = ("speed",) + ("angle",) * (self.D - 2)
            self.declared = False
        else:
            self.declared = True
        # feature column (1-based in the model's dimensions) of each kind
        self.speed_dim = [d + 1 for d, k in enumerate(self.kinds) if k == "speed"]
        self.gain_dims = [d + 1 for d, k in enumerate(self.kinds) if k != "speed"]
        if path not in PATHS:
            raise ValueError(f"path must be one of {list(PATHS)}, got {path!r}")
        geometric_ok = (len(self.speed_dim) == 1 and len(self.gain_dims) == 1
                        and self._slope(self.gain_dims[0]))
        if path == "auto":  # geometric where the features and the profile allow it
            path = "geometric" if geometric_ok and profile is not None else "free"
        if path == "geometric":
            if not geometric_ok:
                raise ValueError("path='geometric' needs one speed and one angle feature "
                                 f"with slope gains; have kinds {list(self.kinds)} and "
                                 f"signed_gain={signed_gain!r}")
            if profile is None:
                raise ValueError("path='geometric' needs the trained profile (t, mean) of "
                                 "the tHMM (make_layout(..., thmm=thmm))")
            # the table in NumPy (the master copy: a tensor moved to ``meta`` has no data)
            # and as tensors on the model's device
            self._path_np = path_table(*profile, self.speed_dim[0], self.gain_dims[0])
        self.path = path
        self.to(bar.means.device)

    def to(self, device) -> EffectsLayout:
        if self.path == "geometric":
            self._path_table = tuple(torch.as_tensor(a, dtype=DTYPE, device=device)
                                     for a in self._path_np)
        return self

    def log_path_ratio(self, c):
        """``log L(c)`` (module docstring) for slope gains ``c`` (Q,), torch or NumPy."""
        if isinstance(c, np.ndarray):
            w, sin2, cos2 = self._path_np
            return np.log(np.sqrt(cos2 + c[:, None] ** 2 * sin2) @ w)
        w, sin2, cos2 = self._path_table
        return torch.log(torch.sqrt(cos2 + c[:, None] ** 2 * sin2) @ w)

    @property
    def size(self) -> int:
        return 1 + len(self.speed_dim) + len(self.gain_dims)

    @property
    def has_speed(self) -> bool:
        """Whether f[:, 1] is a log speed gain (what ``speed="pooled"`` pools)."""
        return bool(self.speed_dim)

    def _gain_name(self, d: int) -> str:
        k = self.kinds[d - 1]
        g = self.signed_gain if k == "angle" else "scale"
        return (f"{g}_gain_minus_1[{d}]" if not self.declared or k != "position"
                else f"position_gain_minus_1[{d}]")

    def names(self) -> list[str]:
        first = ("log_duration_ratio_less_log_path_ratio" if self.path == "geometric"
                 else "log_duration_ratio")
        return ([first] + ["log_speed_gain"] * len(self.speed_dim)
                + [self._gain_name(d) for d in self.gain_dims])

    def _slope(self, d: int) -> bool:
        return self.kinds[d - 1] == "angle" and self.signed_gain == "slope"

    profile_speed = staticmethod(profile_speed)

    def _u(self, x, d: int, origin: float = 0.0):
        if self.kinds[d - 1] == "position":
            return x - origin
        if not self._slope(d):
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
        v_bar = profile_speed(thmm, bar) if self.speed_dim else None
        origin = bar.means[0].mean(0).detach().cpu().numpy()
        rows = []
        for seq in sequences:
            seq = np.asarray(seq, dtype=np.float64)
            t = seq[:, 0] - seq[0, 0]
            T = float(t[-1])
            speed = []
            for j in self.speed_dim:
                v = float(np.trapezoid(seq[:, j], t) / T)
                speed.append(math.log(max(v, 1e-12) / v_bar))
            gains = []
            for j in self.gain_dims:
                ref = np.interp(t / T, phase_bar, mean_bar[:, j - 1])
                o = origin[j]
                ud, ub = self._u(seq[:, j], j, o), self._u(ref, j, o)
                c = (float(np.mean(ud * ub)) + self.e2) / (float(np.mean(ub ** 2)) + self.e2)
                gains.append(max(c, 0.05) - 1.0)
            log_ratio = math.log(T / T_bar)
            if self.path == "geometric":
                log_ratio -= float(self.log_path_ratio(np.array([1.0 + gains[0]]))[0])
            rows.append([log_ratio, *speed, *gains])
        return torch.as_tensor(np.array(rows), dtype=DTYPE, device=bar.means.device)

    def _loadings(self, bar: THMMParams):
        """What decode needs of ``bar`` alone (computed once per bar): its log durations
        (N,), the means (N, K, D), the mask of means inside (-90, 90) degrees and their
        tangents (for the angle features), and each position feature's origin (D,): the
        first state's mean over its components, where the profile starts."""
        cached = self.__dict__.get("_bar_cache")
        if cached is not None and cached[0] is bar.means and cached[1] is bar.trans:
            return cached[2]
        h = bar.means
        inside = h.abs() < 0.5 * math.pi
        out = (log_duration(torch.diagonal(bar.trans)), h, inside,
               torch.tan(torch.where(inside, h, torch.zeros_like(h))), h[0].mean(0))
        self._bar_cache = (bar.means, bar.trans, out)
        return out

    def decode(self, f: torch.Tensor, bar: THMMParams):
        """Raw parameters for f (Q, size), torch end to end (see the module docstring):
        log durations (Q, N), means (Q, N, K, D), covariances (Q, N, K, D, D)."""
        Q = f.shape[0]
        N, K = self.N, self.K
        bar_log_dur, h, inside, tan, origin = self._loadings(bar)
        log_dur = bar_log_dur + f[:, :1]  # (Q, N)
        if self.path == "geometric":
            c = (1.0 + f[:, 2]).clamp_min(0.05)
            log_dur = log_dur + self.log_path_ratio(c)[:, None]
        cols = [h[..., :1].expand(Q, N, K, 1)]
        scales = [torch.ones(Q, N, K, 1, dtype=h.dtype, device=h.device)]
        for d in range(1, self.D):
            hd = h[..., d:d + 1]
            if d in self.speed_dim:
                g = torch.exp(f[:, 1:2])[:, None, None, :]  # (Q, 1, 1, 1)
                cols.append(hd * g)
                scales.append(g.expand(Q, N, K, 1))
                continue
            i = 1 + len(self.speed_dim) + self.gain_dims.index(d)
            c = (1.0 + f[:, i:i + 1]).clamp_min(0.05)[:, None, None, :]  # (Q, 1, 1, 1)
            if self._slope(d):
                ins, td = inside[..., d:d + 1], tan[..., d:d + 1]
                ct = c * td
                cols.append(torch.where(ins, torch.atan(ct), hd))
                scales.append(torch.where(ins, c * (1 + td ** 2) / (1 + ct ** 2), 1.0))
            elif self.kinds[d - 1] == "position":
                cols.append(origin[d] + c * (hd - origin[d]))
                scales.append(c.expand(Q, N, K, 1))
            else:
                cols.append(hd * c)
                scales.append(c.expand(Q, N, K, 1))
        means = torch.cat(cols, -1)
        scale = torch.cat(scales, -1)
        covs = bar.covs * (scale[..., :, None] * scale[..., None, :])
        return log_dur, means, covs


def path_table(t, mean, speed_dim: int, angle_dim: int):
    """``(w, sin^2 phi, cos^2 phi)`` float64 arrays (M,) of a trained profile (``t`` (M,),
    ``mean`` (M, F) from ``thmm.generate``): ``w`` each sample's share of the path length
    (trapezoid rule on the speed), ``phi`` the angle feature (1-based model dimensions)."""
    t, mean = np.asarray(t, dtype=np.float64), np.asarray(mean, dtype=np.float64)
    v = np.maximum(mean[:, speed_dim - 1], 0.0)
    dt = np.diff(t)
    w = np.zeros_like(v)
    w[:-1] += 0.5 * dt * v[:-1]
    w[1:] += 0.5 * dt * v[1:]
    if not w.sum() > 0:
        raise ValueError("the trained profile has no path length (zero speed)")
    phi = mean[:, angle_dim - 1]
    return w / w.sum(), np.sin(phi) ** 2, np.cos(phi) ** 2


def check_kinds(kinds, D: int):
    """``kinds`` as a tuple of :data:`KINDS`, one per observed feature (``D - 1``: the
    model's dimensions less time), at most one ``"speed"``; ``None`` stays ``None``."""
    if kinds is None:
        return None
    kinds = tuple(str(k) for k in kinds)
    bad = [k for k in kinds if k not in KINDS]
    if bad:
        raise ValueError(f"unknown feature kinds {bad}; expected some of {KINDS}")
    if len(kinds) != D - 1:
        raise ValueError(f"{len(kinds)} feature kinds for a model of {D - 1} features")
    if kinds.count("speed") > 1:
        raise ValueError("at most one feature of kind 'speed'")
    return kinds
