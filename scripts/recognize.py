"""Observed trajectory, sample by sample -> primitive posteriors, phase and disagreement.

    python scripts/recognize.py model_path=PATH trajectory=FILE.csv env.box_size=2 \
        [sentence="go behind the box left"] [out=recognized.csv] [plot=recognized.png]

FILE.csv has columns t, x, y. The samples are streamed one at a time through
:class:`phmm_pyro.online.OnlineRecognizer` (what a control loop would do); the output CSV has
one row per sample: t, the posterior of every primitive, best, phase, elapsed, duration and
disagreement (against the primitive the sentence names, if one is given).
"""

from __future__ import annotations

import hydra
from omegaconf import DictConfig, OmegaConf

from _cli import UserError, env_from, one_line_errors


def recognize(cfg: DictConfig):
    from pathlib import Path

    import pandas as pd

    from phmm_pyro import MotionLanguageSystem
    from phmm_pyro._io import atomic_write
    from phmm_pyro.online import DisagreementRule, OnlineRecognizer, recognize_trajectory

    system = MotionLanguageSystem.load(cfg.model_path)
    path = Path(cfg.trajectory)
    if not path.is_file():
        raise UserError(f"no trajectory file at {path}")
    traj = pd.read_csv(path)
    missing = [c for c in ("t", "x", "y") if c not in traj.columns]
    if missing:
        raise UserError(f"{path}: missing column(s) {missing}")
    rule = DisagreementRule(**OmegaConf.to_container(cfg.rule, resolve=True))
    rec = OnlineRecognizer(system, env=env_from(cfg), sentence=cfg.get("sentence"), rule=rule)
    table = recognize_trajectory(rec, traj["t"].to_numpy(float), traj[["x", "y"]].to_numpy(float))
    last = table.iloc[-1]
    print(f"best at the end: {last.best} (p = {last[f'p[{last.best}]']:.3f}), "
          f"phase {last.phase:.2f}")
    if rec.named is not None:
        flagged = table.t[table.disagreement]
        print(f"sentence names: {rec.named}; disagreement: "
              + (f"from t = {flagged.iloc[0]:.2f} s" if len(flagged) else "none"))
    if cfg.get("out"):
        with atomic_write(cfg.out, "w") as fh:
            table.to_csv(fh, index=False)
        print(f"wrote {cfg.out}")
    if cfg.get("plot"):
        from phmm_pyro.online import plot_recognition

        plot_recognition(table, traj[["x", "y"]].to_numpy(float), cfg.plot, named=rec.named)
        print(f"wrote {cfg.plot}")
    return table


@hydra.main(version_base="1.3", config_path="../conf", config_name="recognize")
def main(cfg: DictConfig) -> None:
    with one_line_errors():
        recognize(cfg)


if __name__ == "__main__":
    main()
