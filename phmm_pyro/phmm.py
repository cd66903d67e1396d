"""The parametric tHMM (PHMM): a primitive's tHMM whose parameters depend on theta.

``lambda(theta) = lambda_bar + E[f | theta]`` (Medina et al., eq. 1), with ``f`` learnt from
the demonstrations (docs/design.md section 6):

1. ``lambda_bar``: the primitive's tHMM (trained by EM-MAP).
2. For each demo d, one EM iteration on demo d alone starting from ``lambda_bar`` (the state
   alignment stays that of the trained model, after Herzog & Krueger) gives ``lambda_d``;
   the M-step is the MLE (``relevance=0``) or a MAP estimate centred on ``lambda_bar`` with a
   relevance weight r (GMM-UBM style), never the training prior, whose pseudo-counts would
   shorten the adapted durations.
3. ``f_d = phi(lambda_d) - phi(lambda_bar)``, centred to zero mean within the primitive
   (otherwise the systematic offset of one-step adaptation differs per primitive and is
   learnt as an effect of the primitive's words). The offset is the primitive's own
   intercept: ``lambda(theta) = lambda_bar + offset + E[f_centred | theta]``, so a demo's
   own theta can reproduce ``lambda_d``; with dependency ``none`` the model is exactly
   ``lambda_bar``, the tHMM. ``phi`` flattens the adapted parts:
   self-transition logits (the last state's stay/exit included), means (time included) and
   covariances (upper triangles).
4. A dependency model (:mod:`phmm_pyro.dependency`) is fitted on ``(theta_d, f_d)``: per
   primitive, or shared across primitives (the paper's generalized parameter model).

Self-transitions enter f as log expected state durations, ``-log(1 - a_ii)``: an additive
change keeps them valid (a duration of at least one sample) and averages well, where logits
of demos that pass through a state in one sample sit at -14 and dominate any mean. Then every
parameter set is projected onto valid, bounded values: stay
probabilities in ``(eps, 1 - eps)``, each state's expected duration within a factor
``duration_bound`` of the range seen over the adapted demos, covariances symmetrised with
eigenvalues floored at ``eig_floor`` times the trained covariance's smallest. Queries
outside the training range of theta are flagged.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import torch

from .infer.em import Prior as _Prior
from .infer.em import e_step as _e_step
from .infer.em import m_step as _m_step
from .models.thmm import TimeBasedHMM
from .ops.chain import expected_state_durations, stay_to_transition
from .ops.packing import pack as _pack
from .ops.thmm import DTYPE, THMMParams, left_to_right_mask

__all__ = ["ADAPTABLE", "PARAMETRISATIONS", "THETA_WORDS", "ParametricHMM", "Parameterisation",
           "ThetaDesign", "adapt_to_demos", "fit_dependency", "make_layout"]

ADAPTABLE = ("transitions", "means", "covariances")
# A predicted change of f is kept within F_BOUND ranges of the training samples on either
# side of them: far beyond, an extrapolating dependency gives nonsense (a log speed gain of
# 1e5 at box size -4e5), well inside it, box 5 from boxes 1-3 is left alone.
F_BOUND = 2.0
_EPS = 1e-6


def adapt_to_demos(thmm: TimeBasedHMM, sequences, n_iter: int = 1,
                   relevance: float = 0.0) -> THMMParams:
    """``lambda_d`` for every demo: ``n_iter`` EM iterations on that demo alone from the
    trained model, all demos in one batched E-step. Returns parameters with a leading
    dimension D (one model per demo)."""
    thmm._check_fitted()
    arrays, _ = thmm._prepare(sequences)
    D = len(arrays)
    dev = thmm.params_.means.device
    packed = _pack(arrays, np.arange(D), dev)
    bar = thmm.params_
    params = THMMParams(*(p.expand(D, *p.shape).clone() for p in bar))
    Dm = bar.means.shape[-1]
    shift = bar.means.mean((0, 1)).expand(D, Dm)
    # MLE (no pseudo-counts): concentrations 1, a negligible covariance floor to stay PD.
    var = torch.diagonal(bar.covs, dim1=-2, dim2=-1).mean((0, 1))
    prior = _Prior(1.0, 1.0, torch.diag_embed(1e-9 * var).expand(D, Dm, Dm), 0.0, shift)
    mask = left_to_right_mask(bar.n_states, dev)
    for _ in range(n_iter):
        stats = _e_step(params, packed, D, thmm.end_state, thmm.max_elements, shift=shift)
        new = _m_step(params, stats, prior, mask, thmm.end_state)
        if relevance > 0:
            # MAP centred on lambda_bar for the output densities: weight n / (n + r) per state
            # (a state that got a sample or two keeps ~lambda_bar instead of a degenerate
            # covariance). Transitions stay MLE, which reproduces each demo's duration.
            n = stats.n.sum(-1)  # (D, N)
            a = (n / (n + relevance))
            new = THMMParams(
                new.trans,
                new.weights,
                a[..., None, None] * new.means + (1 - a[..., None, None]) * bar.means,
                a[..., None, None, None] * new.covs + (1 - a[..., None, None, None]) * bar.covs,
            )
        params = new
    # Statistics were accumulated by group = demo index: already in input order.
    return THMMParams(*(p.clone() for p in params))


# Flattening ---------------------------------------------------------------------------------


def _log_duration(stay):
    """log of the expected number of samples in a state, ``-log(1 - a_ii)`` (>= 0)."""
    return -torch.log1p(-stay.clamp(0.0, 1 - _EPS))


class _Layout:
    """phi(lambda): the flat vector of the adapted parameters, and its inverse."""

    def __init__(self, bar: THMMParams, adapt: Sequence[str]):
        _check_adapt(adapt)
        self.adapt = tuple(a for a in ADAPTABLE if a in adapt)
        self.N, self.K, self.D = bar.means.shape
        self.iu = torch.triu_indices(self.D, self.D)
        self.sizes = {"transitions": self.N, "means": self.N * self.K * self.D,
                      "covariances": self.N * self.K * self.iu.shape[1]}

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

    def flatten(self, p: THMMParams) -> torch.Tensor:
        """(..., size) from parameters with leading dimensions ``...``."""
        parts = []
        lead = p.means.shape[:-3]
        for a in self.adapt:
            if a == "transitions":
                parts.append(_log_duration(torch.diagonal(p.trans, dim1=-2, dim2=-1)))
            elif a == "means":
                parts.append(p.means.reshape(*lead, -1))
            else:
                parts.append(p.covs[..., self.iu[0], self.iu[1]].reshape(*lead, -1))
        return torch.cat(parts, -1)

    def encode(self, p: THMMParams, bar: THMMParams, thmm=None,
               sequences=None) -> torch.Tensor:
        return self.flatten(p) - self.flatten(bar)

    def decode(self, f: torch.Tensor, bar: THMMParams):
        return self.unflatten(self.flatten(bar)[None] + f, bar)

    def unflatten(self, vec: torch.Tensor, bar: THMMParams):
        """Parameters (raw, before projection) from (Q, size); unadapted parts from bar."""
        Q = vec.shape[0]
        pos = 0
        log_dur = _log_duration(torch.diagonal(bar.trans)).expand(Q, self.N)
        means = bar.means.expand(Q, *bar.means.shape)
        covs = bar.covs.expand(Q, *bar.covs.shape)
        for a in self.adapt:
            n = self.sizes[a]
            chunk = vec[:, pos:pos + n]
            pos += n
            if a == "transitions":
                log_dur = chunk
            elif a == "means":
                means = chunk.reshape(Q, self.N, self.K, self.D)
            else:
                c = torch.zeros(Q, self.N, self.K, self.D, self.D, dtype=vec.dtype,
                                device=log_dur.device)
                c[..., self.iu[0], self.iu[1]] = chunk.reshape(Q, self.N, self.K, -1)
                c[..., self.iu[1], self.iu[0]] = chunk.reshape(Q, self.N, self.K, -1)
                covs = c
        return log_dur, means, covs


class _RelativeLayout(_Layout):
    """Per-state changes in units that mean the same in every primitive (``relative``).

    - transitions: log ratio of each state's expected duration (as in ``state``);
    - means: the time (phase) dimension additively; the speed (dimension 1, positive) as a
      log gain ``log(mu_d / mu_bar)``; every signed feature (heading, curvature) as a gain on
      its magnitude ``c - 1`` with ``c = (mu_d mu_bar + e^2) / (mu_bar^2 + e^2)``
      (``e = signed_floor``), so that mirrored primitives (left / right) agree in sign;
    - covariances: in the units of the primitive's own spread (signed by the mean, for the
      same reason), after removing the mean gains, which scale them already.
    """

    def __init__(self, bar: THMMParams, adapt: Sequence[str], signed_floor: float = 0.1):
        super().__init__(bar, adapt)  # the same blocks and sizes as the state layout
        if self.D < 3:
            raise ValueError("relative parametrisations need time, speed and a signed feature")
        self.e2 = float(signed_floor) ** 2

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
        g = torch.ones_like(means)
        g[..., 1] = means[..., 1].clamp_min(_EPS) / mb[..., 1].clamp_min(_EPS)
        g[..., 2:] = (means[..., 2:] * mb[..., 2:] + self.e2) / (mb[..., 2:] ** 2 + self.e2)
        return g

    @staticmethod
    def _cov_scale(g):
        return g.abs().clamp_min(0.05)

    def _unit(self, bar):
        """The primitive's own signed spread per dimension (N, K, D)."""
        sd = torch.sqrt(torch.diagonal(bar.covs, dim1=-2, dim2=-1))
        sign = torch.ones_like(sd)
        sign[..., 2:] = torch.where(bar.means[..., 2:] < 0, -1.0, 1.0)
        return sd * sign

    def encode(self, p: THMMParams, bar: THMMParams, thmm=None,
               sequences=None) -> torch.Tensor:
        lead = p.means.shape[:-3]
        parts = []
        g = self._gains(p.means, bar)
        for a in self.adapt:
            if a == "transitions":
                parts.append(_log_duration(torch.diagonal(p.trans, dim1=-2, dim2=-1)) -
                             _log_duration(torch.diagonal(bar.trans)))
            elif a == "means":
                m = torch.empty_like(p.means)
                m[..., 0] = p.means[..., 0] - bar.means[..., 0]
                m[..., 1] = torch.log(g[..., 1])
                m[..., 2:] = g[..., 2:] - 1.0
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
        pos = 0
        log_dur = _log_duration(torch.diagonal(bar.trans)).expand(Q, self.N).clone()
        means = bar.means.expand(Q, *bar.means.shape).clone()
        covs = bar.covs.expand(Q, *bar.covs.shape).clone()
        g = torch.ones_like(means)
        for a in self.adapt:
            n = self.sizes[a]
            chunk = f[:, pos:pos + n]
            pos += n
            if a == "transitions":
                log_dur = log_dur + chunk
            elif a == "means":
                m = chunk.reshape(Q, self.N, self.K, self.D)
                g[..., 1] = torch.exp(m[..., 1])
                g[..., 2:] = 1.0 + m[..., 2:]
                means[..., 0] = bar.means[..., 0] + m[..., 0]
                means[..., 1:] = bar.means[..., 1:] * g[..., 1:]
            else:
                u = self._unit(bar)
                r = torch.zeros(Q, self.N, self.K, self.D, self.D, dtype=f.dtype)
                r[..., self.iu[0], self.iu[1]] = chunk.reshape(Q, self.N, self.K, -1)
                r[..., self.iu[1], self.iu[0]] = chunk.reshape(Q, self.N, self.K, -1)
                covs = bar.covs + r * (u[..., :, None] * u[..., None, :])
        s = self._cov_scale(g)
        covs = covs * (s[..., :, None] * s[..., None, :])
        return log_dur, means, covs


