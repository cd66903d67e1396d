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

DEFAULTS = {"out": "lasa_duration.csv", "shapes": "all", "rate": 50.0}


def with_duration_theta(data):
    return DemonstrationSet([
        Demonstration(d.demo_id, d.sentence, d.primitive, d.t, d.xy,
                      {"duration": d.duration}) for d in data])


def leave_one_out(data, shapes):
    rows = {s: {"thmm": [], "phmm": [], "thmm_pos": [], "phmm_pos": []} for s in shapes}
    for k in range(7):
        train = DemonstrationSet([d for d in data if not d.demo_id.endswith(f"-{k}")])
        test = [d for d in data if d.demo_id.endswith(f"-{k}")]
        libs = {dep: fit_library(train, features="heading", time_axis="phase",
                                 dependency=dep, sharing="per_primitive",
                                 phmm_kwargs={"duration_bound": 2.0})
                for dep in ("none", "linear")}
        for d in test:
            for dep, key in (("none", "thmm"), ("linear", "phmm")):
                lib = libs[dep]
                theta, _ = lib.theta(d.sentence, {"duration": d.duration})
                m = lib.generate(d.primitive, theta)
                e = trajectory_errors(m.xy, m.duration, d.xy, d.duration)
                rows[d.primitive][key].append(e["duration_error_pct"])
                rows[d.primitive][key + "_pos"].append(e["position_error_pct"])
    return pd.DataFrame([{"shape": s, **{f"{k}_mean": float(np.mean(v)) for k, v in r.items()}}
                         for s, r in rows.items()]).rename(columns={
        "thmm_mean": "thmm_duration_error_pct", "phmm_mean": "phmm_duration_error_pct",
        "thmm_pos_mean": "thmm_position_error_pct", "phmm_pos_mean": "phmm_position_error_pct"})


def main():
    cfg = OmegaConf.merge(OmegaConf.create(DEFAULTS), OmegaConf.from_cli())
    warnings.simplefilter("ignore", ConvergenceWarning)
    shapes = None if cfg.shapes == "all" else list(cfg.shapes)
    # A common sample rate, so that durations are numbers of samples (see load_lasa).
    data = with_duration_theta(load_lasa(shapes, rate=float(cfg.rate)))
    table = leave_one_out(data, data.primitives)
    table.to_csv(cfg.out, index=False)
    print(table.round(2).to_string(index=False))
    better = (table.phmm_duration_error_pct < table.thmm_duration_error_pct).mean()
    print(f"PHMM predicts the held-out duration better on {better:.0%} of shapes; mean "
          f"{table.phmm_duration_error_pct.mean():.2f}% vs tHMM "
          f"{table.thmm_duration_error_pct.mean():.2f}%")
    print(f"wrote {cfg.out}")


if __name__ == "__main__":
    main()
