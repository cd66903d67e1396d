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
