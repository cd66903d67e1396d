"""Sentence + environment -> trajectory.

    python scripts/generate.py model_path=PATH query="go behind the box left fast" \
        env.box_size=2 out=traj.csv plot=traj.png
"""

from __future__ import annotations

import hydra
from omegaconf import DictConfig

from _cli import env_from, one_line_errors


def generate(cfg: DictConfig):
    from phmm_pyro import MotionLanguageSystem
    from phmm_pyro._io import atomic_write

    system = MotionLanguageSystem.load(cfg.model_path)
    res = system.generate(cfg.query, env_from(cfg))
    theta = dict(zip(system.library.theta_names, res.theta.tolist(), strict=True))
    active = {k: v for k, v in theta.items() if not k.startswith("word:") or v}
    print(f"primitive:   {res.primitive} (p = {res.probability:.3f})")
    print(f"theta:       {active}")
    print(f"duration:    {res.duration:.2f} s")
    if res.unknown_words:
        print(f"unknown words (ignored): {list(res.unknown_words)}")
    if res.extrapolated:
        print(f"extrapolating in: {res.extrapolated}")
    if cfg.out:
        with atomic_write(cfg.out, "w") as fh:
            res.trajectory.to_csv(fh, index=False)
        print(f"wrote {cfg.out}")
    if cfg.plot:
        from phmm_pyro.plotting import plot_generated

        plot_generated(res, system.library.env_names, env_from(cfg), cfg.plot)
        print(f"wrote {cfg.plot}")
    return res


@hydra.main(version_base="1.3", config_path="../conf", config_name="generate")
def main(cfg: DictConfig) -> None:
    with one_line_errors():
        generate(cfg)


if __name__ == "__main__":
    main()
