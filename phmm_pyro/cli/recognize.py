"""``phmm-recognize``: an observed trajectory, sample by sample -> primitive posteriors, phase
and disagreement with what was said.

    phmm-recognize model_path=PATH trajectory=FILE.csv env.NAME=VALUE ... \
        [sentence="go behind the box left"] [out=recognized.csv] [plot=recognized.png]

FILE.csv has columns t, x, y (one trajectory; ``demo_id=ID`` picks one from a dataset file).
The samples are streamed one at a time through :class:`phmm_pyro.online.OnlineRecognizer`
(what a control loop would do); the output CSV has one row per sample: t, the posterior of
every primitive, best, phase, elapsed, duration and disagreement (against the primitive the
sentence names, if one is given).
"""

from __future__ import annotations

import logging

from .common import UserError, check_output_path, env_from, required, run_command

__all__ = ["main", "recognize"]

log = logging.getLogger(__name__)


def recognize(cfg):
    """Stream the trajectory file ``cfg.trajectory`` through an online recognizer."""
    from pathlib import Path

    import pandas as pd
    from omegaconf import OmegaConf

    from phmm_pyro import MotionLanguageSystem
    from phmm_pyro._io import atomic_write
    from phmm_pyro.online import (
        DisagreementRule,
        OnlineRecognizer,
        RecognizerConfig,
        recognize_trajectory,
    )

    from .describe import one_trajectory

    model_path = required(cfg, "model_path", "PATH/model.safetensors")
    path = Path(required(cfg, "trajectory", "FILE.csv (columns t, x, y)"))
    out = check_output_path(cfg.get("out"), "out", (".csv",))
    plot = check_output_path(cfg.get("plot"), "plot", (".png", ".pdf", ".svg"))
    if not path.is_file():
        raise UserError(f"no trajectory file at {path}")
    traj = one_trajectory(pd.read_csv(path), path, cfg.get("demo_id"))
    missing = [c for c in ("t", "x", "y") if c not in traj.columns]
    if missing:
        raise UserError(f"{path}: missing column(s) {missing}")
    system = MotionLanguageSystem.load(model_path, device=cfg.get("device") or "cpu")
    rule = DisagreementRule(**OmegaConf.to_container(cfg.rule, resolve=True))
    options = cfg.get("recognizer")
    options = {} if options is None else OmegaConf.to_container(options, resolve=True)
    try:
        config = RecognizerConfig.from_options(options, rule=rule)
    except (TypeError, ValueError) as err:  # an unknown or bad recognizer.NAME
        raise UserError(f"recognizer: {err}") from None
    try:
        rec = OnlineRecognizer(system, env=env_from(cfg), sentence=cfg.get("sentence"),
                               config=config)
    except TypeError as err:
        raise UserError(f"recognizer: {err}") from None
    xy = traj[["x", "y"]].to_numpy(float)
    table = recognize_trajectory(rec, traj["t"].to_numpy(float), xy)
    last = table.iloc[-1]
    log.info(f"best at the end: {last.best} (p = {last[f'p[{last.best}]']:.3f}), "
             f"phase {last.phase:.2f}")
    if rec.named is not None:
        flagged = table.t[table.disagreement]
        log.info(f"sentence names: {rec.named}; disagreement: "
                 + (f"from t = {flagged.iloc[0]:.2f} s" if len(flagged) else "none"))
    if out is not None:
        with atomic_write(out, "w") as fh:
            table.to_csv(fh, index=False)
        log.info(f"wrote {out}")
    if plot is not None:
        from phmm_pyro.online import plot_recognition

        plot_recognition(table, xy, plot, named=rec.named)
        log.info(f"wrote {plot}")
    return table


def main() -> None:
    """Console script ``phmm-recognize``."""
    run_command("recognize", recognize)


if __name__ == "__main__":
    main()