class _EffectsLayout:
    """A few effect coordinates that mean the same in every primitive (``effects``).

    Per demo, measured on the demonstration itself against the trained model's mean
    profile at the demo's phases (a common phase grid, so no state index is involved):

    - ``log_duration_ratio``: ``log(T_d / T_bar)``, T_bar the trained model's expected
      duration;
    - ``log_speed_gain``: log of the demo's mean speed over the trained profile's;
    - ``gain[j] - 1`` per signed feature j: the least-squares gain of the demo's feature on
      the trained profile, ``c = (sum u_d u_bar + e^2) / (sum u_bar^2 + e^2)`` (shrunk to 1
      where the feature is ~0, e.g. going straight), with ``u = tan(feature)`` for
      ``signed_gain="slope"`` (heading: the lateral slope relative to the start direction,
      which a detour scales in proportion to its lateral extent; 0 and +-90 degrees are
      fixed points, so a turn keeps its angle) or ``u = feature`` for ``"scale"``.

    The primitive's own trained parameters are the loadings: the query's model is the
    trained one with every state's expected duration scaled by the duration ratio, the speed
    means and the signed feature means scaled by their gains (covariances by the local
    derivative of the same maps), the phase means unchanged.

    One EM step from lambda_bar mis-estimates such global gains (a fast demo's samples are
    pulled towards the trained model's fast states: the adapted speed gain came out at 0.2
    where the demo's is 0.5, and the path length with it), hence the demo-side measurement.
    """

    _SLOPE_CLIP = 1.4  # rad: |heading| beyond ~80 degrees enters the slope fit as 80

    def __init__(self, bar: THMMParams, adapt: Sequence[str], signed_floor: float = 0.1,
                 signed_gain: str = "slope"):
        _check_adapt(adapt)
        if signed_gain not in ("slope", "scale"):
            raise ValueError(f"signed_gain must be 'slope' or 'scale', got {signed_gain!r}")
        self.adapt = tuple(a for a in ADAPTABLE if a in adapt)
        self.N, self.K, self.D = bar.means.shape
        if self.D < 3:
            raise ValueError("relative parametrisations need time, speed and a signed feature")
        self.e2 = float(signed_floor) ** 2
        self.signed_gain = signed_gain

    @property
    def size(self) -> int:
        return self.D

    def names(self) -> list[str]:
        return ["log_duration_ratio", "log_speed_gain"] + [
            f"{self.signed_gain}_gain_minus_1[{d}]" for d in range(2, self.D)]

    @staticmethod
    def profile_speed(thmm, params=None) -> float:
        """Mean speed of the trained model's generated profile (what log speed gains are
        relative to)."""
        t_bar, mean_bar, _ = thmm.generate(params=params if params is not None else
                                           thmm.params_)
        return float(np.trapezoid(mean_bar[:, 0], t_bar) / t_bar[-1])

    def _u(self, x):
        if self.signed_gain == "scale":
            return x
        return np.tan(np.clip(x, -self._SLOPE_CLIP, self._SLOPE_CLIP))

    def encode(self, p: THMMParams, bar: THMMParams, thmm=None,
               sequences=None) -> torch.Tensor:
        """(D_demos, size) coordinates of each demo (``sequences``: [t, features] arrays)."""
        if thmm is None or sequences is None:
            raise ValueError("the effects parametrisation measures its coordinates on the "
                             "demonstrations: pass thmm and sequences")
        t_bar, mean_bar, _ = thmm.generate(params=bar)
        T_bar = float(t_bar[-1])
        phase_bar = t_bar / T_bar
        v_bar = self.profile_speed(thmm, bar)
        rows = []
        for seq in sequences:
            seq = np.asarray(seq, dtype=np.float64)
            t = seq[:, 0] - seq[0, 0]
            T = float(t[-1])
            v = float(np.trapezoid(seq[:, 1], t) / T)
            ref = np.stack([np.interp(t / T, phase_bar, mean_bar[:, j])
                            for j in range(mean_bar.shape[1])], 1)  # features, no time
            gains = []
            for j in range(2, self.D):
                ud, ub = self._u(seq[:, j]), self._u(ref[:, j - 1])
                c = (float(np.mean(ud * ub)) + self.e2) / (float(np.mean(ub ** 2)) + self.e2)
                gains.append(max(c, 0.05) - 1.0)
            rows.append([np.log(T / T_bar), np.log(max(v, 1e-12) / v_bar), *gains])
        return torch.as_tensor(np.array(rows), dtype=DTYPE)

    def decode(self, f: torch.Tensor, bar: THMMParams):
        Q = f.shape[0]
        log_dur = _log_duration(torch.diagonal(bar.trans)).expand(Q, self.N) + f[:, :1]
        c = (1.0 + f[:, 2:]).clamp_min(0.05)[:, None, None, :]  # (Q, 1, 1, D-2)
        means = bar.means.expand(Q, *bar.means.shape).clone()
        scale = torch.ones_like(means)
        scale[..., 1] = torch.exp(f[:, 1])[:, None, None]
        means[..., 1] = bar.means[..., 1] * scale[..., 1]
        h = bar.means[..., 2:]
        if self.signed_gain == "scale":
            means[..., 2:] = h * c
            scale[..., 2:] = c.expand_as(scale[..., 2:])
        else:
            inside = h.abs() < 0.5 * np.pi
            tan = torch.tan(torch.where(inside, h, torch.zeros_like(h)))
            mapped = torch.atan(c * tan)
            deriv = c * (1 + tan ** 2) / (1 + (c * tan) ** 2)
            means[..., 2:] = torch.where(inside, mapped, h)
            scale[..., 2:] = torch.where(inside, deriv, torch.ones_like(deriv))
        covs = bar.covs[None] * (scale[..., :, None] * scale[..., None, :])
        return log_dur, means, covs


