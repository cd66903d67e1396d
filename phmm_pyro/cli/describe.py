"""``phmm-describe``: trajectory -> primitive, theta and a sentence.

    phmm-describe model_path=PATH trajectory=FILE.csv [env.NAME=VALUE ...]

FILE.csv has columns t, x, y (and z for 3-D models): e.g. the output of ``phmm-generate``, or
one demo of a dataset. Environment features left unset are estimated by maximum likelihood.
"""

from __future__ import annotations

import logging

from .common import UserError, env_from, run_command

__all__ = ["describe", "main"]

log = logging.getLogger(__name__)


def describe(cfg):
    """Describe the trajectory file ``cfg.trajectory`` with the model ``cfg.model_path``."""
    from pathlib import Path

    import pandas as pd

    from phmm_pyro import MotionLanguageSystem

    system = MotionLanguageSystem.load(cfg.model_path)
    path = Path(cfg.trajectory)
    if not path.is_file():
        raise UserError(f"no trajectory file at {path}")
    traj = pd.read_csv(path)
    res = system.describe(traj, env=env_from(cfg))
    log.info(f"primitive:   {res.primitive} (p = {res.probabilities[res.primitive]:.3f})")
    log.info(f"environment: {res.env}")
    words = [w for w, v in zip(system.library.vocabulary.words, res.theta, strict=False) if v]
    log.info(f"theta words: {words}")
    log.info(f"sentence:    {res.sentence}")
    return res


def main() -> None:
    """Console script ``phmm-describe``."""
    run_command("describe", describe)


if __name__ == "__main__":
    main()
