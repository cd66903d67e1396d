"""Collect a sweep into one comparison table (mean +- std over seeds), with baselines.

    python benchmarks/compare.py SWEEP_DIR out=TABLE [baselines=true]

Reads every ``metrics.json`` under SWEEP_DIR (one per Hydra job), groups the runs by
configuration (everything but the seed) and writes TABLE.csv, TABLE.md and TABLE.png: one
row per configuration, with mean +- std over seeds of

- the cross-validated metrics (``cross_validation`` block: any dataset, e.g. ``data=lasa``
  or ``data=file``), columns ``cv/<metric>``;
- where the runs have them (navigation data), the ground-truth metrics: position error (%),
  end-point error (m) and duration error (%) for seen primitives, the held-out primitive and
  extrapolated box sizes.

With ``baselines=true`` (navigation sweeps only: the baselines are scored against the
scenario's ground truth) nearest-demonstration retrieval and direct GMR
(``phmm_pyro.baselines``) are added as rows. Nothing of the navigation scenario is imported
for other data.
"""

from __future__ import annotations

import json
import sys
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
from omegaconf import OmegaConf

METRICS = ["position_error_pct", "endpoint_error_m", "duration_error_pct"]
GROUPS = ["seen", "held_out", "extrapolated"]
CV = ["position_error_pct", "duration_error_pct", "endpoint_error", "log_likelihood_per_sample",
      "sentence_recognition_pct", "motion_recognition_pct"]
KEYS = ["system", "data", "dependency", "sharing", "n_states", "features", "time_axis",
        "language", "parametrisation", "theta_words", "speed", "protocol"]
# Older metrics files lack the newer keys: what those runs used.
KEY_DEFAULTS = {"data": "navigation", "parametrisation": "state", "theta_words": "all",
                "speed": "dependency", "protocol": "complete"}


def load_runs(sweep_dir: Path) -> pd.DataFrame:
    rows = []
    for path in sorted(sweep_dir.rglob("metrics.json")):
        m = json.loads(path.read_text())
        cfg = m.get("config")
        if cfg is None or not ("ground_truth" in m or "cross_validation" in m):
            raise SystemExit(f"error: {path} has no config, no cross-validated and no "
                             "ground-truth metrics (was it written by phmm-train with "
                             "evaluate=auto or cv?)")
        row = {"system": "phmm", **{k: cfg.get(k, KEY_DEFAULTS.get(k)) for k in KEYS[1:]},
               "seed": cfg["seed"],
               "holdout": ",".join(cfg["holdout"]), "run": str(path.parent)}
        for g in m.get("ground_truth", []):
            for k in METRICS:
                row[f"{g['group']}/{k}"] = g[k]
        for k in CV:
            if k in m.get("cross_validation", {}):
                row[f"cv/{k}"] = m["cross_validation"][k]
        rows.append(row)
    if not rows:
        raise SystemExit(f"error: no metrics.json under {sweep_dir}")
    return pd.DataFrame(rows)


def baseline_runs(runs: pd.DataFrame) -> pd.DataFrame:
    from phmm_pyro.baselines import DirectGMR, NearestDemonstration
    from phmm_pyro.data import make_navigation_dataset
    from phmm_pyro.evaluation import summarise
    from phmm_pyro.scenarios.navigation import evaluate_baseline
    from phmm_pyro.system.library import few_demo_dataset

    rows = []
    holdout = [h for h in runs["holdout"].iloc[0].split(",") if h]
    for protocol, seed in sorted({(p, s) for p, s in zip(runs["protocol"], runs["seed"],
                                                          strict=True)}):
        data = make_navigation_dataset(seed=int(seed))
        if protocol == "new_primitive":  # the same few demos as conf/data/...new_primitive
            data = few_demo_dataset(data, holdout[0], 3, env={"box_size": 2.0})
        for features in sorted(runs["features"].unique()):
            systems = {"nearest demonstration": NearestDemonstration(data),
                       "direct GMR": DirectGMR(data, features=features, seed=int(seed))}
            for name, b in systems.items():
                if name == "nearest demonstration" and features != sorted(
                        runs["features"].unique())[0]:
                    continue  # retrieval does not depend on the features
                summary = summarise(evaluate_baseline(b, holdout=holdout))
                row = {"system": name, "data": "navigation", "dependency": "-",
                       "sharing": "-", "n_states": 0,
                       "features": features if name == "direct GMR" else "-",
                       "time_axis": "phase" if name == "direct GMR" else "-",
                       "language": "-", "parametrisation": "-", "theta_words": "-",
                       "speed": "-", "protocol": protocol, "seed": seed}
                for g in summary.to_dict(orient="records"):
                    for k in METRICS:
                        row[f"{g['group']}/{k}"] = g[k]
                rows.append(row)
    return pd.DataFrame(rows)