PARAMETRISATIONS = ("state", "relative", "effects")
# Default e of each parametrisation's signed gains. relative: per state mean (radians);
# effects: against the mean square of the trained profile over a whole motion, mostly near
# 0 outside a detour's sidestep, so e = 0.1 shrank a detour's gain a third of the way to 1
# (lateral extent slope 0.75 of the truth's; 0.03: 0.80, per-primitive position 1.9 -> 1.45
# %, README).
SIGNED_FLOOR = {"relative": 0.1, "effects": 0.03}
SPEED_MODELS = ("dependency", "pooled")


def make_layout(bar: THMMParams, adapt: Sequence[str] = ADAPTABLE,
                parametrisation: str = "state", signed_floor: float = 0.1,
                signed_gain: str = "slope"):
    """The map between tHMM parameters and f for a parametrisation.

    ``state``: f indexed by state, additive (log state durations, means, covariances);
    ``relative``: indexed by state, in relative units (log duration ratios, log speed gains,
    gains on the magnitude of signed features); ``effects``: a few coordinates shared by
    every primitive, with the primitive's own parameters as loadings.
    Every layout has ``size``, ``names()``, ``encode(params, bar) -> f`` and
    ``decode(f, bar) -> (log_durations, means, covs)`` (raw, before projection).
    """
    if parametrisation == "state":
        return _Layout(bar, adapt)
    if parametrisation == "relative":
        return _RelativeLayout(bar, adapt, signed_floor)
    if parametrisation == "effects":
        return _EffectsLayout(bar, adapt, signed_floor, signed_gain)
    raise ValueError(f"unknown parametrisation {parametrisation!r}; expected one of "
                     f"{list(PARAMETRISATIONS)}")


