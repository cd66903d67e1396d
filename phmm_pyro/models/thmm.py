"""The time-based left-to-right HMM (tHMM) estimator: hmmlearn's surface on a Pyro model.

Layers (after Pyro's ``ops`` <- ``distributions`` <- ``infer``):

- :mod:`phmm_pyro.ops.thmm`: parameters, emissions and the HMM factors (pure tensor maths);
- :mod:`phmm_pyro.distributions.thmm`: :class:`TimeBasedHMMDistribution`, the tHMM as a
  ``pyro.distributions`` HMM (``log_prob``, ``sample``, ``filter``);
- :mod:`phmm_pyro.infer.em`: the EM-MAP engine (``e_step``, ``m_step``, ``Prior``);
- :mod:`phmm_pyro.infer.pyro_models`: the tHMM as a Pyro model for ``pyro.infer``;
- here: :class:`TimeBasedHMM` (fit / score / predict / generate) and :func:`fit_thmms`.

Model (docs/design.md section 5; Lee & Ott 2011): N states, each a mixture of K Gaussians over
``o_t = [tau_t, features_t]``, ``tau`` time in seconds (``absolute``) or phase ``t / T_d``
(``phase``); left-to-right, starting in state 1 and ending in state N, whose exit
``1 - a_NN`` is taken after the final sample.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping

import numpy as np
import torch

from ..distributions.thmm import TimeBasedHMMDistribution
from ..infer.em import Prior, default_backend, e_step, run_em
from ..ops import forward_backward, posteriors_discrete_hmm, viterbi
from ..ops.chain import expected_steps, stay_of
from ..ops.packing import pack
from ..ops.thmm import DTYPE, THMMParams, hmm_factors
from .generation import features_over_time
from .inputs import HYPERPARAMETERS, check_hyperparameters, check_sequences, time_input
from .thmm_pyro import PyroSurface
from .thmm_state import thmm_from_state, thmm_state_dict

__all__ = ["HYPERPARAMETERS", "ConvergenceWarning", "TimeBasedHMM", "fit_thmms"]


class ConvergenceWarning(UserWarning):
    """EM stopped at ``max_iter`` before reaching ``tol``."""


class TimeBasedHMM(PyroSurface):
    """Time-based left-to-right HMM with Gaussian-mixture states, fitted by EM-MAP.

    Follows the scikit-learn / hmmlearn surface: hyper-parameters in ``__init__``, fitted
    state with a trailing underscore, ``fit`` returns ``self``.

    Parameters
    ----------
    n_states : int
        Number of left-to-right states (paper: 8).
    n_components : int
        Gaussians per state (paper: 1).
    time_axis : {"absolute", "phase"}
        Time input: seconds since the start, or phase ``t / T_d`` in [0, 1].
    transition_prior : float
        Dirichlet concentration on each allowed transition (and the last state's exit);
        1 is the MLE, 2 adds one pseudo-count. Pseudo-counts shorten the expected state
        durations, hence the weak default.
    covariance_prior : float
        Inverse-Wishart scale as a fraction of the data variance per dimension:
        ``Psi = covariance_prior * diag(Var[o])``.
    covariance_weight : float
        Covariance pseudo-count ``nu`` in ``Sigma = (Psi + S) / (n + nu)``.
    weight_prior : float
        Dirichlet concentration on the mixture weights within a state.
    end_state : bool
        Require ending in the last state and model its exit (see module docstring).
    tol : float
        Convergence threshold on the log-posterior gain per sample.
    max_iter : int
    device : str or torch.device, optional
        Defaults to CUDA when available, else CPU.
    max_elements : int
        Padded samples per E-step chunk (bounds memory).
    verbose : bool
    backend : {"numpy", "pyro"}, optional
        E-step backend (:mod:`phmm_pyro.infer.em`): ``numpy``'s scaled recursion or the
        gradient of Pyro's ``DiscreteHMM.log_prob``; both give the same fit. Default: the
        faster on the device (:func:`~phmm_pyro.infer.em.default_backend`).

    Attributes
    ----------
    params_ : THMMParams
        Fitted parameters (no batch dimension), float64.
    history_ : list of float
        Log posterior at each iteration (non-decreasing).
    converged_, n_iter_
    dt_ : float
        Median sample period of the training data (s); generation samples at this rate.
    durations_ : ndarray
        Durations (s) of the training sequences.
    n_features_in_ : int
        F, the number of features after the time column.
    """

    def __init__(self, n_states: int = 8, n_components: int = 1, time_axis: str = "absolute",
                 transition_prior: float = 1.01, covariance_prior: float = 1e-3,
                 covariance_weight: float = 1.0, weight_prior: float = 1.0,
                 end_state: bool = True, tol: float = 1e-6, max_iter: int = 100,
                 device=None, max_elements: int = 2_000_000, verbose: bool = False,
                 backend: str | None = None):
        self.n_states = n_states
        self.n_components = n_components
        self.time_axis = time_axis
        self.transition_prior = transition_prior
        self.covariance_prior = covariance_prior
        self.covariance_weight = covariance_weight
        self.weight_prior = weight_prior
        self.end_state = end_state
        self.tol = tol
        self.max_iter = max_iter
        self.device = device
        self.max_elements = max_elements
        self.verbose = verbose
        self.backend = backend

    # ------------------------------------------------------------------------------------
    def _check_hyper(self):
        check_hyperparameters(self)

    def resolved_backend(self, device=None) -> str:
        """The E-step backend used on ``device`` (default: the estimator's)."""
        if self.backend is not None:
            return self.backend
        return default_backend(device if device is not None else self._device())

    def _device(self):
        if self.device is not None:
            return torch.device(self.device)
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")

    def prepare(self, sequences, where="sequences"):
        """Validated sequences in the model's time axis, and the raw float64 arrays."""
        arrays = check_sequences(sequences, self.n_states, where)
        return [time_input(a, self.time_axis) for a in arrays], arrays

    def prior_for(self, arrays_by_group, dev) -> Prior:
        """The MAP prior of one model per group of (prepared) sequences."""
        psi, shift = [], []
        for arrays in arrays_by_group:
            allx = np.concatenate(arrays)
            mean = allx.mean(0)
            # A floor keeps constant dimensions (a demo at rest) positive definite.
            var = allx.var(0) + 1e-10 * (1.0 + np.abs(allx - mean).max(0) ** 2)
            psi.append(np.diag(self.covariance_prior * var))
            shift.append(mean)
        return Prior(float(self.transition_prior), float(self.weight_prior),
                      torch.as_tensor(np.stack(psi), dtype=DTYPE, device=dev),
                      float(self.covariance_weight),
                      torch.as_tensor(np.stack(shift), dtype=DTYPE, device=dev))

    def _set_fitted(self, params, history, converged, n_iter, raw):
        self.params_ = params
        self.history_ = history
        self.converged_ = converged
        self.n_iter_ = n_iter
        self.dt_ = float(np.median(np.concatenate([np.diff(a[:, 0]) for a in raw])))
        self.durations_ = np.array([a[-1, 0] - a[0, 0] for a in raw])
        self.n_samples_ = np.array([a.shape[0] for a in raw])
        self.n_features_in_ = raw[0].shape[1] - 1
        if not converged:
            warnings.warn(f"EM did not converge in {n_iter} iterations", ConvergenceWarning,
                          stacklevel=3)
        return self

    def fit(self, sequences):
        """Fit to a list of (T_d, 1+F) arrays whose first column is time in seconds."""
        fit_thmms({_SINGLE: sequences}, template=self, models={_SINGLE: self})
        return self

    def check_fitted(self):
        """Raise a clear error if :meth:`fit` has not run."""
        if not hasattr(self, "params_"):
            raise RuntimeError("this TimeBasedHMM is not fitted yet; call fit first")

    def training_durations(self) -> np.ndarray:
        """Durations (s) of the training sequences, (n_sequences,) (a copy)."""
        self.check_fitted()
        return np.array(self.durations_, dtype=np.float64)

    def sample_period(self) -> float:
        """The training data's median sample period (s): generation samples at this rate."""
        self.check_fitted()
        return float(self.dt_)

    # Scoring ----------------------------------------------------------------------------
    def score_samples(self, sequences) -> np.ndarray:
        """Log-likelihood of each sequence, shape (n_sequences,); one batched pass."""
        arrays = self._scored(sequences)
        return self._log_likelihoods(arrays, THMMParams(*(p[None] for p in self.params_)),
                                     np.zeros(len(arrays), dtype=int))

    def score_under(self, sequence, params: THMMParams) -> np.ndarray:
        """Log-likelihood of one sequence under Q parameter sets (leading dimension Q), in
        one batched pass: e.g. a PHMM's models for many candidate thetas."""
        arrays = self._scored(sequence)
        if len(arrays) != 1:
            raise ValueError("score_under takes one sequence")
        Q = params.trans.shape[0]
        return self._log_likelihoods(arrays * Q, params, np.arange(Q))

    def _scored(self, sequences):
        self.check_fitted()
        arrays, _ = self.prepare(sequences)
        if arrays[0].shape[1] != self.params_.means.shape[-1]:
            raise ValueError(f"expected sequences with {self.params_.means.shape[-1]} columns "
                             f"(time + {self.n_features_in_} features), got "
                             f"{arrays[0].shape[1]}")
        return arrays

    def _log_likelihoods(self, arrays, params, groups) -> np.ndarray:
        """One E-step pass without statistics: sequence ``arrays[i]`` under model
        ``params[groups[i]]``."""
        dev = self.params_.means.device
        packed = pack(arrays, groups, dev)
        stats = e_step(params.to(dev), packed, params.trans.shape[0], self.end_state,
                       self.max_elements, need_stats=False, backend=self.resolved_backend(dev))
        out = np.empty(len(arrays))
        out[packed.order] = stats.seq_log_lik.cpu().numpy()
        return out

    def score(self, sequence) -> float:
        """Log-likelihood of one (T, 1+F) sequence (or the sum over a list of them)."""
        return float(self.score_samples(sequence).sum())

    def _one_sequence_factors(self, sequence):
        """HMM recursion inputs for one sequence under the fitted model."""
        x = self.transform(sequence)[None]
        lengths = torch.tensor([x.shape[1]], device=x.device)
        params = THMMParams(*(p[None] for p in self.params_))
        return (*hmm_factors(params, x, lengths, self.end_state)[:4], lengths)

    def predict(self, sequence) -> np.ndarray:
        """Most likely state of each sample of one sequence (Viterbi), shape (T,)."""
        log_init, log_trans, log_factors, _, lengths = self._one_sequence_factors(sequence)
        paths, _ = viterbi(log_init, log_trans, log_factors, lengths)
        return paths[0].cpu().numpy()

    def posterior(self, sequence, method: str = "fast"):
        """Smoothed posteriors of one sequence (``method``: ``fast`` recursion or
        ``discrete_hmm``, through Pyro)."""
        methods = {"fast": forward_backward, "discrete_hmm": posteriors_discrete_hmm}
        if method not in methods:
            raise ValueError(f"method must be one of {sorted(methods)}, got {method!r}")
        log_init, log_trans, log_factors, offset, lengths = self._one_sequence_factors(sequence)
        post = methods[method](log_init, log_trans, log_factors, lengths)
        return post._replace(log_likelihood=post.log_likelihood + offset)

    def transform(self, sequence) -> torch.Tensor:
        """A (T, 1+F) sequence as the model observes it: time replaced by the time axis."""
        self.check_fitted()
        arrays, _ = self.prepare(sequence)
        if len(arrays) != 1:
            raise ValueError("expected one sequence")
        return torch.as_tensor(arrays[0], dtype=DTYPE, device=self.params_.means.device)

    def distribution(self, duration: int | None = None, params: THMMParams | None = None,
                     lengths=None) -> TimeBasedHMMDistribution:
        """The fitted model as a ``pyro.distributions`` HMM (observations in the model's
        time axis, see :meth:`transform`).

        ``duration`` (samples) fixes ``event_shape = (duration, 1 + F)``; ``params`` with
        leading batch dimensions (e.g. a PHMM's models for many thetas) give a batch of
        models; ``lengths`` the real lengths of a padded batch (ragged ``log_prob``).
        ``log_prob`` equals :meth:`score`.
        """
        self.check_fitted()
        p = self.params_ if params is None else params
        return TimeBasedHMMDistribution(p, self.end_state, duration=duration, lengths=lengths)

    # State ------------------------------------------------------------------------------
    #: Fitted attributes and how :meth:`state_dict` stores them.
    FITTED = ("params_", "history_", "converged_", "n_iter_", "dt_", "durations_",
              "n_samples_", "n_features_in_")

    def state_dict(self) -> tuple[dict, dict]:
        """``(arrays, meta)``: the parameters as NumPy arrays (``trans``, ``weights``,
        ``means``, ``covs``) and JSON-able metadata (hyper-parameters and the other fitted
        attributes). Raises if the estimator has a fitted attribute it does not know how
        to store, so that a new attribute cannot be lost silently."""
        return thmm_state_dict(self)

    @classmethod
    def from_state(cls, arrays: Mapping, meta: Mapping, device=None) -> TimeBasedHMM:
        """Rebuild a fitted estimator from :meth:`state_dict`'s output, checking every
        shape (``ValueError`` naming the entry otherwise). Tensors go to ``device``
        (default: CPU)."""
        return thmm_from_state(cls, arrays, meta, device)

    # Generation -------------------------------------------------------------------------
    def expected_duration(self, params: THMMParams | None = None) -> float:
        """Expected duration (s): ``(sum_i 1 / (1 - a_ii) - 1) * dt`` samples of the
        left-to-right chain (the last state's exit included when ``end_state``)."""
        self.check_fitted()
        p = self.params_ if params is None else params
        steps = expected_steps(stay_of(p.trans), self.end_state)
        return float((steps - 1.0) * self.dt_)

    def generate(self, duration: float | None = None, params: THMMParams | None = None,
                 weighting: str = "gmr"):
        """Mean and covariance of the features over time (Gaussian mixture regression).

        Parameters
        ----------
        duration : float, optional
            Seconds; default :meth:`expected_duration`.
        params : THMMParams, optional
            Parameters to generate from (default the fitted ones; a PHMM passes its own).
        weighting : {"gmr", "forward"}
            ``gmr``: h_i(t) ~ w_i N(t | mu_i^t, S_i^tt) with w_i the state's expected share
            of the motion; ``forward``: h from the forward variable of the chain driven by
            the time emissions only.

        Returns
        -------
        t : ndarray (M,)  seconds, at the training sample period
        mean : ndarray (M, F)
        cov : ndarray (M, F, F)
        """
        self.check_fitted()
        p = self.params_ if params is None else params
        if duration is None:
            duration = self.expected_duration(p)
        return features_over_time(p, duration, self.dt_, self.time_axis, self.end_state,
                                  weighting)


def fit_thmms(sequences_by_model: Mapping, template: TimeBasedHMM | None = None,
              models: Mapping | None = None, **hyper) -> dict:
    """Fit one tHMM per key in one batched EM (all sequences of all models at once).

    Parameters
    ----------
    sequences_by_model : mapping name -> list of (T_d, 1+F) arrays
    template : TimeBasedHMM, optional
        Hyper-parameters to use (otherwise ``TimeBasedHMM(**hyper)``).
    models : mapping name -> TimeBasedHMM, optional
        Estimators to fill in (default: new ones, copies of the template).

    Returns
    -------
    dict name -> fitted TimeBasedHMM
    """
    if template is None:
        template = TimeBasedHMM(**hyper)
    elif hyper:
        raise TypeError("pass either a template or hyper-parameters, not both")
    template._check_hyper()
    names = list(sequences_by_model)
    if not names:
        raise ValueError("no models to fit")
    arrays, raws, groups = [], [], []
    by_group = []
    for g, name in enumerate(names):
        where = "sequences" if name == _SINGLE else f"sequences[{name!r}]"
        a, raw = template.prepare(sequences_by_model[name], where=where)
        arrays += a
        raws.append(raw)
        groups += [g] * len(a)
        by_group.append(a)
    widths = {a.shape[1] for a in arrays}
    if len(widths) > 1:
        raise ValueError(f"all models must see the same number of features, got {widths}")
    dev = template._device()
    packed = pack(arrays, groups, dev)
    prior = template.prior_for(by_group, dev)
    with torch.no_grad():
        res = run_em(packed, len(names), int(template.n_states), int(template.n_components),
                     prior, template.end_state, int(template.max_iter), float(template.tol),
                     max_elements=int(template.max_elements), verbose=template.verbose,
                     backend=template.resolved_backend(dev))
    out = {}
    for g, name in enumerate(names):
        model = (models or {}).get(name)
        if model is None:
            model = TimeBasedHMM(**{k: getattr(template, k) for k in HYPERPARAMETERS})
        model._set_fitted(res.params.index(g), res.history[g], res.converged[g], res.n_iter,
                          raws[g])
        out[name] = model
    return out


_SINGLE = "<one model>"
