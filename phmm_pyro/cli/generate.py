"""``phmm-generate``: sentence + environment -> trajectory.

    phmm-generate model_path=PATH query="SENTENCE" env.NAME=VALUE ... out=traj.csv plot=traj.png
        [device=cpu]

Every environment feature the model was trained with is given as ``env.NAME=VALUE``. The
path is kept clear of the obstacles of the scenario the model was trained on (its config's
``data``), for the primitives whose demonstrations kept clear of them.
"""

from __future__ import annotations

import logging
import sys

from .common import check_output_path, env_from, load_system, required, run_command

__all__ = ["POLICY_KEYS", "generate", "main"]

POLICY_KEYS = ("extrapolation_limit", "min_probability", "duration_factor",
               "peak_speed_factor", "obstacle_margin", "strict")

log = logging.getLogger(__name__)


def generate(cfg):
    """Generate the trajectory of ``cfg.query`` in ``cfg.env``; write ``cfg.out``/``cfg.plot``.

    Everything is checked before anything is written: the paths, the query, the policy.
    A query the policy refuses exits 2 with one ``error:`` line; one it bounds or flags
    writes its outputs and prints one ``warning:`` line per flag (``strict=true``: exit 2).
    """
    from phmm_pyro.io.files import write_together
    from phmm_pyro.system import GenerationPolicy

    model_path = required(cfg, "model_path", "PATH/model.safetensors")
    query = required(cfg, "query", '"SENTENCE" (e.g. query="turn left")')
    out = check_output_path(cfg.get("out"), "out", (".csv",))
    plot = check_output_path(cfg.get("plot"), "plot", (".png", ".pdf", ".svg"))
    policy = GenerationPolicy(**{k: cfg[k] for k in POLICY_KEYS if cfg.get(k) is not None})
    system, scenario = load_system(model_path, cfg.get("device"))
    system.policy = policy
    env = env_from(cfg)
    res = system.generate(query, env)
    theta = dict(zip(system.library.theta_names, res.theta.tolist(), strict=True))
    active = {k: v for k, v in theta.items() if not k.startswith("word:") or v}
    log.info(f"primitive:   {res.primitive} (p = {res.probability:.3f})")
    log.info(f"theta:       {active}")
    log.info(f"duration:    {res.duration:.2f} s")
    if res.unknown_words:
        log.info(f"unknown words (ignored): {list(res.unknown_words)}")
    for w in res.warnings:
        print(f"warning: {w}", file=sys.stderr)
    if res.novel:  # the flags above that make a query unlike everything taught
        print(f"warning: novel query: {'; '.join(res.novelty)}", file=sys.stderr)
    writers = []
    if out:
        writers.append((out, lambda tmp: res.trajectory.to_csv(tmp, index=False)))
    if plot:
        from phmm_pyro.plotting import plot_generated

        demos = system.nearest_demos(res.primitive, res.theta)
        writers.append((plot, lambda tmp: plot_generated(res, tmp, scenario, env,
                                                          demos=demos)))
    for path in write_together(writers):  # the CSV and the plot together, or neither
        log.info(f"wrote {path}")
    return res


def main() -> None:
    """Console script ``phmm-generate``."""
    run_command("generate", generate)


if __name__ == "__main__":
    main()
