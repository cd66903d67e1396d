"""LASA with a continuous parameter: each demo's duration as theta.

    python benchmarks/lasa_duration.py out=lasa_duration.csv [shapes=all] [rate=50]

Leave-one-demo-out per shape: fit the tHMMs and a per-primitive PHMM (linear dependency on
theta = the demo's duration) on six demos, then predict the held-out demo's duration - the
plain tHMM from its expected duration, the PHMM from its parameters at the held-out demo's
theta. One row per shape: mean absolute duration error (%) of each, and of generation's
position error (% of path length) for both.
"""

from __future__ import annotations

import warnings

import numpy as np
import pandas as pd
from omegaconf import OmegaConf

from phmm_pyro.data import Demonstration, DemonstrationSet, load_lasa
from phmm_pyro.evaluation import trajectory_errors
from phmm_pyro.library import fit_library
from phmm_pyro.models import ConvergenceWarning

DEFAULTS = {"out": "lasa_duration.csv", "shapes": "all", "rate": 50.0, "baselines": True}


def with_duration_theta(data):
    return DemonstrationSet([
        Demonstration(d.demo_id, d.sentence, d.primitive, d.t, d.xy,
                      {"duration": d.duration}) for d in data])


SYSTEMS = ("thmm", "phmm", "nearest", "direct_gmr")


def leave_one_out(data, shapes, baselines: bool = False):
    """Per shape, the mean duration and position errors (%) of each system on held-out demos.

    ``baselines=True`` adds nearest-demonstration retrieval and direct GMR
    (:mod:`phmm_pyro.baselines`) with the same theta.
    """
    from phmm_pyro.baselines import DirectGMR, NearestDemonstration

    systems = SYSTEMS if baselines else SYSTEMS[:2]
    rows = {s: {f"{k}{m}": [] for k in systems for m in ("", "_pos")} for s in shapes}
    for k in range(7):
        train = DemonstrationSet([d for d in data if not d.demo_id.endswith(f"-{k}")])
        test = [d for d in data if d.demo_id.endswith(f"-{k}")]
        libs = {dep: fit_library(train, features="heading", time_axis="phase",
                                 dependency=dep, sharing="per_primitive",
                                 phmm_kwargs={"duration_bound": 2.0})
                for dep in ("none", "linear")}
        others = {}
        if baselines:
            others = {"nearest": NearestDemonstration(train),
                      "direct_gmr": DirectGMR(train, features="heading")}
        for d in test:
            for dep, key in (("none", "thmm"), ("linear", "phmm")):
                lib = libs[dep]
                theta, _ = lib.theta(d.sentence, {"duration": d.duration})
                m = lib.generate(d.primitive, theta)
                e = trajectory_errors(m.xy, m.duration, d.xy, d.duration)
                rows[d.primitive][key].append(e["duration_error_pct"])
                rows[d.primitive][key + "_pos"].append(e["position_error_pct"])
            for key, b in others.items():
                t, xy, duration = b.generate(d.primitive, b.theta(d.sentence,
                                                                  {"duration": d.duration}))
                e = trajectory_errors(xy, duration, d.xy, d.duration)
                rows[d.primitive][key].append(e["duration_error_pct"])
                rows[d.primitive][key + "_pos"].append(e["position_error_pct"])
    out = []
    for s, r in rows.items():
        row = {"shape": s}
        for key in systems:
            row[f"{key}_duration_error_pct"] = float(np.mean(r[key]))
            row[f"{key}_position_error_pct"] = float(np.mean(r[key + "_pos"]))
        out.append(row)
    return pd.DataFrame(out)


def main():
    cfg = OmegaConf.merge(OmegaConf.create(DEFAULTS), OmegaConf.from_cli())
    warnings.simplefilter("ignore", ConvergenceWarning)
    shapes = None if cfg.shapes == "all" else list(cfg.shapes)
    # A common sample rate, so that durations are numbers of samples (see load_lasa).
    data = with_duration_theta(load_lasa(shapes, rate=float(cfg.rate)))
    table = leave_one_out(data, data.primitives, baselines=bool(cfg.baselines))
    table.to_csv(cfg.out, index=False)
    print(table.round(2).to_string(index=False))
    means = table.drop(columns="shape").mean()
    print("mean over shapes:\n" + means.round(2).to_string())
    better = (table.phmm_duration_error_pct < table.thmm_duration_error_pct).mean()
    print(f"PHMM predicts the held-out duration better on {better:.0%} of shapes; mean "
          f"{table.phmm_duration_error_pct.mean():.2f}% vs tHMM "
          f"{table.thmm_duration_error_pct.mean():.2f}%")
    print(f"wrote {cfg.out}")


if __name__ == "__main__":
    main()