def _check_adapt(adapt):
    unknown = set(adapt) - set(ADAPTABLE)
    if unknown:
        raise ValueError(f"unknown adaptable parameters {sorted(unknown)}; expected a "
                         f"subset of {ADAPTABLE}")


THETA_WORDS = ("all", "modifiers", "interactions")


class ThetaDesign:
    """What a shared dependency model sees of theta.

    The words that name a primitive are constant within it; the words that modify it
    (``fast``, ``slow``) and the environment vary within primitives. The split is read off
    the training theta: a component is a modifier when it varies within some primitive.

    - ``all``: theta as it is (the paper);
    - ``modifiers``: the modifiers only (every primitive shares one effect of them);
    - ``interactions``: the modifiers, and each modifier times each naming word (the effect
      of a modifier may depend on the words that name the primitive: a box matters to the
      primitives whose name mentions it).

    ``mode="all"`` is the identity map.
    """

    def __init__(self, mode: str = "all", modifiers: Sequence[int] = (),
                 naming: Sequence[int] = (), n_theta: int | None = None):
        if mode not in THETA_WORDS:
            raise ValueError(f"theta_words must be one of {list(THETA_WORDS)}, got {mode!r}")
        self.mode = mode
        self.modifiers = [int(i) for i in modifiers]
        self.naming = [int(i) for i in naming]
        self.n_theta = n_theta

    @classmethod
    def from_groups(cls, mode: str, thetas: Sequence[np.ndarray]) -> ThetaDesign:
        """Split theta's components given the theta (S_g, P) of each primitive."""
        P = thetas[0].shape[1]
        varies = np.zeros(P, dtype=bool)
        used = np.zeros(P, dtype=bool)
        for th in thetas:
            varies |= th.std(0) > 1e-12
            used |= np.abs(th).max(0) > 0
        modifiers = np.flatnonzero(varies).tolist()
        naming = np.flatnonzero(used & ~varies).tolist()
        return cls(mode, modifiers, naming, P)

    def transform(self, theta: np.ndarray) -> np.ndarray:
        if self.mode == "all":
            return theta
        m = theta[:, self.modifiers]
        if self.mode == "modifiers":
            return m
        inter = (m[:, :, None] * theta[:, None, self.naming]).reshape(len(theta), -1)
        return np.concatenate([m, inter], 1)

    def given(self, given):
        """Indices of the known design features, given the known theta components."""
        if given is None or self.mode == "all":
            return given
        known = set(int(i) for i in given)
        out = [j for j, i in enumerate(self.modifiers) if i in known]
        if self.mode == "interactions":
            nm = len(self.modifiers)
            for j, i in enumerate(self.modifiers):
                for k, w in enumerate(self.naming):
                    if i in known and w in known:
                        out.append(nm + j * len(self.naming) + k)
        return out

    def state_dict(self) -> dict:
        return {"mode": self.mode, "modifiers": self.modifiers, "naming": self.naming,
                "n_theta": self.n_theta}

    @classmethod
    def from_state(cls, state: Mapping) -> ThetaDesign:
        return cls(state["mode"], state["modifiers"], state["naming"], state["n_theta"])


@dataclass
class Parameterisation:
    """tHMM parameters for queries theta, projected onto valid values.

    Attributes
    ----------
    params : THMMParams with a leading dimension Q (one model per query)
    extrapolated : list of list of str
        Per query, the theta components outside their training range (empty: in range).
    duration_clipped : ndarray (Q,) bool
        A state's duration hit the bound.
    covariance_floored : ndarray (Q,) bool
        A covariance eigenvalue was raised to the floor.
    group_weights : list of dict, optional
        Which training primitives the dependency leaned on (``group_weights=True``).
    f_clipped : ndarray (Q,) bool
        The predicted change left the bound ``F_BOUND`` ranges of the dependency's training
        samples around them (far extrapolation) and was clipped.
    """

    params: THMMParams
    extrapolated: list
    duration_clipped: np.ndarray
    covariance_floored: np.ndarray
    group_weights: list | None = field(default=None)
    f_clipped: np.ndarray | None = field(default=None)


