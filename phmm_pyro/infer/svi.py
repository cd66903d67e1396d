"""MAP by ``pyro.infer.SVI`` with an ``AutoDelta`` guide, for any model of the zoo."""

from __future__ import annotations

import numpy as np
import pyro
import torch

__all__ = ["env_map_by_svi", "map_by_svi"]


def map_by_svi(model, init_values: dict, num_steps: int = 1000, lr: float = 0.05,
               lr_decay: float = 0.01, seed: int = 0):
    """MAP of a Pyro model by ``SVI`` with an ``AutoDelta`` guide (``Trace_ELBO``, Adam
    with the learning rate decayed by ``lr_decay`` over the run), started at
    ``init_values``. Returns ``(median site values, losses)``."""
    from pyro.infer import SVI, Trace_ELBO
    from pyro.infer.autoguide import AutoDelta, init_to_value

    pyro.clear_param_store()
    pyro.set_rng_seed(seed)
    guide = AutoDelta(model, init_loc_fn=init_to_value(values=init_values))
    optim = pyro.optim.ClippedAdam({"lr": lr, "lrd": lr_decay ** (1.0 / max(num_steps, 1))})
    svi = SVI(model, guide, optim, Trace_ELBO())
    losses = [float(svi.step()) for _ in range(int(num_steps))]
    with torch.no_grad():
        return {k: v.detach() for k, v in guide.median().items()}, losses


def env_map_by_svi(phmm, sequence, theta_words, env_low, env_high, init,
                   temperature: float = 1.0, env_fixed=None, num_steps: int = 150,
                   lr: float = 0.05):
    """MAP of ``env`` by SVI (AutoDelta) on a PHMM's ``pyro_model`` (the env site, autograd
    gradients). Returns the env (P,) as NumPy."""
    vals, _ = map_by_svi(
        lambda: phmm.pyro_model(sequence, theta_words, env_low, env_high,
                                temperature=temperature, env_fixed=env_fixed),
        {"env": torch.as_tensor(np.asarray(init, dtype=np.float64), device=phmm.device)},
        num_steps=num_steps, lr=lr)
    return vals["env"].cpu().numpy()
