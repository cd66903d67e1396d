"""The paper's experiment and the dependency x sharing comparison on the navigation data.

    python benchmarks/phmm_experiment.py out=phmm.csv [seed=0] [features=heading]
        [time_axis=phase] [n_states=8]

For dependency {none, linear, gmm} x sharing {shared, per_primitive} (the shared model is
fitted without ``go behind the box left``, as in the paper; its own tHMM is still trained),
generates motions and compares them with the scenario's noise-free ground truth:

- ``seen``: the six other primitives, every adverb, box sizes 1, 2, 3;
- ``held_out``: ``go behind the box left``, every adverb, box sizes 1, 2, 3;
- ``extrapolated``: both, box sizes 0.8, 4, 5.

Prints and writes one row per (dependency, sharing, group): mean position error (% of the
path length, after equal-arc-length resampling), end-point error (m) and duration error (%).
Then the paper's orderings for the held-out primitive with the generalized GMM model
(durations, lateral extent over box sizes, marginal queries) and which training primitives
the GMR responsibilities lean on, written beside the table as ``*_orderings.json``.
"""

from __future__ import annotations

import json
import time
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
from omegaconf import OmegaConf

from phmm_pyro.data import ADVERBS, ground_truth, make_navigation_dataset
from phmm_pyro.library import fit_library
from phmm_pyro.models import ConvergenceWarning
from phmm_pyro.scenarios.navigation import evaluate_navigation

HELD_OUT = "go behind the box left"
METRICS = ["position_error_pct", "endpoint_error_m", "duration_error_pct"]
DEFAULTS = {"out": "phmm.csv", "seed": 0, "features": "heading", "time_axis": "phase",
            "n_states": 8}


def sentence(primitive, adverb):
    return primitive if adverb is None else f"{primitive} {adverb}"


def orderings(lib):
    out = {}
    theta, _ = lib.theta(HELD_OUT, {"box_size": 2.0})
    out["durations_s"] = {str(a): lib.generate(HELD_OUT, lib.theta(
        sentence(HELD_OUT, a), {"box_size": 2.0})[0]).duration for a in ADVERBS}
    ext = {}
    for box in (0.8, 1, 2, 3, 4, 5):
        m = lib.generate(HELD_OUT, lib.theta(HELD_OUT, {"box_size": box})[0])
        ext[str(box)] = float(np.abs(m.xy[:, 0]).max())
    out["lateral_extent_m"] = ext
    out["true_lateral_extent_m"] = {str(b): float(np.abs(ground_truth(HELD_OUT, None, b)[1][
        :, 0]).max()) for b in (0.8, 1, 2, 3, 4, 5)}
    fast, slow = lib.index_of("word:fast"), lib.index_of("word:slow")
    marg = {}
    for key, (vf, vs) in {"fast=1,slow=0": (1, 0), "fast=0,slow=0": (0, 0),
                          "fast=0,slow=1": (0, 1)}.items():
        q = theta.copy()
        q[fast], q[slow] = vf, vs
        marg[key] = lib.generate(HELD_OUT, q, given=[fast, slow]).duration
    out["marginal_durations_s"] = marg
    d, e, mg = out["durations_s"], list(ext.values()), list(marg.values())
    out["checks"] = {
        "fast < none < slow": bool(d["fast"] < d["None"] < d["slow"]),
        "extent increasing over 0.8..5": bool(np.all(np.diff(e) > 0)),
        "marginal fast < none < slow": bool(mg[0] < mg[1] < mg[2]),
    }
    lean = {}
    for a in ADVERBS:
        for box in (1.0, 2.0, 3.0, 5.0):
            par = lib.phmms[HELD_OUT].parameters(lib.theta(sentence(HELD_OUT, a),
                                                           {"box_size": box})[0],
                                                 group_weights=True)
            if par.group_weights:
                top = list(par.group_weights[0].items())[:3]
                lean[f"{a}, box {box:g}"] = {k: round(v, 3) for k, v in top}
    out["responsibilities_lean_on"] = lean
    return out


def main():
    cfg = OmegaConf.merge(OmegaConf.create(DEFAULTS), OmegaConf.from_cli())
    warnings.simplefilter("ignore", ConvergenceWarning)
    data = make_navigation_dataset(seed=int(cfg.seed))
    rows, extra = [], {}
    for dep in ("none", "linear", "gmm"):
        for sharing in ("shared", "per_primitive"):
            start = time.perf_counter()
            lib = fit_library(data, features=cfg.features, n_states=int(cfg.n_states),
                              time_axis=cfg.time_axis, dependency=dep, sharing=sharing,
                              holdout=[HELD_OUT] if sharing == "shared" else [])
            fit_s = time.perf_counter() - start
            table = evaluate_navigation(lib, holdout=[HELD_OUT])
            groups = list(table.groupby("group", sort=False))
            # the held-out primitive alone at extrapolated sizes
            groups.append(("held_out_extrapolated", table[
                (table.primitive == HELD_OUT) & (table.group == "extrapolated")]))
            for g, sub in groups:
                row = {"dependency": dep, "sharing": sharing, "group": g, "n": len(sub)}
                for k in METRICS:
                    row[k] = float(sub[k].mean())
                row["position_error_pct_max"] = float(sub["position_error_pct"].max())
                row["fit_seconds"] = fit_s
                rows.append(row)
            extra[f"{dep}/{sharing}"] = orderings(lib)
            print(f"fitted dependency={dep} sharing={sharing} in {fit_s:.1f} s", flush=True)
    table = pd.DataFrame(rows)
    table.to_csv(cfg.out, index=False)
    with pd.option_context("display.width", 200, "display.max_columns", 20):
        print(table.round(3).to_string(index=False))
    out = Path(cfg.out)
    path = out.with_name(out.stem + "_orderings.json")
    path.write_text(json.dumps(extra, indent=2))
    print(json.dumps(extra["gmm/shared"], indent=2))
    print(f"wrote {cfg.out} and {path}")


if __name__ == "__main__":
    main()
