"""The tHMM estimator's Pyro surface: its data and priors as a Pyro model for
``pyro.infer`` (SVI, NUTS, Predictive) beside EM-MAP (:mod:`phmm_pyro.models.pyro_models`)."""

from __future__ import annotations

import numpy as np
import torch

from ..ops.chain import expected_state_durations, stay_of
from ..ops.packing import pack
from ..ops.thmm import THMMParams

__all__ = ["PyroSurface"]


class PyroSurface:
    """Mixed into :class:`~phmm_pyro.models.thmm.TimeBasedHMM`: needs its ``prepare``,
    ``prior_for``, ``_device``, ``_check_hyper``, ``n_states``, ``n_components``,
    ``end_state`` and ``params_``."""

    def pyro_inputs(self, sequences):
        """``(packed, prior)``: the sequences as one padded batch and the MAP prior, as
        :meth:`fit` builds them (cached for repeated calls on the same list)."""
        self._check_hyper()
        key = id(sequences)
        cache = getattr(self, "_pyro_cache", None)
        if cache is not None and cache[0] == key and cache[1] is sequences:
            return cache[2]
        arrays, _ = self.prepare(sequences)
        dev = self._device()
        out = (pack(arrays, np.zeros(len(arrays), dtype=int), dev),
               self.prior_for([arrays], dev))
        self._pyro_cache = (key, sequences, out)
        return out

    def pyro_prior(self, sequences=None, mean_scale: float = 1.0):
        """The proper prior of :meth:`pyro_model`
        (:class:`~phmm_pyro.models.priors.ZooPrior`): EM's hyper-parameters, scaled by
        the mean and spread of ``sequences`` (as EM's prior is), or without sequences by
        the fitted model's own marginal moments (its states weighted by their expected
        durations), which stand for its training data."""
        from .priors import zoo_prior

        self._check_hyper()
        if sequences is not None:
            packed, prior = self.pyro_inputs(sequences)
            steps = torch.arange(packed.x.shape[1], device=packed.x.device)
            active = (steps[None, :] < packed.lengths[:, None]).to(packed.x.dtype)
            n = active.sum()
            mean = (packed.x * active[..., None]).sum((0, 1)) / n
            var = (((packed.x - mean) ** 2) * active[..., None]).sum((0, 1)) / n
            psi = prior.psi[0]
        else:
            self.check_fitted()
            p = self.params_
            occupancy = expected_state_durations(stay_of(p.trans).clamp_max(1 - 1e-3))
            w = occupancy[:, None] * p.weights
            w = (w / w.sum())[..., None]
            mean = (w * p.means).sum((0, 1))
            second = torch.diagonal(p.covs, dim1=-2, dim2=-1) + p.means ** 2
            var = ((w * second).sum((0, 1)) - mean ** 2).clamp_min(0)
            var = var + 1e-10 * (1.0 + var.max())
            psi = torch.diag_embed(float(self.covariance_prior) * var)
        return zoo_prior(self.transition_prior, self.weight_prior, psi,
                         self.covariance_weight, mean, var.sqrt(), mean_scale)

    def pyro_model(self, data=None, prior=None, duration: int | None = None,
                   n_sequences: int = 1):
        """The tHMM as a generative Pyro program
        (:func:`phmm_pyro.models.pyro_models.thmm_model`): scores ``data`` (sequences as
        :meth:`fit` takes them) or, with ``data=None``, samples ``n_sequences`` motions of
        ``duration`` samples (default the median training length; the site ``obs``, in
        the model's time axis, see :meth:`transform`).

        ``prior`` (:meth:`pyro_prior`) defaults to the one scaled by ``data``, or by the
        fitted model without data; pass the same one to compare or chain runs (SBC,
        posterior predictive). Works with ``SVI`` (``AutoDelta``, ``AutoNormal``,
        ``AutoMultivariateNormal``, ...), ``MCMC(NUTS(...))``, ``Predictive`` and
        ``pyro.render_model``. Returns the THMMParams of the sampled sites.
        """
        from .pyro_models import thmm_model

        if prior is None:
            prior = self.pyro_prior(data)
        packed = None
        if data is not None:
            packed, _ = self.pyro_inputs(data)
        elif duration is None:
            self.check_fitted()
            duration = int(np.median(self.n_samples_))
        return thmm_model(packed, int(self.n_states), int(self.n_components), prior,
                          self.end_state, duration=duration, n_sequences=n_sequences)

    def pyro_values(self, params: THMMParams | None = None) -> dict:
        """The site values of :meth:`pyro_model` at ``params`` (default the fitted EM-MAP
        ones): for ``init_to_value`` (NUTS, autoguides) or ``Predictive``."""
        self.check_fitted()
        p = self.params_ if params is None else params
        stay = stay_of(p.trans)
        moves = torch.stack([stay, 1 - stay], -1)
        values = {"transitions": moves if self.end_state else moves[:-1],
                  "means": p.means, "covs": p.covs}
        if int(self.n_components) > 1:
            values["weights"] = p.weights
        return values

    def sample_states(self, sequence, temperature: int = 0,
                      params: THMMParams | None = None):
        """The states of one sequence by ``pyro.infer.infer_discrete`` over its enumerated
        states (:mod:`phmm_pyro.models.pyro_states`): the Viterbi path
        (``temperature=0``, equal to :meth:`predict`) or a posterior draw (``1``)."""
        from .pyro_states import infer_states

        p = self.params_ if params is None else params
        return infer_states(p, self.transform(sequence), self.end_state,
                            temperature).cpu().numpy()

    def pyro_init_values(self, sequences) -> dict:
        """Site values of EM's initialisation (equal time segments) for ``init_to_value``."""
        from .pyro_models import thmm_init_values

        packed, prior = self.pyro_inputs(sequences)
        return thmm_init_values(packed, int(self.n_states), int(self.n_components), prior,
                                self.end_state)

    def log_posterior(self, sequences, params: THMMParams | None = None) -> float:
        """EM-MAP's objective: log-likelihood of ``sequences`` plus the log prior, at
        ``params`` (default the fitted ones)."""
        from .pyro_models import thmm_log_posterior

        packed, prior = self.pyro_inputs(sequences)
        p = self.params_ if params is None else params
        return thmm_log_posterior(p.to(packed.x.device), packed, prior, self.end_state)
