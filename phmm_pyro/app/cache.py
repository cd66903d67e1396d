"""The default model of ``phmm-app``: the embedded navigation scenario, trained once into the
user's cache directory on first start and reused after that."""

from __future__ import annotations

import hashlib
import logging
import os
import shutil
import tempfile
from collections.abc import Sequence
from pathlib import Path

__all__ = ["cache_dir", "default_model_path", "ensure_default_model"]

log = logging.getLogger(__name__)


def cache_dir() -> Path:
    """``$XDG_CACHE_HOME/phmm-pyro`` (default ``~/.cache/phmm-pyro``), as the XDG base
    directory specification says."""
    base = os.environ.get("XDG_CACHE_HOME") or ""
    root = Path(base) if os.path.isabs(base) else Path.home() / ".cache"
    return root / "phmm-pyro"


def _train_config(overrides: Sequence[str]):
    """``phmm-train``'s config with ``overrides``, composed from the package's configs (inside
    a running Hydra command, by its global instance, which holds the same config dir)."""
    from hydra import compose
    from hydra.core.global_hydra import GlobalHydra

    from phmm_pyro.cli.common import compose_config, normalise_overrides

    if GlobalHydra.instance().is_initialized():
        return compose("train", overrides=normalise_overrides(list(overrides)))
    return compose_config("train", overrides)


def default_model_path(overrides: Sequence[str] = ()) -> Path:
    """Where the default model trained with ``phmm-train`` ``overrides`` lives: one file per
    library version and set of overrides, so a changed recipe never reuses a stale model."""
    from phmm_pyro import __version__

    key = hashlib.sha256("\n".join(overrides).encode()).hexdigest()[:12]
    return cache_dir() / f"navigation-{__version__}-{key}.safetensors"


def ensure_default_model(overrides: Sequence[str] = ()) -> Path:
    """The default model's path, training it first if it is not there yet.

    Training is ``phmm-train`` on the embedded navigation scenario (``overrides`` added,
    ``evaluate=false``), with its stage log as the progress shown; the file is written into
    a temporary directory next to its final place and renamed, so an interrupted first
    start leaves no half-written model behind.
    """
    path = default_model_path(overrides)
    if path.is_file():
        log.info(f"default model: {path} (trained before; delete it to train again)")
        return path
    from phmm_pyro.cli.train import train

    path.parent.mkdir(parents=True, exist_ok=True)
    log.info(f"first start: training the default navigation model into {path} "
             "(once; later starts reuse it)")
    cfg = _train_config(["evaluate=false", *overrides])
    tmp = Path(tempfile.mkdtemp(prefix=".train-", dir=path.parent))
    try:
        out = train(cfg, out_dir=tmp)
        os.replace(out["model_path"], path)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    log.info(f"default model ready: {path}")
    return path
