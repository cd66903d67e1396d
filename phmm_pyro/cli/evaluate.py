"""``phmm-evaluate``: metrics of a trained model as Markdown and CSV.

    phmm-evaluate model_path=PATH [out=metrics.csv]
"""

from __future__ import annotations

import logging

from .common import run_command

__all__ = ["evaluate", "main"]

log = logging.getLogger(__name__)


def evaluate(cfg):
    """Ground-truth metrics of the model ``cfg.model_path``; the table is written to ``cfg.out``."""
    from phmm_pyro import MotionLanguageSystem
    from phmm_pyro._io import atomic_write
    from phmm_pyro.evaluation import evaluate_navigation, markdown_table, summarise

    system = MotionLanguageSystem.load(cfg.model_path)
    table = evaluate_navigation(system.library, holdout=system.library.holdout)
    summary = summarise(table)
    by_prim = table.groupby(["primitive", "group"])[
        ["position_error_pct", "endpoint_error_m", "duration_error_pct"]].mean().reset_index()
    log.info(markdown_table(by_prim))
    log.info(markdown_table(summary))
    if cfg.out:
        with atomic_write(cfg.out, "w") as fh:
            table.to_csv(fh, index=False)
        log.info(f"\nwrote {cfg.out}")
    return table


def main() -> None:
    """Console script ``phmm-evaluate``."""
    run_command("evaluate", evaluate)


if __name__ == "__main__":
    main()
