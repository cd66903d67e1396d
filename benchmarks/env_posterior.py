"""Coverage of the environment posterior on held-out demonstrations, for one and two
continuous features.

    python benchmarks/env_posterior.py out=env_posterior.csv [n_train=25] [n_test=9]
        [cases=box,box_mass] [scenario=default] [seeds=[0]] [max_per_primitive=25]
        [folds=10] [nuts=0]

For each case and seed s, trains the default system (``phmm-train``'s ``model=generalized``,
:func:`default_model.default_settings`: per-demo reference) on the navigation data of
``scenario`` (``default``, or ``perturbed``: phmm_experiment.py's ``PERTURBED``, other
geometry, rate, speed, adverb factors, jitter and noise; or ``reach3d``, the 3-D reaches,
whose feature is the obstacle height) with seed 2s, ``n_train`` demos per
primitive, the environment posterior calibrated on held-out folds (``env_calibration``, one
temperature per feature, timed on its own; ``folds`` and ``max_per_primitive`` default to
``phmm-train``'s), then describes ``n_test`` demos per primitive
generated with seed 2s + 1 (never used in fitting or calibration) with ``uncertainty=True``
(the environment unknown): the 90 % interval of each feature covers the true value or not.
Cases: ``box`` (the scenario's one feature: box_size, or height) and ``box_mass`` (it and a
mass that slows a demo down,
:func:`phmm_pyro.scenarios.navigation.with_mass`: the two-feature data of the tests). Per
case, seed and feature: coverage, mean interval width beside the training spread (std and
range), the mean absolute error of the MAP and of the posterior mean, the feature's
calibrated temperature and held-out-fold coverage, training and calibration seconds and the
median seconds per ``describe``; also on the primitives whose path depends on that feature
alone (``sensitive``: the four detours; reach over the obstacle). With two features, method ``scalar`` is the same posterior at one temperature for
both (the largest: what one scalar calibrated to cover every feature gives), for the
comparison. A second table (``*_summary.csv``) has mean +- std over the seeds. ``nuts=N``: also
NUTS (at the largest of the temperatures: one tempered likelihood) on the first N test
demos (coverage and seconds per describe), for the comparison of methods.
"""

from __future__ import annotations

import platform
import time
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import torch
from omegaconf import OmegaConf

DEFAULTS = {"out": None, "n_train": 25, "n_test": 9, "cases": "box,box_mass",
            "scenario": "default", "seeds": [0], "max_per_primitive": 25, "folds": 10,
            "nuts": 0}
SCENARIOS = ("default", "perturbed", "reach3d")


def sensitive_primitives(scenario):
    """The primitives whose path depends on the scenario's own feature (box or height)."""
    if scenario == "reach3d":
        return ("reach over the obstacle",)
    from phmm_pyro.data.navigation import DETOUR_PRIMITIVES

    return tuple(DETOUR_PRIMITIVES)


def scenario_config(name):
    from phmm_pyro.data.navigation import ScenarioConfig

    if name == "default":
        return ScenarioConfig()
    if name == "perturbed":
        from phmm_experiment import PERTURBED

        return PERTURBED
    raise SystemExit(f"error: unknown scenario {name!r} ({', '.join(SCENARIOS)})")


def case_data(case, n_train, n_test, scenario="default", seed=0):
    from phmm_pyro.data import make_navigation_dataset
    from phmm_pyro.scenarios.navigation import with_mass

    if scenario == "reach3d":
        from phmm_pyro.scenarios.reach3d import make_reach_dataset

        train = make_reach_dataset(seed=2 * seed, n_per_primitive=n_train)
        test = make_reach_dataset(seed=2 * seed + 1, n_per_primitive=n_test)
    else:
        cfg = scenario_config(scenario)
        train = make_navigation_dataset(seed=2 * seed, n_per_primitive=n_train, cfg=cfg)
        test = make_navigation_dataset(seed=2 * seed + 1, n_per_primitive=n_test, cfg=cfg)
    if case == "box_mass":
        train, test = with_mass(train, seed=2 * seed), with_mass(test, seed=2 * seed + 1)
    elif case != "box":
        raise SystemExit(f"error: unknown case {case!r} (box, box_mass)")
    return train, test