class ParametricHMM:
    """One primitive's PHMM: a trained tHMM plus a dependency model of f on theta.

    Parameters
    ----------
    thmm : TimeBasedHMM
        The primitive's trained tHMM (lambda_bar).
    adapt : sequence of str
        Which parameters depend on theta: subset of ``("transitions", "means",
        "covariances")``.
    n_adapt_iter : int
        EM iterations of the per-demo adaptation (1: the paper's single step).
    relevance : float
        0: MLE adaptation; r > 0: means and covariances MAP-centred on lambda_bar with
        relevance weight r (in samples); transitions are always the MLE.
    duration_bound : float
        Each state's expected duration stays within [min / b, max * b] of the adapted demos'.
    eig_floor : float
        Covariance eigenvalues stay above this fraction of the trained covariance's smallest.
    theta_names : sequence of str, optional
        Names of theta's components (for extrapolation reports).
    parametrisation : {"state", "relative", "effects"}
        What f is (:func:`make_layout`): per-state additive changes (the first
        implementation), per-state relative changes, or a few effect coordinates shared by
        every primitive with this primitive's own parameters as loadings.
    signed_floor : float, optional
        ``e`` of the gains on signed features (feature units, radians for heading): below
        it a state mean (``relative``) or the profile's root mean square (``effects``)
        counts as zero and the gain as 1. Default: ``SIGNED_FLOOR`` (0.1 for ``relative``,
        0.03 for ``effects``).
    signed_gain : {"slope", "scale"}
        ``effects`` only: a signed feature's gain acts on ``tan(feature)`` (heading: the
        lateral slope) or on the feature itself (curvature, angular rate).
    theta_words : {"all", "modifiers", "interactions"}
        What a dependency model sees of theta (:class:`ThetaDesign`); set for every PHMM of
        a library by :func:`fit_dependency`.
    anchor : bool
        Centre the dependency's prediction on this primitive's own demos: the query's change
        is ``E[f | theta] - mean_d E[f | theta_d] + offset``, so that a shared model's
        constant response to the words naming the primitive (which its centred samples
        never constrain) cancels. False: ``E[f | theta] + offset`` (the first
        implementation).
    speed : {"dependency", "pooled"}
        ``effects`` only. ``"dependency"``: the dependency model predicts every effect
        coordinate. ``"pooled"``: the log speed gain is one linear effect of theta's
        modifiers (adverbs, environment) shared by every primitive, estimated within
        primitives over all of them (:func:`fit_dependency`), while the dependency model
        keeps the path: the log path-length ratio (log duration ratio + log speed gain) and
        the feature gains. A walker's speed is what "fast" changes in every primitive; the
        box changes the path. Fitted per primitive from ~25 demos with 8 % duration jitter,
        the speed picked up spurious box trends (a turn's duration falling 4 % per unit of
        box); pooled over seven primitives that noise averages out, and the duration is the
        path over the speed.
    """

    def __init__(self, thmm: TimeBasedHMM, adapt: Sequence[str] = ADAPTABLE,
                 n_adapt_iter: int = 1, relevance: float = 2.0, duration_bound: float = 1.5,
                 eig_floor: float = 0.1, theta_names: Sequence[str] | None = None,
                 parametrisation: str = "state", signed_floor: float | None = None,
                 theta_words: str = "all", anchor: bool = False,
                 signed_gain: str = "slope", speed: str = "dependency"):
        thmm._check_fitted()
        if speed not in SPEED_MODELS:
            raise ValueError(f"speed must be one of {list(SPEED_MODELS)}, got {speed!r}")
        if speed == "pooled" and parametrisation != "effects":
            raise ValueError("speed='pooled' needs parametrisation='effects' (its log speed "
                             f"gain coordinate), got {parametrisation!r}")
        self.speed = speed
        if theta_words not in THETA_WORDS:
            raise ValueError(f"theta_words must be one of {list(THETA_WORDS)}, got "
                             f"{theta_words!r}")
        self.thmm = thmm
        self.parametrisation = parametrisation
        if signed_floor is None:
            signed_floor = SIGNED_FLOOR.get(parametrisation, 0.1)
        self.signed_floor = float(signed_floor)
        self.signed_gain = signed_gain
        self.layout = make_layout(thmm.params_, adapt, parametrisation, self.signed_floor,
                                  signed_gain)
        self.theta_words = theta_words
        self.anchor = bool(anchor)
        self.design = ThetaDesign("all")
        self.n_adapt_iter = n_adapt_iter
        self.relevance = relevance
        self.duration_bound = duration_bound
        self.eig_floor = eig_floor
        self.theta_names = None if theta_names is None else list(theta_names)
        self.dependency = None

    # Samples of f ---------------------------------------------------------------------------
    def fit_samples(self, sequences, theta):
        """Adapt to every demo and store the centred samples ``f_`` (D, M) with ``theta_``."""
        theta = np.asarray(theta, dtype=np.float64)
        if theta.ndim != 2 or theta.shape[0] != len(sequences):
            raise ValueError(f"expected theta of shape ({len(sequences)}, P), got {theta.shape}")
        if not np.isfinite(theta).all():
            raise ValueError("theta contains NaN or inf")
        self.adapted_ = adapt_to_demos(self.thmm, sequences, self.n_adapt_iter, self.relevance)
        raw = self.layout.encode(self.adapted_, self.thmm.params_, thmm=self.thmm,
                                 sequences=sequences)
        if not torch.isfinite(raw).all():
            raise FloatingPointError("non-finite samples of f (a degenerate adapted model)")
        self.f_offset_ = raw.mean(0)  # the systematic one-step offset, removed
        self.f_ = (raw - self.f_offset_).cpu().numpy()
        self.theta_ = theta
        stay = torch.diagonal(self.adapted_.trans, dim1=-2, dim2=-1)
        dur = expected_state_durations(stay)
        self.state_duration_range_ = (dur.min(0).values, dur.max(0).values)
        return self

    def fit(self, sequences, theta, dependency=None):
        """Adapt, then fit ``dependency`` (default: none) on this primitive's samples."""
        from .dependency import NoDependency

        self.fit_samples(sequences, theta)
        self.design = ThetaDesign("all")
        self.theta_range_ = None
        dep = (dependency if dependency is not None else NoDependency())
        dep.fit(self.theta_, self.f_)
        return self.set_dependency(dep, theta_range=(self.theta_.min(0), self.theta_.max(0)))

    def set_dependency(self, dependency, design: ThetaDesign | None = None,
                       theta_range=None, f_range=None):
        """Use an already fitted (e.g. shared) dependency model.

        ``design``: the map from theta to what the dependency was fitted on (default: the
        PHMM's current one); ``theta_range``: (min, max) of the training theta, for
        extrapolation flags (default: the dependency's own range); ``f_range``: (min, max)
        of the dependency's training samples of f (default: this primitive's), around which
        predictions are bounded.
        """
        if getattr(dependency, "n_f_", None) != self.layout.size:
            raise ValueError(f"the dependency predicts {getattr(dependency, 'n_f_', None)} "
                             f"values, this PHMM needs {self.layout.size}")
        if design is not None:
            self.design = design
        self.dependency = dependency
        if theta_range is None:
            theta_range = getattr(self, "theta_range_", None)
        if theta_range is None:
            if self.design.mode != "all":
                raise ValueError("pass theta_range: the dependency was fitted on a design "
                                 "of theta, not on theta")
            theta_range = (dependency.theta_min_, dependency.theta_max_)
        self.theta_range_ = tuple(np.asarray(r, dtype=np.float64) for r in theta_range)
        self.f_anchor_ = torch.zeros(self.layout.size, dtype=DTYPE)
        if f_range is None:
            f_range = getattr(self, "f_range_", None)
        if f_range is None:
            f_range = (self.f_.min(0), self.f_.max(0))
        self.f_range_ = tuple(torch.as_tensor(np.asarray(r), dtype=DTYPE) for r in f_range)
        if self.anchor and hasattr(self, "theta_"):
            self.f_anchor_ = torch.as_tensor(self._predict(self.theta_, None).mean(0),
                                             dtype=DTYPE)
        return self

    def _predict(self, theta, given):
        return self.dependency.predict(self.design.transform(theta), self.design.given(given))

    # Parameters of a query ------------------------------------------------------------------
    def _check(self):
        if self.dependency is None:
            raise RuntimeError("this ParametricHMM has no dependency model; call fit")

    def parameters(self, theta, given=None, group_weights: bool = False) -> Parameterisation:
        """Valid tHMM parameters for each query theta (Q, P) (or one theta (P,)).

        ``group_weights=True`` also reports which training primitives the dependency
        model's responsibilities lean on (GMM dependencies fitted with groups).
        """
        self._check()
        theta = np.atleast_2d(np.asarray(theta, dtype=np.float64))
        from .dependency import NoDependency

        if theta.shape[1] != len(self.theta_range_[0]):
            raise ValueError(f"expected theta with {len(self.theta_range_[0])} components, "
                             f"got {theta.shape[1]}")
        dev = self.thmm.params_.means.device
        f = torch.as_tensor(self._predict(theta, given), dtype=DTYPE, device=dev)
        f_clipped = np.zeros(len(theta), dtype=bool)
        if not torch.isfinite(f).all():
            raise FloatingPointError("the dependency model returned non-finite values")
        if not isinstance(self.dependency, NoDependency):
            lo, hi = (r.to(dev) for r in self.f_range_)
            anchor = self.f_anchor_.to(dev)
            width = hi - lo
            bounded = torch.minimum(torch.maximum(f - anchor, lo - F_BOUND * width),
                                    hi + F_BOUND * width) + anchor
            f_clipped = (bounded != f).any(-1).cpu().numpy()
            f = bounded
            # The primitive's own mean adaptation offset: the intercept of its dependency
            # (kept out of the centred samples, so a shared model never learns it); the
            # anchor removes the dependency's mean response over this primitive's demos.
            f = f - anchor + self.f_offset_.to(dev)
        if self.speed == "pooled":
            f = self._pooled_speed(f, theta, given)
        if not torch.isfinite(f).all():
            raise FloatingPointError("the dependency model returned non-finite values")
        params, clipped, floored = self._project(
            *self.layout.decode(f, self.thmm.params_))
        lo, hi = self.theta_range_
        names = self.theta_names or [f"theta[{i}]" for i in range(theta.shape[1])]
        known = range(theta.shape[1]) if given is None else given
        extra = [[names[i] for i in known if theta[q, i] < lo[i] - 1e-12 or
                  theta[q, i] > hi[i] + 1e-12] for q in range(theta.shape[0])]
        gw = None
        if group_weights and hasattr(self.dependency, "group_weights") and \
                getattr(self.dependency, "groups_", None) is not None:
            gw = self.dependency.group_weights(self.design.transform(theta),
                                               self.design.given(given))
        return Parameterisation(params, extra, clipped, floored, gw, f_clipped)

    def _pooled_speed(self, f, theta, given):
        """Replace the log speed gain by the pooled linear effect of theta, keeping the
        dependency's path length (log duration ratio + log speed gain)."""
        if getattr(self, "speed_coef_", None) is None:
            raise RuntimeError("speed='pooled' but no pooled speed model was fitted; fit the "
                               "library (fit_dependency) first")
        centre = self.speed_centre_
        q = np.array(theta, dtype=np.float64)
        if given is not None:  # unknown components: this primitive's mean, no effect
            unknown = np.setdiff1d(np.arange(q.shape[1]), np.asarray(given, dtype=np.int64))
            q[:, unknown] = centre[unknown]
        gain = self.speed_intercept_[0] + (q - centre) @ self.speed_coef_
        f = f.clone()
        length = f[:, 0] + f[:, 1]
        f[:, 1] = torch.as_tensor(gain, dtype=f.dtype, device=f.device)
        f[:, 0] = length - f[:, 1]
        return f

    def _project(self, log_dur, means, covs):
        bar = self.thmm.params_
        lo, hi = self.state_duration_range_
        dur = torch.exp(log_dur)
        bounded = torch.minimum(torch.maximum(dur, lo / self.duration_bound),
                                hi * self.duration_bound).clamp_min(1.0 + _EPS)
        clipped = (bounded != dur).any(-1).cpu().numpy()
        trans = stay_to_transition(1.0 - 1.0 / bounded, self.thmm.end_state)
        covs = 0.5 * (covs + covs.transpose(-1, -2))
        evals, evecs = torch.linalg.eigh(covs)
        floor = self.eig_floor * torch.linalg.eigvalsh(bar.covs)[..., :1]  # (N, K, 1)
        floored = (evals < floor).flatten(1).any(-1).cpu().numpy()
        evals = torch.maximum(evals, floor.expand_as(evals))
        covs = evecs @ torch.diag_embed(evals) @ evecs.transpose(-1, -2)
        covs = 0.5 * (covs + covs.transpose(-1, -2))
        weights = bar.weights.expand(trans.shape[0], *bar.weights.shape)
        return THMMParams(trans, weights, means, covs), clipped, floored

    # State ----------------------------------------------------------------------------------
    #: Fitted attributes :meth:`state_dict` stores; ``adapted_`` (the per-demo models, only
    #: an intermediate of f) is deliberately left out.
    FITTED = ("f_offset_", "f_", "theta_", "state_duration_range_", "f_anchor_", "f_range_",
              "theta_range_", "speed_coef_", "speed_centre_", "speed_intercept_")
    NOT_STORED = ("adapted_",)

    def state_dict(self) -> tuple[dict, dict]:
        """``(arrays, meta)`` of this PHMM (its tHMM under ``thmm/``; the dependency model
        is stored by its owner, as it may be shared). Raises for a fitted attribute it does
        not know, so that a new attribute cannot be lost silently."""
        unknown = sorted(k for k in vars(self) if k.endswith("_") and not k.startswith("_")
                         and k not in self.FITTED + self.NOT_STORED)
        if unknown:
            raise RuntimeError(f"ParametricHMM.state_dict does not store {unknown}")
        ta, tmeta = self.thmm.state_dict()
        arrays = {f"thmm/{k}": v for k, v in ta.items()}
        arrays.update({"f_offset": self.f_offset_.detach().cpu().numpy(), "f": self.f_,
                       "theta": self.theta_,
                       "duration_lo": self.state_duration_range_[0].detach().cpu().numpy(),
                       "duration_hi": self.state_duration_range_[1].detach().cpu().numpy(),
                       "f_anchor": self.f_anchor_.detach().cpu().numpy(),
                       "f_lo": self.f_range_[0].detach().cpu().numpy(),
                       "f_hi": self.f_range_[1].detach().cpu().numpy(),
                       "theta_lo": self.theta_range_[0], "theta_hi": self.theta_range_[1]})
        if getattr(self, "speed_coef_", None) is not None:
            arrays.update({"speed_coef": self.speed_coef_, "speed_centre": self.speed_centre_,
                           "speed_intercept": self.speed_intercept_})
        meta = {"thmm": tmeta, "adapt": list(self.layout.adapt),
                "n_adapt_iter": self.n_adapt_iter, "relevance": self.relevance,
                "duration_bound": self.duration_bound, "eig_floor": self.eig_floor,
                "theta_names": self.theta_names, "parametrisation": self.parametrisation,
                "signed_floor": self.signed_floor, "signed_gain": self.signed_gain,
                "theta_words": self.theta_words, "anchor": self.anchor,
                "speed": self.speed, "design": self.design.state_dict()}
        return arrays, meta

    @classmethod
    def from_state(cls, arrays, meta) -> ParametricHMM:
        """Rebuild from :meth:`state_dict` (without its dependency model: call
        :meth:`set_dependency`), checking every shape (``ValueError`` otherwise)."""
        thmm = TimeBasedHMM.from_state(
            {k[5:]: v for k, v in arrays.items() if k.startswith("thmm/")}, meta["thmm"])
        p = cls(thmm, adapt=meta["adapt"], n_adapt_iter=int(meta["n_adapt_iter"]),
                relevance=float(meta["relevance"]), duration_bound=float(meta["duration_bound"]),
                eig_floor=float(meta["eig_floor"]), theta_names=meta["theta_names"],
                parametrisation=meta["parametrisation"],
                signed_floor=float(meta["signed_floor"]), signed_gain=meta["signed_gain"],
                theta_words=meta["theta_words"], anchor=bool(meta["anchor"]),
                speed=meta.get("speed", "dependency"))
        p.design = ThetaDesign.from_state(meta["design"])

        def get(key, shape):
            if key not in arrays:
                raise ValueError(f"missing tensor {key!r}")
            a = np.asarray(arrays[key], dtype=np.float64)
            if a.shape != shape or not np.isfinite(a).all():
                raise ValueError(f"{key}: expected finite values of shape {shape}, got "
                                 f"{a.shape}")
            return a

        M, N = p.layout.size, thmm.n_states
        f = np.asarray(arrays.get("f", np.zeros((0, M))))
        theta = np.asarray(arrays.get("theta", np.zeros((0, 0))))
        if theta.ndim != 2:
            raise ValueError(f"theta: expected a 2-d array, got shape {theta.shape}")
        p.f_ = get("f", (f.shape[0], M))
        p.theta_ = get("theta", (f.shape[0], theta.shape[1]))
        p.f_offset_ = torch.as_tensor(get("f_offset", (M,)), dtype=DTYPE)
        p.state_duration_range_ = tuple(torch.as_tensor(get(f"duration_{k}", (N,)),
                                                        dtype=DTYPE) for k in ("lo", "hi"))
        P = p.theta_.shape[1]
        p.f_anchor_ = torch.as_tensor(get("f_anchor", (M,)), dtype=DTYPE)
        p.f_range_ = tuple(torch.as_tensor(get(f"f_{k}", (M,)), dtype=DTYPE)
                           for k in ("lo", "hi"))
        p.theta_range_ = tuple(get(f"theta_{k}", (P,)) for k in ("lo", "hi"))
        if p.speed == "pooled":
            p.speed_coef_ = get("speed_coef", (P,))
            p.speed_centre_ = get("speed_centre", (P,))
            p.speed_intercept_ = get("speed_intercept", (1,))
        return p

    # Pyro -----------------------------------------------------------------------------------
    def pyro_model(self, sequence, theta_words, env_low, env_high, temperature: float = 1.0):
        """This PHMM as a Pyro model of one observed motion with the continuous environment
        as the latent site ``env``: see :func:`phmm_pyro.models.pyro_models.phmm_model`."""
        from .models.pyro_models import phmm_model

        return phmm_model(self, sequence, theta_words, env_low, env_high,
                          temperature=temperature)

    # Generation -----------------------------------------------------------------------------
    def generate(self, theta, given=None, duration=None, weighting="gmr"):
        """Mean features over time for one theta: (t, mean (M, F), cov, Parameterisation)."""
        par = self.parameters(theta, given)
        if par.params.trans.shape[0] != 1:
            raise ValueError("generate takes one theta; call parameters for many")
        p = par.params.index(0)
        t, mean, cov = self.thmm.generate(duration=duration, params=p, weighting=weighting)
        return t, mean, cov, par

    # Public contract for callers (online recognition): what they need, not the internals.
    @property
    def lambda_bar(self) -> THMMParams:
        """The trained tHMM's parameters lambda_bar (no batch dimension)."""
        return self.thmm.params_

    def adapted_parameters(self) -> THMMParams:
        """The training demos' adapted models lambda_d = decode(f_d, lambda_bar), batched
        over demos (leading dimension n_demos, in training order), on the model's device."""
        if getattr(self, "f_", None) is None:
            raise RuntimeError("this ParametricHMM has no samples of f; call fit_samples")
        bar = self.thmm.params_
        f = torch.as_tensor(self.f_, dtype=DTYPE, device=bar.means.device)
        log_dur, means, covs = self.layout.decode(f + self.f_offset_.to(f.device), bar)
        trans = stay_to_transition(-torch.expm1(-log_dur), self.thmm.end_state)
        return THMMParams(trans, bar.weights.expand(f.shape[0], *bar.weights.shape), means,
                          covs)


