"""Trajectory -> primitive, theta and a sentence.

    python scripts/describe.py model_path=PATH trajectory=FILE.csv [env.box_size=2]

FILE.csv has columns t, x, y (e.g. the output of generate.py, or one demo of a dataset).
Environment features left unset are estimated by maximum likelihood.
"""

from __future__ import annotations

import hydra
from omegaconf import DictConfig

from _cli import UserError, env_from, one_line_errors


def describe(cfg: DictConfig):
    from pathlib import Path

    import pandas as pd

    from phmm_pyro import MotionLanguageSystem

    system = MotionLanguageSystem.load(cfg.model_path)
    path = Path(cfg.trajectory)
    if not path.is_file():
        raise UserError(f"no trajectory file at {path}")
    traj = pd.read_csv(path)
    res = system.describe(traj, env=env_from(cfg))
    print(f"primitive:   {res.primitive} (p = {res.probabilities[res.primitive]:.3f})")
    print(f"environment: {res.env}")
    words = [w for w, v in zip(system.library.vocabulary.words, res.theta, strict=False) if v]
    print(f"theta words: {words}")
    print(f"sentence:    {res.sentence}")
    return res


@hydra.main(version_base="1.3", config_path="../conf", config_name="describe")
def main(cfg: DictConfig) -> None:
    with one_line_errors():
        describe(cfg)


if __name__ == "__main__":
    main()
