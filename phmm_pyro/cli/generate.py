"""``phmm-generate``: sentence + environment -> trajectory.

    phmm-generate model_path=PATH query="SENTENCE" env.NAME=VALUE ... out=traj.csv plot=traj.png

Every environment feature the model was trained with is given as ``env.NAME=VALUE``.
"""

from __future__ import annotations

import logging

from .common import env_from, run_command

__all__ = ["generate", "main"]

log = logging.getLogger(__name__)


def generate(cfg):
    """Generate the trajectory of ``cfg.query`` in ``cfg.env``; write ``cfg.out``/``cfg.plot``."""
    from phmm_pyro import MotionLanguageSystem
    from phmm_pyro._io import atomic_write

    system = MotionLanguageSystem.load(cfg.model_path)
    env = env_from(cfg)
    res = system.generate(cfg.query, env)
    theta = dict(zip(system.library.theta_names, res.theta.tolist(), strict=True))
    active = {k: v for k, v in theta.items() if not k.startswith("word:") or v}
    log.info(f"primitive:   {res.primitive} (p = {res.probability:.3f})")
    log.info(f"theta:       {active}")
    log.info(f"duration:    {res.duration:.2f} s")
    if res.unknown_words:
        log.info(f"unknown words (ignored): {list(res.unknown_words)}")
    if res.extrapolated:
        log.info(f"extrapolating in: {res.extrapolated}")
    if cfg.out:
        with atomic_write(cfg.out, "w") as fh:
            res.trajectory.to_csv(fh, index=False)
        log.info(f"wrote {cfg.out}")
    if cfg.plot:
        from phmm_pyro.plotting import plot_generated
        from phmm_pyro.scenarios import scenario_from_config

        plot_generated(res, cfg.plot, scenario_from_config(system.config), env)
        log.info(f"wrote {cfg.plot}")
    return res


def main() -> None:
    """Console script ``phmm-generate``."""
    run_command("generate", generate)


if __name__ == "__main__":
    main()