def fit_dependency(phmms: Mapping[str, ParametricHMM], kind="gmm",
                   sharing: str = "shared", holdout: Sequence[str] = (), **kwargs) -> dict:
    """Fit dependency models for several primitives' PHMMs (with samples already fitted).

    ``kind``: a model name for :func:`phmm_pyro.dependency.make_dependency` (with ``kwargs``)
    or a factory returning a new unfitted model.

    ``sharing="shared"``: one model on the samples of all primitives not in ``holdout``
    (the paper's generalized parameter model), used by every primitive, held-out ones
    included. ``sharing="per_primitive"``: one model per primitive on its own samples.
    Returns name -> dependency model.
    """
    from .dependency import make_dependency

    if isinstance(kind, str):
        def new():
            return make_dependency(kind, **kwargs)
    else:
        if kwargs:
            raise TypeError("pass either a dependency name with keyword arguments or a factory")
        new = kind
    if sharing not in ("shared", "per_primitive"):
        raise ValueError(f"sharing must be 'shared' or 'per_primitive', got {sharing!r}")
    unknown = set(holdout) - set(phmms)
    if unknown:
        raise ValueError(f"holdout names unknown primitives {sorted(unknown)}")
    speeds = {p.speed for p in phmms.values()}
    if len(speeds) > 1:
        raise ValueError(f"the PHMMs of one library must share one speed model, got "
                         f"{sorted(speeds)}")
    modes = {p.theta_words for p in phmms.values()}
    sizes = {p.layout.size for p in phmms.values()}
    if len(modes) > 1 or len(sizes) > 1:
        raise ValueError("the PHMMs of one library must share theta_words and the "
                         f"parametrisation's size; got {sorted(modes)} and {sorted(sizes)}")
    mode = modes.pop()
    out = {}
    if sharing == "per_primitive":
        # Within one primitive the naming words are constant: only the modifiers inform.
        design = ThetaDesign.from_groups("all" if mode == "all" else "modifiers",
                                         [p.theta_ for p in phmms.values()])
        for name, p in phmms.items():
            dep = new().fit(design.transform(p.theta_), p.f_, groups=[name] * len(p.f_))
            p.set_dependency(dep, design, (p.theta_.min(0), p.theta_.max(0)),
                             (p.f_.min(0), p.f_.max(0)))
            out[name] = dep
        if speeds == {"pooled"}:
            fit_pooled_speed(phmms, [n for n in phmms if n not in set(holdout)])
        return out
    train = [n for n in phmms if n not in set(holdout)]
    if not train:
        raise ValueError("every primitive is held out; nothing to fit the shared model on")
    design = ThetaDesign.from_groups(mode, [phmms[n].theta_ for n in train])
    theta = np.concatenate([phmms[n].theta_ for n in train])
    f = np.concatenate([phmms[n].f_ for n in train])
    groups = [n for n in train for _ in range(len(phmms[n].f_))]
    dep = new().fit(design.transform(theta), f, groups=groups)
    for name, p in phmms.items():
        p.set_dependency(dep, design, (theta.min(0), theta.max(0)), (f.min(0), f.max(0)))
        out[name] = dep
    if speeds == {"pooled"}:
        fit_pooled_speed(phmms, train)
    return out


