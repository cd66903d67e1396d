"""Train the whole system: python scripts/train.py model=generalized

Writes model.safetensors and metrics.json into the Hydra run directory
(``hydra.run.dir=DIR`` puts them in DIR) and prints a summary table.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import hydra
from omegaconf import DictConfig, OmegaConf


def _stage(i, n, text):
    print(f"[{i}/{n}] {text}", flush=True)
    return time.perf_counter()


def train(cfg: DictConfig, out_dir: str | Path | None = None) -> dict:
    """Train from a composed config; returns {"system", "metrics", "model_path"}."""
    import warnings

    from hydra.utils import instantiate

    from phmm_pyro import MotionLanguageSystem
    from phmm_pyro._io import atomic_write
    from phmm_pyro.data import PRIMITIVES
    from phmm_pyro.evaluation import evaluate_navigation, summarise
    from phmm_pyro.models import ConvergenceWarning

    out_dir = Path(out_dir or hydra.core.hydra_config.HydraConfig.get().runtime.output_dir)
    n = 4
    t0 = _stage(1, n, f"loading data ({cfg.data._target_.rsplit('.', 1)[-1]})")
    data = instantiate(cfg.data)
    print(f"      {len(data)} demonstrations, {len(data.primitives)} primitives, "
          f"environment {list(data.env_names)}")
    t1 = _stage(2, n, f"fitting tHMMs, PHMM samples, dependency "
                      f"({cfg.dependency._target_.rsplit('.', 1)[-1]}, {cfg.sharing.mode}) "
                      f"and the language models")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        system = MotionLanguageSystem.fit(
            data, features=instantiate(cfg.features), n_states=int(cfg.n_states),
            time_axis=cfg.time_axis.name, dependency=instantiate(cfg.dependency),
            sharing=cfg.sharing.mode, holdout=list(cfg.holdout),
            language=instantiate(cfg.language),
            thmm_kwargs=OmegaConf.to_container(cfg.thmm),
            phmm_kwargs=OmegaConf.to_container(cfg.phmm),
            config=OmegaConf.to_container(cfg, resolve=True))
    fit_s = time.perf_counter() - t1
    t2 = _stage(3, n, "evaluating")
    dep = instantiate(cfg.dependency)()
    metrics = {"config": {"dependency": dep.kind + (
                              "_groups" if getattr(dep, "init", None) == "groups" else ""),
                          "parametrisation": cfg.phmm.get("parametrisation", "state"),
                          "theta_words": cfg.phmm.get("theta_words", "all"),
                          "protocol": cfg.get("protocol", "complete"),
                          "sharing": cfg.sharing.mode, "n_states": int(cfg.n_states),
                          "features": cfg.features.features, "time_axis": cfg.time_axis.name,
                          "language": cfg.language._target_.rsplit(".", 1)[-1],
                          "holdout": list(cfg.holdout), "seed": int(cfg.seed)},
               "n_demonstrations": len(data), "primitives": list(data.primitives),
               "fit_seconds": fit_s, "load_seconds": t1 - t0}
    sentences = sorted(set(data.sentences))
    recognised = sum(system.language_model.recognize(s).best == p for s, p in
                     {(d.sentence, d.primitive) for d in data})
    metrics["sentence_recognition"] = recognised / len(sentences)
    table = None
    if cfg.evaluate and "box_size" in data.env_names and set(data.primitives) <= set(
            PRIMITIVES):
        table = evaluate_navigation(system.library, holdout=list(cfg.holdout))
        summary = summarise(table)
        metrics["ground_truth"] = summary.to_dict(orient="records")
    metrics["evaluate_seconds"] = time.perf_counter() - t2
    _stage(4, n, f"writing {out_dir}")
    out_dir.mkdir(parents=True, exist_ok=True)
    model_path = system.save(out_dir / "model.safetensors")
    with atomic_write(out_dir / "metrics.json", "w") as fh:
        json.dump(metrics, fh, indent=2)
    if table is not None:
        table.to_csv(out_dir / "ground_truth.csv", index=False)
    print()
    print(f"trained in {fit_s:.1f} s: {len(data.primitives)} primitives, sentence "
          f"recognition {metrics['sentence_recognition']:.0%}")
    if table is not None:
        print(summarise(table).round(3).to_string(index=False))
    print(f"\nmodel:   {model_path}\nmetrics: {out_dir / 'metrics.json'}")
    if cfg.get("paper_figures"):
        from phmm_pyro.figures import paper_figures

        written = paper_figures(system, out_dir, holdout=list(cfg.holdout), dataset=data)
        print("figures: " + ", ".join(str(p) for p in written))
    return {"system": system, "metrics": metrics, "model_path": model_path}


@hydra.main(version_base="1.3", config_path="../conf", config_name="train")
def main(cfg: DictConfig) -> None:
    train(cfg)


if __name__ == "__main__":
    main()
