"""The keyword arguments of :meth:`MotionLanguageSystem.fit` that ``phmm-train``'s default
model (``conf/train.yaml``, ``model=generalized``) trains with, composed from the package's
configs: the benchmarks that ask for "the default model" fit it through the API with these."""

from __future__ import annotations

__all__ = ["default_settings"]


def default_settings(overrides=(), dim: int = 2) -> dict:
    """``MotionLanguageSystem.fit`` keyword arguments of ``phmm-train overrides...``."""
    from omegaconf import OmegaConf

    from phmm_pyro.cli.common import compose_config, instantiate_config
    from phmm_pyro.cli.train import _phmm_kwargs

    cfg = compose_config("train", list(overrides))
    features = instantiate_config(cfg.features, "features")
    return dict(features=features, n_states=int(cfg.n_states), time_axis=cfg.time_axis.name,
                dependency=instantiate_config(cfg.dependency, "dependency"),
                sharing=cfg.sharing.mode, holdout=list(cfg.holdout),
                language=instantiate_config(cfg.language, "language"),
                thmm_kwargs=OmegaConf.to_container(cfg.thmm, resolve=True),
                phmm_kwargs=_phmm_kwargs(cfg, features, dim))
