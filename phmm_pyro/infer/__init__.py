"""Inference for the model zoo: EM-MAP (the default) beside ``pyro.infer``'s SVI and NUTS."""

from .em import (
    BACKENDS,
    EMResult,
    Prior,
    SufficientStats,
    default_backend,
    e_step,
    initial_params,
    log_prior,
    m_step,
    run_em,
)

__all__ = ["BACKENDS", "EMResult", "Prior", "SufficientStats", "default_backend", "e_step",
           "initial_params", "log_prior", "m_step", "run_em"]
from .adapt import adapt_to_demos  # noqa: E402
from .calibrate import calibrate_temperature, env_grid_log_likelihood  # noqa: E402
from .map import env_map  # noqa: E402
from .mcmc import env_posterior_nuts  # noqa: E402
from .svi import env_map_by_svi, map_by_svi  # noqa: E402

__all__ += ["adapt_to_demos", "calibrate_temperature", "env_grid_log_likelihood", "env_map",
            "env_map_by_svi", "env_posterior_nuts", "map_by_svi"]
