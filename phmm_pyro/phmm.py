"""The parametric tHMM (PHMM): a primitive's tHMM whose parameters depend on theta.

``lambda(theta) = lambda_bar + E[f | theta]`` (Medina et al., eq. 1), with ``f`` learnt from
the demonstrations (DESIGN.md section 6):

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

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import torch

from .infer.em import Prior as _Prior
from .infer.em import e_step as _e_step
from .infer.em import m_step as _m_step
from .models.thmm import TimeBasedHMM
from .ops.packing import pack as _pack
from .ops.thmm import DTYPE, THMMParams, left_to_right_mask

__all__ = ["ADAPTABLE", "ParametricHMM", "Parameterisation", "adapt_to_demos",
           "fit_dependency"]

ADAPTABLE = ("transitions", "means", "covariances")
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
        unknown = set(adapt) - set(ADAPTABLE)
        if unknown:
            raise ValueError(f"unknown adaptable parameters {sorted(unknown)}; expected a "
                             f"subset of {ADAPTABLE}")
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
                c = torch.zeros(Q, self.N, self.K, self.D, self.D, dtype=vec.dtype)
                c[..., self.iu[0], self.iu[1]] = chunk.reshape(Q, self.N, self.K, -1)
                c[..., self.iu[1], self.iu[0]] = chunk.reshape(Q, self.N, self.K, -1)
                covs = c
        return log_dur, means, covs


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
    """

    params: THMMParams
    extrapolated: list
    duration_clipped: np.ndarray
    covariance_floored: np.ndarray
    group_weights: list | None = field(default=None)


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
    """

    def __init__(self, thmm: TimeBasedHMM, adapt: Sequence[str] = ADAPTABLE,
                 n_adapt_iter: int = 1, relevance: float = 2.0, duration_bound: float = 1.5,
                 eig_floor: float = 0.1, theta_names: Sequence[str] | None = None):
        thmm._check_fitted()
        self.thmm = thmm
        self.layout = _Layout(thmm.params_, adapt)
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
        bar_vec = self.layout.flatten(self.thmm.params_)
        raw = self.layout.flatten(self.adapted_) - bar_vec
        self.f_offset_ = raw.mean(0)  # the systematic one-step offset, removed
        self.f_ = (raw - self.f_offset_).numpy()
        self.theta_ = theta
        stay = torch.diagonal(self.adapted_.trans, dim1=-2, dim2=-1)
        dur = 1.0 / (1.0 - stay.clamp_max(1 - _EPS))
        self.state_duration_range_ = (dur.min(0).values, dur.max(0).values)
        return self

    def fit(self, sequences, theta, dependency=None):
        """Adapt, then fit ``dependency`` (default: none) on this primitive's samples."""
        from .dependency import NoDependency

        self.fit_samples(sequences, theta)
        self.dependency = (dependency if dependency is not None else NoDependency())
        self.dependency.fit(self.theta_, self.f_)
        return self

    def set_dependency(self, dependency):
        """Use an already fitted (e.g. shared) dependency model."""
        if getattr(dependency, "n_f_", None) != self.layout.size:
            raise ValueError(f"the dependency predicts {getattr(dependency, 'n_f_', None)} "
                             f"values, this PHMM needs {self.layout.size}")
        self.dependency = dependency
        return self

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

        f = torch.as_tensor(self.dependency.predict(theta, given), dtype=DTYPE)
        if not isinstance(self.dependency, NoDependency):
            # The primitive's own mean adaptation offset: the intercept of its dependency
            # (kept out of the centred samples, so a shared model never learns it).
            f = f + self.f_offset_
        vec = self.layout.flatten(self.thmm.params_)[None] + f
        if not torch.isfinite(vec).all():
            raise FloatingPointError("the dependency model returned non-finite values")
        params, clipped, floored = self._project(vec)
        lo, hi = self.dependency.theta_min_, self.dependency.theta_max_
        names = self.theta_names or [f"theta[{i}]" for i in range(theta.shape[1])]
        known = range(theta.shape[1]) if given is None else given
        extra = [[names[i] for i in known if theta[q, i] < lo[i] - 1e-12 or
                  theta[q, i] > hi[i] + 1e-12] for q in range(theta.shape[0])]
        gw = None
        if group_weights and hasattr(self.dependency, "group_weights") and \
                getattr(self.dependency, "groups_", None) is not None:
            gw = self.dependency.group_weights(theta, given)
        return Parameterisation(params, extra, clipped, floored, gw)

    def _project(self, vec):
        bar = self.thmm.params_
        log_dur, means, covs = self.layout.unflatten(vec, bar)
        lo, hi = self.state_duration_range_
        dur = torch.exp(log_dur)
        bounded = torch.minimum(torch.maximum(dur, lo / self.duration_bound),
                                hi * self.duration_bound).clamp_min(1.0 + _EPS)
        clipped = (bounded != dur).any(-1).numpy()
        stay = 1.0 - 1.0 / bounded
        Q, N = stay.shape
        trans = torch.zeros(Q, N, N, dtype=DTYPE)
        idx = torch.arange(N)
        trans[:, idx, idx] = stay
        trans[:, idx[:-1], idx[:-1] + 1] = 1.0 - stay[:, :-1]
        if not self.thmm.end_state:
            trans[:, N - 1, N - 1] = 1.0
        covs = 0.5 * (covs + covs.transpose(-1, -2))
        evals, evecs = torch.linalg.eigh(covs)
        floor = self.eig_floor * torch.linalg.eigvalsh(bar.covs)[..., :1]  # (N, K, 1)
        floored = (evals < floor).flatten(1).any(-1).numpy()
        evals = torch.maximum(evals, floor.expand_as(evals))
        covs = evecs @ torch.diag_embed(evals) @ evecs.transpose(-1, -2)
        covs = 0.5 * (covs + covs.transpose(-1, -2))
        weights = bar.weights.expand(Q, *bar.weights.shape)
        return THMMParams(trans, weights, means, covs), clipped, floored

    # Generation -----------------------------------------------------------------------------
    def generate(self, theta, given=None, duration=None, weighting="gmr"):
        """Mean features over time for one theta: (t, mean (M, F), cov, Parameterisation)."""
        par = self.parameters(theta, given)
        if par.params.trans.shape[0] != 1:
            raise ValueError("generate takes one theta; call parameters for many")
        p = par.params.index(0)
        t, mean, cov = self.thmm.generate(duration=duration, params=p, weighting=weighting)
        return t, mean, cov, par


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
    out = {}
    if sharing == "per_primitive":
        for name, p in phmms.items():
            dep = new().fit(p.theta_, p.f_, groups=[name] * len(p.f_))
            p.set_dependency(dep)
            out[name] = dep
        return out
    train = [n for n in phmms if n not in set(holdout)]
    if not train:
        raise ValueError("every primitive is held out; nothing to fit the shared model on")
    theta = np.concatenate([phmms[n].theta_ for n in train])
    f = np.concatenate([phmms[n].f_ for n in train])
    groups = [n for n in train for _ in range(len(phmms[n].f_))]
    dep = new().fit(theta, f, groups=groups)
    for name, p in phmms.items():
        p.set_dependency(dep)
        out[name] = dep
    return out
