"""Metrics against the navigation scenario's ground truth, as Markdown and CSV.

    python scripts/evaluate.py model_path=PATH [out=metrics.csv]
"""

from __future__ import annotations

import hydra
from omegaconf import DictConfig

from _cli import one_line_errors


def evaluate(cfg: DictConfig):
    from phmm_pyro import MotionLanguageSystem
    from phmm_pyro._io import atomic_write
    from phmm_pyro.evaluation import evaluate_navigation, markdown_table, summarise

    system = MotionLanguageSystem.load(cfg.model_path)
    table = evaluate_navigation(system.library, holdout=system.library.holdout)
    summary = summarise(table)
    by_prim = table.groupby(["primitive", "group"])[
        ["position_error_pct", "endpoint_error_m", "duration_error_pct"]].mean().reset_index()
    print(markdown_table(by_prim))
    print(markdown_table(summary))
    if cfg.out:
        with atomic_write(cfg.out, "w") as fh:
            table.to_csv(fh, index=False)
        print(f"\nwrote {cfg.out}")
    return table


@hydra.main(version_base="1.3", config_path="../conf", config_name="evaluate")
def main(cfg: DictConfig) -> None:
    with one_line_errors():
        evaluate(cfg)


if __name__ == "__main__":
    main()