def run_case(case, cfg, seed):
    from default_model import default_settings

    from phmm_pyro import MotionLanguageSystem
    from phmm_pyro.models import ConvergenceWarning
    from phmm_pyro.system.uncertainty import with_env_calibration

    train, test = case_data(case, int(cfg.n_train), int(cfg.n_test), str(cfg.scenario), seed)
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        system = MotionLanguageSystem.fit(train, **default_settings(dim=train[0].dim))
    fit_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    with_env_calibration(system, train, {"folds": int(cfg.folds), "seed": int(seed),
                                         "max_per_primitive": int(cfg.max_per_primitive)})
    cal_s = time.perf_counter() - t0
    cal = system.env_posterior
    print(f"# {cfg.scenario} {case} seed {seed}: fit {fit_s:.1f} s, calibration {cal_s:.1f} "
          f"s: {cal}", flush=True)
    names = list(train.env_names)
    records = []
    for i, d in enumerate(test):
        methods = ["laplace"] + (["scalar"] if len(names) > 1 else []) + (
            ["nuts"] if i < int(cfg.nuts) else [])
        for method in methods:
            t1 = time.perf_counter()
            if method == "laplace":
                r = system.describe((d.t, d.pos), uncertainty=True)
                post = r.env_posterior
            elif method == "scalar":  # one temperature for all: the largest, at the same MAP
                post = _scalar(system, r, d, names, cal)
            else:
                r = system.describe((d.t, d.pos))
                post = _nuts(system, r, d, names, cal)
            sec = time.perf_counter() - t1
            for n in names:
                v, true = post[n], float(d.env[n])
                records.append({"case": case, "seed": seed, "method": method, "feature": n,
                                "primitive": d.primitive, "recognised": r.primitive,
                                "true": true, **{k: v[k] for k in ("map", "mean", "low",
                                                                   "high")},
                                "covered": v["low"] <= true <= v["high"],
                                "width": v["high"] - v["low"], "seconds": sec})
    df = pd.DataFrame(records)
    rows = []
    for (method, feature), g in df.groupby(["method", "feature"], sort=False):
        spread = np.array([dd.env[feature] for dd in train])
        sensitive = g[g.primitive.isin(sensitive_primitives(str(cfg.scenario)))]
        for subset, h in (("all", g), ("sensitive", sensitive)):
            if h.empty:
                continue
            rows.append({
                "scenario": cfg.scenario, "case": case, "seed": seed, "method": method,
                "feature": feature, "demos": subset,
                "n": len(h), "coverage": h.covered.mean(), "mean_width": h.width.mean(),
                "train_std": spread.std(), "train_range": spread.max() - spread.min(),
                "map_mae": (h["map"] - h.true).abs().mean(),
                "mean_mae": (h["mean"] - h.true).abs().mean(),
                "recognised": (h.primitive == h.recognised).mean(),
                "temperature": (cal.temperature[feature] if method == "laplace"
                                else max(cal.temperature.values())),
                "cal_coverage": cal.coverage[feature],
                "fit_s": fit_s, "calibration_s": cal_s,
                "describe_s_median": h.seconds.median()})
    return rows


def _scalar(system, r, d, names, cal):
    """The Laplace posterior at one temperature for every feature, the largest of the
    calibrated ones (what one scalar calibrated for every feature gives: the smallest tau
    covering every feature), at ``r``'s MAP: the comparison with per-feature taus."""
    return _posterior(system, r, d, names, cal, temperature=max(cal.temperature.values()))


def _nuts(system, r, d, names, cal):
    """NUTS at the calibrated temperature (the largest of the features') on the recognised
    primitive (the Laplace path's MAP as the start), 100 draws after 100 warm-up steps."""
    return _posterior(system, r, d, names, cal, method="nuts")


def _posterior(system, r, d, names, cal, **options):
    """``env_uncertainty`` of demo ``d`` under the primitive ``r`` recognised, every feature in
    ``names`` unknown over its prior box, from ``r``'s MAP."""
    from phmm_pyro.describe import env_uncertainty
    from phmm_pyro.system.uncertainty import env_box

    lib = system.library
    z = lib.encoder.encode(d.t, d.pos)
    seq = np.column_stack([d.t, z.values])
    unknown = {n: np.array(env_box(system.env_ranges, n)) for n in names}
    return env_uncertainty(lib.phmms[r.primitive], seq, r.theta[: len(lib.vocabulary)],
                           lib.env_names, {}, unknown, r.env, calibration=cal, **options)


SUMMARY = ["coverage", "mean_width", "map_mae", "mean_mae", "temperature", "cal_coverage",
           "calibration_s", "fit_s", "describe_s_median"]


def summarise(table):
    """Mean and std over the seeds per (scenario, case, method, feature, demos)."""
    keys = ["scenario", "case", "method", "feature", "demos"]
    g = table.groupby(keys, sort=False)
    out = g[SUMMARY].agg(["mean", "std"])
    out.columns = [f"{a}_{b}" for a, b in out.columns]
    out.insert(0, "seeds", g.size())
    out.insert(1, "n", g["n"].sum())
    for c in ("train_std", "train_range"):
        out[c] = g[c].mean()
    return out.reset_index()


def main():
    cfg = OmegaConf.merge(OmegaConf.create(DEFAULTS), OmegaConf.from_cli())
    if str(cfg.scenario) not in SCENARIOS:
        raise SystemExit(f"error: unknown scenario {cfg.scenario!r} ({', '.join(SCENARIOS)})")
    torch.set_num_threads(1)
    import os

    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    seeds = list(cfg.seeds) if OmegaConf.is_list(cfg.seeds) else [int(cfg.seeds)]
    rows = []
    for case in str(cfg.cases).split(","):  # every seed of a case, then the next case
        for seed in seeds:
            rows += run_case(case.strip(), cfg, int(seed))
            if cfg.out:  # what is done so far, rewritten after each (case, seed)
                _write(pd.DataFrame(rows), str(cfg.out))
    table = pd.DataFrame(rows)
    summary = summarise(table)
    load2 = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"# {platform.node()}, torch {torch.__version__}, one thread, load {load:.1f} at "
          f"start, {load2:.1f} at end")
    with pd.option_context("display.width", 250, "display.max_columns", 40):
        print(table.round(3).to_string(index=False))
        print(summary.round(3).to_string(index=False))
    if cfg.out:
        _write(table, str(cfg.out))


def _write(table, path):
    out = Path(path)
    table.to_csv(out, index=False)
    summarise(table).to_csv(out.with_name(out.stem + "_summary.csv"), index=False)


if __name__ == "__main__":
    main()
