"""``phmm-evaluate``: a trained model's ground-truth metrics, as Markdown and CSV.

    phmm-evaluate model_path=PATH [out=metrics.csv] [device=cpu]

Ground truth exists only for a scenario with a generator behind it (``data=navigation``);
for any other data the held-out-demonstration metrics are the ``cross_validation`` block of
the ``metrics.json`` that ``phmm-train`` wrote beside the model.
"""

from __future__ import annotations

import logging

from .common import UserError, check_output_path, load_system, required, run_command

__all__ = ["evaluate", "main"]

log = logging.getLogger(__name__)


def evaluate(cfg):
    """Ground-truth metrics of the model ``cfg.model_path``; the table is written to ``cfg.out``."""
    from phmm_pyro.evaluation import markdown_table
    from phmm_pyro.io.files import atomic_write

    out = check_output_path(cfg.get("out"), "out", (".csv",))
    system, scenario = load_system(required(cfg, "model_path", "PATH/model.safetensors"),
                                   cfg.get("device"))
    truth = None if scenario is None else scenario.ground_truth(system, system.library.holdout)
    if truth is None:
        raise UserError(f"{cfg.model_path}: its data ({getattr(scenario, 'name', 'unknown')}) "
                        "has no ground truth; see the cross_validation block of the "
                        "metrics.json written by phmm-train")
    summary, table = truth
    cols = [c for c in ("position_error_pct", "endpoint_error_m", "duration_error_pct")
            if c in table.columns]
    by_prim = table.groupby(["primitive", "group"])[cols].mean().reset_index()
    log.info(markdown_table(by_prim))
    import pandas as pd

    log.info(markdown_table(pd.DataFrame(summary)))
    if out:
        with atomic_write(out, "w") as fh:
            table.to_csv(fh, index=False)
        log.info(f"\nwrote {out}")
    return table


def main() -> None:
    """Console script ``phmm-evaluate``."""
    run_command("evaluate", evaluate)


if __name__ == "__main__":
    main()