def fit_pooled_speed(phmms: Mapping[str, ParametricHMM], train: Sequence[str],
                     ridge: float = 1e-3) -> np.ndarray:
    """The log speed of every primitive as one linear effect of theta's modifiers shared by
    the primitives ``train``, with partially pooled intercepts; set on every PHMM.

    Per demo d of primitive p, ``y_d = log v_d`` (its mean speed). The slopes ``beta`` are
    the within-primitive estimator over ``train`` (samples and theta centred on each
    primitive's means, so the words naming a primitive do not enter); ``ridge`` is relative
    to each modifier's within-primitive variance. Each primitive's intercept, its mean
    ``y`` moved to a common reference theta, is shrunk towards the training primitives'
    mean by the empirical-Bayes factor ``tau^2 / (tau^2 + s^2 / n_p)`` (``tau^2`` the
    between-primitive variance of the intercepts beyond their noise, ``s^2`` the residual
    variance, ``n_p`` the primitive's demos): primitives that walk at one speed share it,
    measured on all their demos, and a primitive taught from three demos borrows it;
    primitives whose speeds truly differ keep their own. Sets ``speed_coef_`` (over theta),
    ``speed_centre_`` (the reference theta) and ``speed_intercept_`` (the log speed gain
    over the primitive's trained profile at the reference). Returns the slopes.
    """
    if not train:
        raise ValueError("no primitive to pool the speed model over")
    X = np.concatenate([phmms[n].theta_ - phmms[n].theta_.mean(0) for n in train])
    y = np.concatenate([phmms[n].f_[:, 1] - phmms[n].f_[:, 1].mean() for n in train])
    mods = np.flatnonzero(X.std(0) > 1e-12)
    coef = np.zeros(X.shape[1])
    if mods.size:
        Xm = X[:, mods]
        reg = ridge * np.diag((Xm ** 2).sum(0))
        coef[mods] = np.linalg.solve(Xm.T @ Xm + reg, Xm.T @ y)
    if not np.isfinite(coef).all():
        raise FloatingPointError("the pooled speed model has non-finite coefficients")
    dof = max(len(y) - len(train) - mods.size, 1)
    s2 = float(((y - X @ coef) ** 2).sum() / dof)
    ref = np.concatenate([phmms[n].theta_ for n in train]).mean(0)
    ref[~np.isin(np.arange(len(ref)), mods)] = 0.0  # only modifiers move the speed
    # Each primitive's mean log speed at the reference: its trained profile's mean speed,
    # the mean gain of its demos over it, moved along the slopes.
    log_profile = {n: math.log(p.layout.profile_speed(p.thmm)) for n, p in phmms.items()}
    level = {n: log_profile[n] + float(p.f_[:, 1].mean()) + p.f_offset_[1].item() +
             float((ref - p.theta_.mean(0)) @ coef) for n, p in phmms.items()}
    noise = {n: s2 / len(p.f_) for n, p in phmms.items()}
    a = np.array([level[n] for n in train])
    centre = float(a.mean())
    tau2 = max(float(a.var(ddof=1)) - float(np.mean([noise[n] for n in train])), 0.0) \
        if len(train) > 1 else np.inf
    for name, p in phmms.items():
        # tau^2 / (tau^2 + s^2 / n): 1 keeps the primitive's own level, 0 the shared one.
        total = tau2 + noise[name]
        k = 1.0 if not np.isfinite(tau2) else (tau2 / total if total > 0 else 0.0)
        p.speed_coef_ = coef.copy()
        p.speed_centre_ = ref.copy()
        p.speed_intercept_ = np.array([centre + k * (level[name] - centre) -
                                       log_profile[name]])
    return coef
