"""``phmm-recognize``: an observed trajectory, sample by sample -> primitive posteriors, phase
and disagreement with what was said.

    phmm-recognize model_path=PATH trajectory=FILE.csv env.NAME=VALUE ... \
        [sentence="go behind the box left"] out=recognized.csv [plot=recognized.png] \
        [strict=true]

``out=`` is required (nothing is written into the working directory unasked). FILE.csv
has columns t, x, y (and z for a 3-D model: planar and 3-D models, every features
option, are recognised online; one trajectory; ``demo_id=ID`` picks one from a dataset file).
The samples are streamed one at a time through :class:`phmm_pyro.online.OnlineRecognizer`
(what a control loop would do); the output CSV has one row per sample: t, the posterior of
every primitive, best, phase, elapsed, duration and disagreement (against the primitive the
sentence names, if one is given) and novel (the motion so far is unlike everything taught:
``warning: novel motion: REASON (from t = T s)``; ``strict=true`` refuses it, writing
nothing, exit 2).
"""

from __future__ import annotations

import logging

from .common import UserError, check_output_path, env_from, required, run_command

__all__ = ["main", "recognize"]

log = logging.getLogger(__name__)


def recognize(cfg):
    """Stream the trajectory file ``cfg.trajectory`` through an online recognizer."""
    from pathlib import Path

    from omegaconf import OmegaConf

    from phmm_pyro import MotionLanguageSystem
    from phmm_pyro.io.files import write_together
    from phmm_pyro.online import (
        DisagreementRule,
        OnlineRecognizer,
        RecognizerConfig,
        recognize_trajectory,
    )
    from phmm_pyro.system.query import check_env_window

    from .describe import novelty_warnings, one_trajectory, read_trajectory

    model_path = required(cfg, "model_path", "PATH/model.safetensors")
    path = Path(required(cfg, "trajectory", "FILE.csv (columns t, x, y)"))
    out = check_output_path(required(cfg, "out", "recognized.csv"), "out", (".csv",))
    plot = check_output_path(cfg.get("plot"), "plot", (".png", ".pdf", ".svg"))
    traj = one_trajectory(read_trajectory(path), path, cfg.get("demo_id"))
    system = MotionLanguageSystem.load(model_path, device=cfg.get("device") or "cpu")
    dim = system.library.dim  # 2-D or 3-D models, every features option
    cols = ["x", "y", "z"][:dim]
    missing = [c for c in ("t", *cols) if c not in traj.columns]
    if missing:
        raise UserError(f"{path}: missing column(s) {missing} (a {system.library.dim}-D "
                        f"model needs t, {', '.join(cols)})")
    try:  # each sample is checked by the online stream itself, in its words (the app's)
        t, pos = traj["t"].to_numpy(float), traj[cols].to_numpy(float)
    except ValueError as e:
        raise UserError(f"{path}: columns t, {', '.join(cols)} must be numbers ({e})") from None
    # the one environment check (generate's and describe's): a box of -5 is refused here too
    env = system.query_parser.check_env(env_from(cfg))
    check_env_window(env, system.env_ranges, system.policy.extrapolation_limit, "recognize")
    rule = DisagreementRule(**OmegaConf.to_container(cfg.rule, resolve=True))
    options = cfg.get("recognizer")
    options = {} if options is None else OmegaConf.to_container(options, resolve=True)
    try:
        config = RecognizerConfig.from_options(options, rule=rule)
    except (TypeError, ValueError) as err:  # an unknown or bad recognizer.NAME
        raise UserError(f"recognizer: {err}") from None
    try:
        rec = OnlineRecognizer(system, env=env, sentence=cfg.get("sentence"), config=config)
    except TypeError as err:
        raise UserError(f"recognizer: {err}") from None
    table = recognize_trajectory(rec, t, pos)
    last = table.iloc[-1]
    log.info(f"best at the end: {last.best} (p = {last[f'p[{last.best}]']:.3f}), "
             f"phase {last.phase:.2f}")
    if rec.named is not None:
        flagged = table.t[table.disagreement]
        log.info(f"sentence names: {rec.named}; disagreement: "
                 + (f"from t = {flagged.iloc[0]:.2f} s" if len(flagged) else "none"))
    if rec.estimate is not None and rec.estimate.novel:  # the novelty flag
        since = f" (from t = {table.t[table.novel].iloc[0]:.2f} s)"
        if cfg.get("strict"):
            from phmm_pyro.system.novelty import NovelMotionError

            raise NovelMotionError(f"novel motion (strict): "
                                   f"{'; '.join(rec.estimate.novelty)}{since}")
        novelty_warnings(system, model_path, rec.estimate.novelty, since)
    else:
        novelty_warnings(system, model_path, ())
    writers = [(out, lambda tmp: table.to_csv(tmp, index=False))]
    if plot is not None:
        from phmm_pyro.online import plot_recognition

        writers.append((plot, lambda tmp: plot_recognition(table, pos[:, :2], tmp,
                                                           named=rec.named)))
    for written in write_together(writers):  # the CSV and the plot together, or neither
        log.info(f"wrote {written}")
    return table


def main() -> None:
    """Console script ``phmm-recognize``."""
    run_command("recognize", recognize)


if __name__ == "__main__":
    main()
