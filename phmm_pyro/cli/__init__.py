"""The command-line layer: ``phmm-train``, ``phmm-generate``, ``phmm-describe``,
``phmm-evaluate`` and ``phmm-make-dataset`` (docs/design.md section 9).

Each command is a plain function of a composed config (``train(cfg)``, ``generate(cfg)``, ...)
in its own module, plus a ``main()`` that runs it under Hydra with the configs shipped in
the top-level ``conf/`` (shipped in the wheel as ``phmm_pyro/conf``; :func:`config_dir` finds
it). Hydra lives only here and in ``conf/``; the library never imports it.
Heavy imports (torch, Pyro) happen inside the command functions, so a command prints its first
line, or ``--help``, without waiting for them.

From Python::

    from phmm_pyro.cli import compose_config
    from phmm_pyro.cli.train import train

    result = train(compose_config("train", ["data=lasa"]), out_dir="runs/lasa")
"""

from __future__ import annotations

from .common import (
    CONFIG_DIR,
    UserError,
    compose_config,
    config_dir,
    env_from,
    normalise_overrides,
)

__all__ = ["CONFIG_DIR", "UserError", "compose_config", "config_dir", "env_from",
           "normalise_overrides"]
