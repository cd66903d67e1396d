"""``phmm-make-dataset``: write the synthetic navigation dataset (and its Fig. 5) to disk.

    phmm-make-dataset out=demos.csv seed=0 [plot=fig5.png] [n_per_primitive=25]
"""

from __future__ import annotations

import logging

from .common import check_output_path, required, run_command

__all__ = ["make_dataset", "main"]

log = logging.getLogger(__name__)


def make_dataset(cfg):
    """Write the navigation scenario's demonstrations to ``cfg.out`` (CSV or Parquet)."""
    from phmm_pyro.data import make_navigation_dataset, save_demonstrations
    from phmm_pyro.io.files import write_together

    out = check_output_path(required(cfg, "out", "demos.csv"), "out", (".csv", ".parquet"))
    plot = check_output_path(cfg.get("plot"), "plot", (".png", ".pdf", ".svg"))
    dataset = make_navigation_dataset(seed=int(cfg.seed), n_per_primitive=int(cfg.n_per_primitive))
    writers = [(out, lambda tmp: save_demonstrations(dataset, tmp))]
    if plot:
        from phmm_pyro.scenarios.navigation_figures import plot_dataset_figure

        writers.append((plot, lambda tmp: plot_dataset_figure(dataset, tmp)))
    path, *figure = write_together(writers)  # the data and its figure together, or neither
    lengths = [len(d) for d in dataset]
    log.info(f"wrote {len(dataset)} demonstrations ({len(dataset.primitives)} primitives, "
             f"{sum(lengths)} samples, {min(lengths)}-{max(lengths)} per demo) to {path}")
    if figure:
        log.info(f"wrote figure to {figure[0]}")
    return dataset


def main() -> None:
    """Console script ``phmm-make-dataset``."""
    run_command("make_dataset", make_dataset)


if __name__ == "__main__":
    main()
