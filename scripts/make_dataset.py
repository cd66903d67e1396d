"""Write the synthetic navigation dataset (and optionally its Fig. 5) to disk.

    python scripts/make_dataset.py out=demos.csv seed=0
    python scripts/make_dataset.py out=demos.parquet seed=0 plot=fig5.png
"""

from __future__ import annotations

import hydra
from omegaconf import DictConfig


def make_dataset(cfg: DictConfig):
    from phmm_pyro.data import make_navigation_dataset, save_demonstrations

    dataset = make_navigation_dataset(seed=int(cfg.seed), n_per_primitive=int(cfg.n_per_primitive))
    path = save_demonstrations(dataset, cfg.out)
    lengths = [len(d) for d in dataset]
    print(f"wrote {len(dataset)} demonstrations ({len(dataset.primitives)} primitives, "
          f"{sum(lengths)} samples, {min(lengths)}-{max(lengths)} per demo) to {path}")
    if cfg.plot:
        from phmm_pyro.plotting import plot_dataset_figure

        plot_dataset_figure(dataset, cfg.plot)
        print(f"wrote figure to {cfg.plot}")
    return dataset


@hydra.main(version_base="1.3", config_path="../conf", config_name="make_dataset")
def main(cfg: DictConfig) -> None:
    make_dataset(cfg)


if __name__ == "__main__":
    main()
