"""The tHMM estimator's Pyro surface: its data and priors as a Pyro model for
``pyro.infer`` (SVI, NUTS, Predictive) beside EM-MAP (:mod:`phmm_pyro.models.pyro_models`)."""

from __future__ import annotations

import numpy as np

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

    def pyro_model(self, sequences):
        """The tHMM as a Pyro model of ``sequences`` (what :meth:`fit` takes), with the
        priors EM-MAP uses as sample sites (:func:`phmm_pyro.models.pyro_models.thmm_model`).

        ``pyro.infer.SVI(model.pyro_model, AutoDelta(...), ...)``: MAP as a second
        inference beside EM (:meth:`pyro_init_values` gives EM's starting point).
        Returns the THMMParams of the sampled sites.
        """
        from .pyro_models import thmm_model

        packed, prior = self.pyro_inputs(sequences)
        return thmm_model(packed, int(self.n_states), int(self.n_components), prior,
                          self.end_state)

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
