"""Coverage of the environment posterior on held-out demonstrations, for one and two
continuous features.

    python benchmarks/env_posterior.py out=env_posterior.csv [n_train=25] [n_test=9]
        [cases=box,box_mass] [max_per_primitive=6] [folds=3] [nuts=0]

For each case, trains the default system (``model=generalized``: effects, GMM with one
component per primitive, shared, anchored, pooled speed) on the navigation data (seed 0,
``n_train`` demos per primitive) with the environment posterior calibrated on held-out
folds (``env_calibration``, timed on its own), then describes ``n_test`` demos per
primitive generated with another seed (1: never used in fitting or calibration) with
``uncertainty=True`` (the environment unknown): the 90 % interval of each feature covers the
true value or not. Cases: ``box`` (box_size) and ``box_mass`` (box_size and a mass that
slows a demo down, time stretched by 0.7 + 0.3 * mass, drawn from {0.5, 1, 1.5, 2}: the
user-style two-feature data of the tests). Per case and feature: coverage, mean interval
width beside the training spread (std and range), the mean absolute error of the MAP and of
the posterior mean, the calibrated temperature, training and calibration seconds and the
median seconds per ``describe``; also on the box-sensitive primitives (the four detours)
alone. ``nuts=N``: also NUTS at the same temperature on the first N test demos (coverage
and seconds per describe), for the comparison of methods.
"""

from __future__ import annotations

import platform
import time
import warnings

import numpy as np
import pandas as pd
import torch
from omegaconf import OmegaConf

DEFAULTS = {"out": None, "n_train": 25, "n_test": 9, "cases": "box,box_mass",
            "max_per_primitive": 6, "folds": 3, "nuts": 0, "seed": 0}
SETTINGS = dict(dependency="gmm_groups", sharing="shared",
                phmm_kwargs=dict(parametrisation="effects", anchor=True, speed="pooled"))


def with_mass(dataset, seed=0, masses=(0.5, 1.0, 1.5, 2.0)):
    """The navigation demos plus ``mass`` (as tests/conftest.py's ``with_mass``)."""
    from phmm_pyro.data import Demonstration, DemonstrationSet

    rng = np.random.default_rng(seed)
    out = []
    for d in dataset:
        m = float(rng.choice(masses))
        out.append(Demonstration(d.demo_id, d.sentence, d.primitive, d.t * (0.7 + 0.3 * m),
                                 d.pos, {**d.env, "mass": m}))
    return DemonstrationSet(out)


def case_data(case, n_train, n_test):
    from phmm_pyro.data import make_navigation_dataset

    train = make_navigation_dataset(seed=0, n_per_primitive=n_train)
    test = make_navigation_dataset(seed=1, n_per_primitive=n_test)
    if case == "box_mass":
        train, test = with_mass(train, seed=0), with_mass(test, seed=1)
    elif case != "box":
        raise SystemExit(f"error: unknown case {case!r} (box, box_mass)")
    return train, test


def run_case(case, cfg):
    from phmm_pyro import MotionLanguageSystem
    from phmm_pyro.data.navigation import DETOUR_PRIMITIVES
    from phmm_pyro.models import ConvergenceWarning
    from phmm_pyro.system.uncertainty import with_env_calibration

    train, test = case_data(case, int(cfg.n_train), int(cfg.n_test))
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        system = MotionLanguageSystem.fit(train, **SETTINGS)
    fit_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    with_env_calibration(system, train, {"folds": int(cfg.folds), "seed": int(cfg.seed),
                                         "max_per_primitive": int(cfg.max_per_primitive)})
    cal_s = time.perf_counter() - t0
    cal = system.env_posterior
    print(f"# {case}: fit {fit_s:.1f} s, calibration {cal_s:.1f} s: {cal}", flush=True)
    names = list(train.env_names)
    records = []
    for i, d in enumerate(test):
        for method in ("laplace", "nuts") if i < int(cfg.nuts) else ("laplace",):
            t1 = time.perf_counter()
            if method == "laplace":
                r = system.describe((d.t, d.pos), uncertainty=True)
                post = r.env_posterior
            else:
                r = system.describe((d.t, d.pos))
                post = _nuts(system, r, d, names, cal)
            sec = time.perf_counter() - t1
            for n in names:
                v, true = post[n], float(d.env[n])
                records.append({"case": case, "method": method, "feature": n,
                                "primitive": d.primitive, "recognised": r.primitive,
                                "true": true, **{k: v[k] for k in ("map", "mean", "low",
                                                                   "high")},
                                "covered": v["low"] <= true <= v["high"],
                                "width": v["high"] - v["low"], "seconds": sec})
    df = pd.DataFrame(records)
    rows = []
    for (method, feature), g in df.groupby(["method", "feature"], sort=False):
        spread = np.array([dd.env[feature] for dd in train])
        for subset, h in (("all", g), ("detours", g[g.primitive.isin(DETOUR_PRIMITIVES)])):
            if h.empty:
                continue
            rows.append({
                "case": case, "method": method, "feature": feature, "demos": subset,
                "n": len(h), "coverage": h.covered.mean(), "mean_width": h.width.mean(),
                "train_std": spread.std(), "train_range": spread.max() - spread.min(),
                "map_mae": (h["map"] - h.true).abs().mean(),
                "mean_mae": (h["mean"] - h.true).abs().mean(),
                "recognised": (h.primitive == h.recognised).mean(),
                "temperature": cal.temperature, "cal_coverage": cal.coverage[feature],
                "fit_s": fit_s, "calibration_s": cal_s,
                "describe_s_median": h.seconds.median()})
    return rows


def _nuts(system, r, d, names, cal):
    """NUTS at the calibrated temperature on the recognised primitive (the Laplace path's
    MAP as the start), 100 draws after 100 warm-up steps."""
    from phmm_pyro.describe import env_uncertainty
    from phmm_pyro.system.uncertainty import env_box

    lib = system.library
    z = lib.encoder.encode(d.t, d.pos)
    seq = np.column_stack([d.t, z.values])
    unknown = {n: np.array(env_box(system.env_ranges, n)) for n in names}
    return env_uncertainty(lib.phmms[r.primitive], seq, r.theta[: len(lib.vocabulary)],
                           lib.env_names, {}, unknown, r.env, calibration=cal,
                           method="nuts")


def main():
    cfg = OmegaConf.merge(OmegaConf.create(DEFAULTS), OmegaConf.from_cli())
    torch.set_num_threads(1)
    import os

    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    rows = []
    for case in str(cfg.cases).split(","):
        rows += run_case(case.strip(), cfg)
    table = pd.DataFrame(rows)
    print(f"# {platform.node()}, torch {torch.__version__}, one thread, load {load:.1f}")
    with pd.option_context("display.width", 250, "display.max_columns", 30):
        print(table.round(3).to_string(index=False))
    if cfg.out:
        table.to_csv(cfg.out, index=False)


if __name__ == "__main__":
    main()
