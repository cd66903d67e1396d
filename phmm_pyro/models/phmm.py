"""The parametric tHMM (PHMM): a primitive's tHMM whose parameters depend on theta.

``lambda(theta) = lambda_bar + E[f | theta]`` (Medina et al., eq. 1), with ``f`` learnt from
the demonstrations (docs/design.md section 6):

1. ``lambda_bar``: the primitive's tHMM (trained by EM-MAP).
2. The samples ``f_d``: for the ``state`` and ``relative`` layouts, ``phi(lambda_d) -
   phi(lambda_bar)`` with ``lambda_d`` one EM step on demo d from lambda_bar
   (:func:`phmm_pyro.infer.adapt.adapt_to_demos`); the ``effects`` layout measures its
   coordinates on the demos and needs no adaptation. Centred to zero mean within the
   primitive (otherwise the systematic offset of one-step adaptation differs per primitive
   and is learnt as an effect of the primitive's words); the offset is the primitive's own
   intercept, ``lambda(theta) = lambda_bar + offset + E[f_centred | theta]``, so a demo's
   own theta reproduces ``lambda_d``; with dependency ``none`` the model is exactly
   ``lambda_bar``, the tHMM.
3. A dependency model (:mod:`phmm_pyro.parametrisation.dependency`) is fitted on
   ``(theta_d, f_d)``: per primitive, or shared across primitives (the paper's generalized
   parameter model): :func:`phmm_pyro.models.phmm_fit.fit_dependency`.

theta -> lambda(theta) is torch end to end (design, dependency, pooled speed, layout,
projection: :mod:`phmm_pyro.parametrisation`), on the device of the tHMM, so
:meth:`ParametricHMM.distribution` is a ``TimeBasedHMMDistribution`` whose ``log_prob`` has
autograd gradients with respect to theta; a NumPy theta on a CPU model (generation) runs
the same functions in NumPy (:mod:`phmm_pyro.models.phmm_query`). Queries outside the
training range of theta are flagged.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from ..distributions.thmm import TimeBasedHMMDistribution
from ..infer.adapt import adapt_to_demos
from ..ops.thmm import DTYPE, THMMParams
from ..parametrisation import (
    ADAPTABLE,
    SIGNED_FLOOR,
    THETA_WORDS,
    ThetaDesign,
    log_duration,
    make_layout,
    project,
)
from ..parametrisation.dependency import NoDependency
from ..parametrisation.effects import PATHS
from .phmm_query import F_BOUND, Parameterisation, bounded_change, parameterise
from .phmm_state import phmm_from_state, phmm_state_dict
from .thmm import TimeBasedHMM

__all__ = ["F_BOUND", "SPEED_MODELS", "Parameterisation", "ParametricHMM"]

SPEED_MODELS = ("dependency", "pooled")


class ParametricHMM:
    """One primitive's PHMM: a trained tHMM plus a dependency model of f on theta.

    Parameters
    ----------
    thmm : TimeBasedHMM
        The primitive's trained tHMM (lambda_bar); the PHMM lives on its device.
    adapt : which parameters depend on theta, a subset of ``ADAPTABLE``.
    n_adapt_iter, relevance : the ``state`` / ``relative`` layouts' per-demo adaptation:
        EM iterations (1: the paper's single step); relevance 0: MLE, r > 0: means and
        covariances MAP-centred on lambda_bar with weight r samples (transitions MLE).
    duration_bound : each state's expected duration stays within [min / b, max * b] of the
        demo models'.
    eig_floor : covariance eigenvalues stay above this fraction of the trained smallest.
    theta_names : names of theta's components (for extrapolation reports).
    parametrisation : {"state", "relative", "effects"}, what f is
        (:func:`~phmm_pyro.parametrisation.make_layout`).
    signed_floor : ``e`` of the gains on signed features (default ``SIGNED_FLOOR``).
    signed_gain : {"slope", "scale"}, ``effects`` only: a signed feature's gain acts on
        ``tan(feature)`` or on the feature.
    theta_words : {"all", "modifiers", "interactions"}, what a dependency model sees of
        theta (:class:`~phmm_pyro.parametrisation.ThetaDesign`).
    anchor : centre the prediction on this primitive's own demos, ``E[f | theta] -
        mean_d E[f | theta_d] + offset``, so a shared model's constant response to the words
        naming the primitive cancels.
    speed : {"dependency", "pooled"}, ``effects`` only; ``"pooled"``: the log speed gain is
        one linear effect of theta's modifiers shared by every primitive
        (:func:`~phmm_pyro.models.phmm_fit.fit_pooled_speed`), the dependency keeps the path.
    kinds : ``effects`` only: what each observed feature is (the encoder's ``kinds(dim)``,
        :data:`~phmm_pyro.parametrisation.effects.KINDS`); ``None``: speed first, then
        signed features (the original layout).
    path : {"auto", "geometric", "free"}, ``effects`` only: ``geometric``: the duration
        follows the path length a lateral-slope gain implies
        (:class:`~phmm_pyro.parametrisation.EffectsLayout`); ``auto``: geometric with
        ``speed="pooled"`` where the features are a speed and one heading with slope gains,
        else ``free`` (with the dependency's own speed the geometric path made a few-demo
        primitive's durations worse: 8.9 % mean against under 8 % free,
        tests/test_transfer.py::test_new_primitive_from_three_plain_demos).
    """

    def __init__(self, thmm: TimeBasedHMM, adapt: Sequence[str] = ADAPTABLE,
                 n_adapt_iter: int = 1, relevance: float = 2.0, duration_bound: float = 1.5,
                 eig_floor: float = 0.1, theta_names: Sequence[str] | None = None,
                 parametrisation: str = "state", signed_floor: float | None = None,
                 theta_words: str = "all", anchor: bool = False,
                 signed_gain: str = "slope", speed: str = "dependency",
                 kinds: Sequence[str] | None = None, path: str = "auto"):
        thmm.check_fitted()
        if path not in PATHS or (path == "geometric" and parametrisation != "effects"):
            raise ValueError(f"path must be one of {list(PATHS)} ('geometric' with the "
                             f"effects parametrisation), got {path!r} with "
                             f"{parametrisation!r}")
        if speed not in SPEED_MODELS:
            raise ValueError(f"speed must be one of {list(SPEED_MODELS)}, got {speed!r}")
        if speed == "pooled" and parametrisation != "effects":
            raise ValueError("speed='pooled' needs parametrisation='effects' (its log speed "
                             f"gain coordinate), got {parametrisation!r}")
        if theta_words not in THETA_WORDS:
            raise ValueError(f"theta_words must be one of {list(THETA_WORDS)}, got "
                             f"{theta_words!r}")
        self.speed = speed
        self.thmm = thmm
        self.parametrisation = parametrisation
        self.signed_floor = float(SIGNED_FLOOR.get(parametrisation, 0.1)
                                  if signed_floor is None else signed_floor)
        self.signed_gain = signed_gain
        self.kinds = None if kinds is None else list(kinds)
        if path == "auto" and speed != "pooled":
            path = "free"
        self.layout = make_layout(thmm.params_, adapt, parametrisation, self.signed_floor,
                                  signed_gain, kinds, path, thmm)
        self.path = getattr(self.layout, "path", "free")  # as resolved by the layout
        if speed == "pooled" and not self.layout.has_speed:
            raise ValueError("speed='pooled' needs a feature of kind 'speed'")
        self.theta_words = theta_words
        self.anchor = bool(anchor)
        self.design = ThetaDesign("all")
        self.n_adapt_iter = n_adapt_iter
        self.relevance = relevance
        self.duration_bound = duration_bound
        self.eig_floor = eig_floor
        self.theta_names = None if theta_names is None else list(theta_names)
        self.dependency = None

    @property
    def device(self) -> torch.device:
        return self.thmm.params_.means.device

    @property
    def lambda_bar(self) -> THMMParams:
        """The trained tHMM's parameters (no batch dimension), on the model's device."""
        return self.thmm.params_

    # Samples of f ---------------------------------------------------------------------------
    def fit_samples(self, sequences, theta):
        """The centred samples ``f_`` (D, M) of every demo, with ``theta_`` (D, P)."""
        theta = np.asarray(theta, dtype=np.float64)
        if theta.ndim != 2 or theta.shape[0] != len(sequences):
            raise ValueError(f"expected theta of shape ({len(sequences)}, P), got {theta.shape}")
        if not np.isfinite(theta).all():
            raise ValueError("theta contains NaN or inf")
        bar = self.thmm.params_
        adapted = None
        if self.layout.needs_adaptation:
            adapted = self.adapted_ = adapt_to_demos(self.thmm, sequences, self.n_adapt_iter,
                                                     self.relevance)
        raw = self.layout.encode(adapted, bar, thmm=self.thmm, sequences=sequences)
        if not torch.isfinite(raw).all():
            raise FloatingPointError("non-finite samples of f (a degenerate adapted model)")
        self.f_offset_ = raw.mean(0)  # the systematic one-step offset, removed
        self.f_ = (raw - self.f_offset_).cpu().numpy()
        self.theta_ = theta
        if adapted is not None:
            log_dur = log_duration(torch.diagonal(adapted.trans, dim1=-2, dim2=-1))
        else:
            log_dur = self.layout.decode(raw, bar)[0]
        dur = torch.exp(log_dur)
        self.state_duration_range_ = (dur.min(0).values, dur.max(0).values)
        return self

    def fit(self, sequences, theta, dependency=None):
        """Samples of f, then ``dependency`` (default: none) on this primitive's samples."""
        self.fit_samples(sequences, theta)
        self.design = ThetaDesign("all")
        self.theta_range_ = None
        dep = dependency if dependency is not None else NoDependency()
        dep.fit(self.theta_, self.f_)
        return self.set_dependency(dep, theta_range=(self.theta_.min(0), self.theta_.max(0)))

    def set_dependency(self, dependency, design: ThetaDesign | None = None,
                       theta_range=None, f_range=None):
        """Use an already fitted (e.g. shared) dependency model (moved to this device).
        ``design``: theta -> what it was fitted on (default: the current one);
        ``theta_range``: (min, max) of the training theta, for extrapolation flags (default:
        the dependency's); ``f_range``: (min, max) of its training f (default: this
        primitive's), around which predictions are bounded."""
        if getattr(dependency, "n_f_", None) != self.layout.size:
            raise ValueError(f"the dependency predicts {getattr(dependency, 'n_f_', None)} "
                             f"values, this PHMM needs {self.layout.size}")
        if design is not None:
            self.design = design
        self.dependency = dependency
        if dependency.device != self.device:
            dependency.to(self.device)
        if theta_range is None:
            theta_range = getattr(self, "theta_range_", None)
        if theta_range is None:
            if self.design.mode != "all" or self.design.keep is not None:
                raise ValueError("pass theta_range: the dependency was fitted on a design "
                                 "of theta, not on theta")
            theta_range = (dependency.theta_min_, dependency.theta_max_)
        self.theta_range_ = tuple(np.asarray(r, dtype=np.float64) for r in theta_range)
        if f_range is None:
            f_range = getattr(self, "f_range_", None)
        if f_range is None:
            f_range = (self.f_.min(0), self.f_.max(0))
        self.f_range_ = tuple(self._tensor(r) for r in f_range)
        self.f_anchor_ = torch.zeros(self.layout.size, dtype=DTYPE, device=self.device)
        if self.anchor and hasattr(self, "theta_"):
            self.f_anchor_ = self.predict_f(self._tensor(self.theta_)).mean(0)
        lo, hi = self.f_range_
        self._f_bounds = (lo - F_BOUND * (hi - lo), hi + F_BOUND * (hi - lo))
        if not self.layout.needs_adaptation:
            # The demo models' durations span what the dependency was trained on: this
            # primitive's own range with a per-primitive model, every training primitive's
            # (around this one's offset) with a shared one, so a primitive taught from a few
            # plain demos is not held to their narrow range.
            ends = self.layout.decode(torch.stack([lo, hi]) + self.f_offset_,
                                      self.thmm.params_)[0]
            dur = torch.exp(ends)
            self.state_duration_range_ = (dur.min(0).values, dur.max(0).values)
        return self

    def _tensor(self, x) -> torch.Tensor:
        if isinstance(x, torch.Tensor):
            return x.to(dtype=DTYPE, device=self.device)
        return torch.as_tensor(np.asarray(x, dtype=np.float64), dtype=DTYPE, device=self.device)

    def predict_f(self, theta: torch.Tensor, given=None) -> torch.Tensor:
        """The dependency's E[f | theta] (Q, M) for theta (Q, P), torch (differentiable)."""
        return self.dependency.predict(self.design.transform(theta), self.design.given(given))

    # theta -> lambda(theta) -----------------------------------------------------------------
    def check_ready(self):
        if self.dependency is None:
            raise RuntimeError("this ParametricHMM has no dependency model; call fit")

    def change(self, theta, given=None):
        """f(theta) (Q, M) as the layout decodes it and the (Q,) bool array of queries
        whose prediction was clipped (:func:`~phmm_pyro.models.phmm_query.bounded_change`)."""
        return bounded_change(self, theta, given)

    def parameters(self, theta, given=None, group_weights: bool = False) -> Parameterisation:
        """Valid tHMM parameters for each query theta (Q, P) (or one theta (P,)).

        ``theta``: array-like or a tensor (a tensor that requires grad gives parameters
        differentiable with respect to it; a NumPy theta on a CPU model is computed in
        NumPy). ``group_weights=True`` also reports which training primitives the
        dependency model's responsibilities lean on
        (:func:`~phmm_pyro.models.phmm_query.parameterise`).
        """
        return parameterise(self, theta, given, group_weights)

    @property
    def _eig_floor(self) -> torch.Tensor:
        """The covariance eigenvalue floor (N, K, 1): ``eig_floor`` times each trained
        covariance's smallest eigenvalue (depends on the fit only: computed once)."""
        bar = self.thmm.params_
        cached = self.__dict__.get("_floor_cache")
        if cached is None or cached[0] is not bar.covs:
            cached = (bar.covs, self.eig_floor * torch.linalg.eigvalsh(bar.covs)[..., :1])
            self._floor_cache = cached
        return cached[1]

    def distribution(self, theta, given=None, duration: int | None = None,
                     lengths=None) -> TimeBasedHMMDistribution:
        """The parameterised tHMM of each query as a ``pyro.distributions`` HMM (batch
        shape (Q,); observations in the model's time axis, :meth:`TimeBasedHMM.transform`):
        its ``log_prob`` is differentiable with respect to a theta tensor."""
        return TimeBasedHMMDistribution(self.parameters(theta, given).params,
                                        self.thmm.end_state, duration=duration,
                                        lengths=lengths)

    def log_likelihood(self, sequence, theta, given=None) -> torch.Tensor:
        """``log p(sequence | lambda(theta))`` (Q,) for one (T, 1+F) sequence, by
        :meth:`distribution` (autograd through theta)."""
        x = self.thmm.transform(sequence)
        return self.distribution(theta, given, duration=x.shape[0]).log_prob(x)

    def adapted_parameters(self) -> THMMParams:
        """The training demos' models lambda_d (leading dimension D, input order): the
        layout's decode of each demo's sample of f (offset included), projected; on the
        model's device."""
        f = self._tensor(self.f_) + self.f_offset_
        bar = self.thmm.params_
        return project(*self.layout.decode(f, bar), bar, self.state_duration_range_,
                       self.duration_bound, self._eig_floor, self.thmm.end_state).params

    def to(self, device) -> ParametricHMM:
        """Move the tHMM, the fitted tensors and the dependency to ``device`` (in place)."""
        self.thmm.params_ = self.thmm.params_.to(device)
        self.thmm.device = str(device)
        self.layout.to(device)
        for k in ("f_offset_", "f_anchor_", "speed_coef_", "speed_centre_", "speed_intercept_"):
            if getattr(self, k, None) is not None:
                setattr(self, k, getattr(self, k).to(device))
        for k in ("state_duration_range_", "f_range_", "_f_bounds"):
            if getattr(self, k, None) is not None:
                setattr(self, k, tuple(r.to(device) for r in getattr(self, k)))
        if self.dependency is not None:
            self.dependency.to(device)
        return self

    # State, Pyro, generation ----------------------------------------------------------------
    #: Fitted attributes :meth:`state_dict` stores; ``adapted_`` (the per-demo models, only
    #: an intermediate of f) is deliberately left out.
    FITTED = ("f_offset_", "f_", "theta_", "state_duration_range_", "f_anchor_", "f_range_",
              "theta_range_", "speed_coef_", "speed_centre_", "speed_intercept_")
    NOT_STORED = ("adapted_",)

    def state_dict(self) -> tuple[dict, dict]:
        """``(arrays, meta)`` of this PHMM (:func:`~phmm_pyro.models.phmm_state.
        phmm_state_dict`; the dependency model is stored by its owner, as it may be shared)."""
        return phmm_state_dict(self)

    @classmethod
    def from_state(cls, arrays, meta, device=None) -> ParametricHMM:
        """Rebuild from :meth:`state_dict` (without its dependency model: call
        :meth:`set_dependency`) with its tensors on ``device`` (default: the CPU), checking
        every shape (``ValueError`` otherwise)."""
        return phmm_from_state(cls, arrays, meta, device=device)

    def pyro_model(self, sequence, theta_words, env_low, env_high, temperature: float = 1.0,
                   env_fixed=None, duration=None):
        """This PHMM as a Pyro model of one motion (``sequence``, or sampled when None)
        with the continuous environment as the latent site ``env``:
        :func:`phmm_pyro.models.pyro_models.phmm_model`."""
        from .pyro_models import phmm_model

        return phmm_model(self, sequence, theta_words, env_low, env_high,
                          temperature=temperature, env_fixed=env_fixed, duration=duration)

    def generate(self, theta, given=None, duration=None, weighting="gmr"):
        """Mean features over time for one theta: (t, mean (M, F), cov, Parameterisation)."""
        par = self.parameters(theta, given)
        if par.params.trans.shape[0] != 1:
            raise ValueError("generate takes one theta; call parameters for many")
        t, mean, cov = self.thmm.generate(duration=duration, params=par.params.index(0),
                                          weighting=weighting)
        return t, mean, cov, par