def aggregate(runs: pd.DataFrame) -> pd.DataFrame:
    cols = [f"{g}/{k}" for g in GROUPS for k in METRICS if f"{g}/{k}" in runs.columns]
    cols += [f"cv/{k}" for k in CV if f"cv/{k}" in runs.columns]
    grouped = runs.groupby(KEYS, sort=False)
    mean, std = grouped[cols].mean(), grouped[cols].std(ddof=0)
    out = mean.add_suffix(" mean").join(std.add_suffix(" std"))
    out["n_seeds"] = grouped.size()
    out = out.reset_index()
    order = {"phmm": 0, "nearest demonstration": 1, "direct GMR": 2}
    dep = {"none": 0, "linear": 1, "gmm": 2, "gmm_groups": 3}
    return out.sort_values(
        ["system", "protocol", "parametrisation", "dependency", "sharing", "n_states",
         "features"],
        key=lambda c: c.map(order) if c.name == "system" else
        c.map(dep).fillna(-1) if c.name == "dependency" else c, kind="stable",
    ).reset_index(drop=True)


def to_markdown(table: pd.DataFrame) -> str:
    cols = [f"{g}/{k}" for g in GROUPS for k in ("position_error_pct", "duration_error_pct")
            if f"{g}/{k} mean" in table.columns]
    cols += [f"cv/{k}" for k in CV if f"cv/{k} mean" in table.columns]
    short = {"log_likelihood_per_sample": "log-lik/sample",
             "sentence_recognition_pct": "sentence recog. %",
             "motion_recognition_pct": "motion recog. %", "endpoint_error": "endpoint"}
    head = ["system", "data", "protocol", "parametrisation", "theta", "speed", "dependency",
            "sharing", "N", "features"] + [
        c.split("/")[0] + ": " + short.get(c.split("/")[1], c.split("/")[1].replace(
            "_error_pct", " %")) for c in cols]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for _, r in table.iterrows():
        cells = [r["system"], r["data"], r["protocol"], r["parametrisation"], r["theta_words"],
                 r["speed"], r["dependency"], r["sharing"],
                 str(r["n_states"]) if r["n_states"] else "-", r["features"]]
        cells += ["-" if pd.isna(r[c + " mean"]) else
                  f"{r[c + ' mean']:.2f} ± {r[c + ' std']:.2f}" for c in cols]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def plot(table: pd.DataFrame, path: Path):
    from phmm_pyro.plotting import plt, save_figure  # generic plotting only

    fig, axes = plt.subplots(1, 2, figsize=(12, max(4, 0.28 * len(table) + 1.5)))
    labels = [f"{r.system} {r.data} {r.dependency} {r.sharing} N={r.n_states} {r.features}"
              for r in table.itertuples()]
    y = np.arange(len(table))
    for ax, metric in zip(axes, ("position_error_pct", "duration_error_pct"), strict=True):
        for k, (g, c) in enumerate(zip([*GROUPS, "cv"], ("tab:blue", "tab:orange", "tab:green",
                                                         "tab:red"), strict=True)):
            col = f"{g}/{metric}"
            if f"{col} mean" not in table.columns:
                continue
            ax.barh(y + 0.2 * (k - 1.5), table[f"{col} mean"], 0.2,
                    xerr=table[f"{col} std"], color=c, label=g)
        ax.set_yticks(y)
        ax.set_yticklabels(labels if metric == "position_error_pct" else [], fontsize=7)
        ax.set_xlabel(metric.replace("_", " "))
        ax.invert_yaxis()
        ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path)


def main():
    args = [a for a in sys.argv[1:] if "=" not in a]
    if len(args) != 1:
        raise SystemExit("usage: python benchmarks/compare.py SWEEP_DIR out=TABLE "
                         "[baselines=true]")
    cfg = OmegaConf.merge(OmegaConf.create({"out": "comparison", "baselines": True}),
                          OmegaConf.from_dotlist([a for a in sys.argv[1:] if "=" in a]))
    warnings.simplefilter("ignore")
    runs = load_runs(Path(args[0]))
    navigation = "seen/position_error_pct" in runs.columns
    if cfg.baselines and navigation:
        runs = pd.concat([runs, baseline_runs(runs)], ignore_index=True)
    table = aggregate(runs)
    out = Path(str(cfg.out))
    out.parent.mkdir(parents=True, exist_ok=True)
    table.to_csv(out.with_suffix(".csv"), index=False)
    md = to_markdown(table)
    out.with_suffix(".md").write_text(md)
    plot(table, out.with_suffix(".png"))
    print(md)
    print(f"{len(runs)} runs, {len(table)} configurations; wrote {out.with_suffix('.csv')}, "
          f"{out.with_suffix('.md')}, {out.with_suffix('.png')}")


if __name__ == "__main__":
    main()
