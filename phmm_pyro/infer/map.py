"""MAP of the unknown environment features of one motion under a PHMM by bounded L-BFGS
with autograd gradients (scipy's ``L-BFGS-B``, ``jac`` from torch)."""

from __future__ import annotations

import numpy as np
import torch
from scipy.optimize import minimize

__all__ = ["env_map"]


def env_map(phmm, sequence, theta_words, env_fixed, low, high, init,
            max_iter: int = 50) -> tuple[np.ndarray, float]:
    """The env values (U,) in the box [low, high] that maximise
    ``log p(sequence | lambda([theta_words, env]))``, from ``init``.

    ``env_fixed`` (n_env,): known values, NaN where unknown (U of them). The gradient is
    autograd's through :meth:`~phmm_pyro.models.phmm.ParametricHMM.log_likelihood` (theta ->
    lambda(theta) -> the distribution's ``log_prob``). Returns ``(env, log-likelihood)``;
    never worse than ``init``.
    """
    dev = phmm.device
    fixed = torch.as_tensor(np.asarray(env_fixed, dtype=np.float64), device=dev)
    unknown = torch.isnan(fixed)
    words = torch.as_tensor(np.asarray(theta_words, dtype=np.float64), device=dev)
    x = phmm.thmm.transform(sequence)

    def negative(e):
        env = torch.tensor(e, dtype=torch.float64, device=dev, requires_grad=True)
        theta = torch.cat([words, fixed.masked_scatter(unknown, env)])[None]
        ll = phmm.distribution(theta, duration=x.shape[0]).log_prob(x)[0]
        (grad,) = torch.autograd.grad(ll, env)
        ll = ll.detach()
        return -ll.item(), -grad.detach().cpu().numpy()

    start = np.clip(np.asarray(init, dtype=np.float64), low, high)
    f0, _ = negative(start)
    res = minimize(negative, start, jac=True, method="L-BFGS-B",
                   bounds=list(zip(np.ravel(low), np.ravel(high), strict=True)),
                   options={"maxiter": int(max_iter)})
    if not np.isfinite(res.fun) or res.fun > f0:
        return start, -f0
    return np.asarray(res.x, dtype=np.float64), -float(res.fun)
