"""Posterior samples by ``pyro.infer.NUTS`` (autograd gradients of the model's log joint)."""

from __future__ import annotations

import numpy as np
import pyro
import torch

__all__ = ["env_posterior_nuts"]


def env_posterior_nuts(phmm, sequence, theta_words, env_low, env_high, num_samples=100,
                       warmup_steps=100, seed=0, init=None, max_tree_depth=5,
                       temperature: float = 1.0, env_fixed=None) -> np.ndarray:
    """Posterior samples of ``env`` (num_samples, P) by NUTS on a PHMM's ``pyro_model``
    (:func:`phmm_pyro.models.pyro_models.phmm_model`), started at ``init`` (default the
    middle of the prior box)."""
    from pyro.infer import MCMC, NUTS
    from pyro.infer.autoguide import init_to_value

    low = np.asarray(env_low, dtype=np.float64)
    high = np.asarray(env_high, dtype=np.float64)
    start = (low + high) / 2 if init is None else np.asarray(init, dtype=np.float64)
    pyro.set_rng_seed(seed)

    def model():
        return phmm.pyro_model(sequence, theta_words, low, high, temperature=temperature,
                               env_fixed=env_fixed)

    kernel = NUTS(model, max_tree_depth=max_tree_depth, init_strategy=init_to_value(
        values={"env": torch.as_tensor(start, device=phmm.device)}))
    mcmc = MCMC(kernel, num_samples=num_samples, warmup_steps=warmup_steps,
                disable_progbar=True)
    mcmc.run()
    return mcmc.get_samples()["env"].detach().cpu().numpy()
