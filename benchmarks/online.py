"""Online recognition on held-out demonstrations, against two baselines, in one run.

    python benchmarks/online.py out=online.csv [model_path=MODEL] [test_seed=1]
        [n_per_primitive=10] [scenario.rate=30 scenario.noise=0.001 ...] [data=lasa]
        [data=reach3d] [features=NAME]

Navigation (default): the system is trained on dataset seed 0 (or read from ``model_path``,
which must have been trained on seed 0 of the same scenario) and tested on demos of
``test_seed``, a seed it never saw. ``scenario.*`` overrides fields of
:class:`phmm_pyro.data.navigation.ScenarioConfig` (rate, noise, box_y, ...) for both.
Reported, one row per (method, metric, fraction):

- accuracy at 10, 20, ..., 100 % of each motion observed, for the online recognizer
  (``online``), prefix re-scoring with ``TimeBasedHMM.score`` on the whole prefix
  (``rescore``: the same causal features, each prefix scored as a complete motion), and
  nearest-demonstration prefix matching (``nearest``: the training demo whose positions at
  the same times are closest, mean distance);
- phase error (|estimated phase - t / T|) and the elapsed-fraction error;
- remainder position error at 25 / 50 / 75 %: ``predict_remainder`` against the demo's
  actual rest, both resampled to equal arc length, mean distance in % of the demo's path
  length (and the end-point error in m): for the most probable primitive without the
  sentence (``remainder_*``) and for the primitive the demo's sentence names, with its
  words (``said_remainder_*``: the spoken command agrees with the motion);
- disagreement: every held-out demo paired with the sentence of every other primitive
  (mismatch) and with its own (match). For a mismatch the fraction of the motion at which
  the flag first rises; pairs are split by where the two primitives' noise-free paths part
  (the first time the performed path is farther than 5 % of its length from the other path):
  ``early`` (first half) or ``late``. False alarms: matching pairs flagged at any time;
- per-sample update latency (median, p95, mean over every sample of every demo) of the
  online recognizer, and the latency of re-scoring all primitives on the prefix at 50 %.

``features=NAME`` trains with ``conf/features/NAME.yaml`` (heading, curvature,
angular_rate, direction3d, position; default: the library's heading, direction3d on
reach3d). ``data=reach3d``: the 3-D reaching scenario, trained on seed ``train_seed`` and
tested on ``n_per_primitive`` demos per primitive of ``test_seed`` (accuracy, phase,
remainder and latency; no disagreement figures).

``data=lasa``: the 30 LASA shapes, trained on demos 0-4 of each, tested on demos 5 and 6;
accuracy against fraction observed and latency (no remainder or disagreement figures).
"""

from __future__ import annotations

import time
import warnings

import numpy as np
import pandas as pd
from omegaconf import OmegaConf

from phmm_pyro import MotionLanguageSystem
from phmm_pyro.data import DemonstrationSet
from phmm_pyro.evaluation import resample_by_arc_length
from phmm_pyro.models import ConvergenceWarning
from phmm_pyro.online import DisagreementRule, OnlineRecognizer, RecognizerConfig
from phmm_pyro.ops.kinematics import path_length

DEFAULTS = {"out": "online.csv", "model_path": None, "data": "navigation", "features": None,
            "train_seed": 0,
            "test_seed": 1, "n_per_primitive": 10, "scenario": {}, "threads": 1,
            "rule": {"threshold": 0.005, "hold": 0.1, "correlation_time": 0.4}, "durations": 64,
            "recognizer": {}}
FRACTIONS = np.round(np.arange(1, 11) / 10, 2)
REMAINDER_AT = (0.25, 0.5, 0.75)


def nearest_demo(train: DemonstrationSet, t, xy) -> str:
    """Primitive of the training demo whose positions at the same times are closest."""
    best, label = np.inf, None
    for d in train:
        px = np.interp(t, d.t, d.xy[:, 0])
        py = np.interp(t, d.t, d.xy[:, 1])
        if xy.shape[1] == 2:
            dist = float(np.hypot(px - xy[:, 0], py - xy[:, 1]).mean())
        else:  # 3-D
            pz = np.interp(t, d.t, d.xy[:, 2])
            dist = float(np.sqrt((px - xy[:, 0]) ** 2 + (py - xy[:, 1]) ** 2 +
                                 (pz - xy[:, 2]) ** 2).mean())
        if dist < best:
            best, label = dist, d.primitive
    return label


def rescore(system, seq) -> str:
    lib = system.library
    scores = {p: lib.phmms[p].thmm.score(seq) for p in lib.primitives}
    return max(scores, key=scores.get)


def parting_fraction(a: str, b: str, env, cfg) -> float:
    """Fraction of primitive a's noise-free motion before it leaves primitive b's path."""
    from phmm_pyro.data.navigation import ground_truth, ground_truth_path

    t, xy = ground_truth(a, None, env["box_size"], cfg)
    other = ground_truth_path(b, env["box_size"], n=4001, cfg=cfg)
    tol = 0.05 * path_length(xy)
    dist = np.min(np.linalg.norm(xy[:, None, :] - other[None, ::4, :], axis=2), axis=1)
    out = np.flatnonzero(dist > tol)
    return float(t[out[0]] / t[-1]) if out.size else 1.0


def scen_has_sentences(system, d) -> bool:
    """Whether the demo's sentence has a known word (LASA's shape names do too)."""
    words, _ = system.library.vocabulary.encode(d.sentence)
    return bool(np.asarray(words).any())


def run_demo(system, d, cfg_bench, rule):
    """Stream one demo; returns the per-fraction records and the posterior series."""
    env = dict(d.env)
    # The demo's own sentence: the remainder is predicted with and without its words (the
    # posteriors and likelihoods do not depend on it; disagreement is evaluated for every
    # sentence from the recorded likelihoods).
    sentence = d.sentence if scen_has_sentences(system, d) else None
    config = RecognizerConfig.from_options(
        OmegaConf.to_container(cfg_bench.recognizer, resolve=True), rule=rule,
        durations=int(cfg_bench.durations))
    rec = OnlineRecognizer(system, env=env, sentence=sentence, config=config)
    T = len(d.t)
    marks = {max(int(round(f * T)) - 1, 0): f for f in FRACTIONS}
    rmarks = {max(int(round(f * T)) - 1, 0): f for f in REMAINDER_AT}
    lat = np.empty(T)
    cpu = np.empty(T)
    loglik = np.empty((T, len(rec.primitives)))
    feats = np.empty((T, len(system.library.encoder.kinds(d.dim))))
    cols = ["x", "y", "z"][:d.dim]
    rows, rem = [], []
    length = path_length(d.xy)
    for k in range(T):
        c0, t0 = time.thread_time(), time.perf_counter()
        e = rec.update(d.t[k], *d.xy[k])
        lat[k] = time.perf_counter() - t0
        cpu[k] = time.thread_time() - c0
        loglik[k] = [e.rule_log_likelihood[p] for p in rec.primitives]
        feats[k] = rec.encoder.values
        if k in marks:
            rows.append({"fraction": marks[k], "online": e.best, "phase_err":
                         abs(e.phase - d.t[k] / d.t[-1]), "elapsed_err":
                         abs(e.elapsed - d.t[k] / d.t[-1]), "k": k})
        if k in rmarks:
            true = d.xy[k:]
            row = {"fraction": rmarks[k]}
            for tag, r in (("", rec.predict_remainder(e.best, use_sentence=False)),
                           ("said_", rec.predict_remainder(d.primitive))):
                pred = r[cols].to_numpy()
                if len(true) >= 2 and len(pred) >= 2:
                    err = np.linalg.norm(resample_by_arc_length(pred) - resample_by_arc_length(
                        true), axis=1).mean()
                else:
                    err = np.linalg.norm(pred[-1] - true[-1])
                row[f"{tag}remainder_err_pct"] = 100 * err / length
                row[f"{tag}remainder_end_err_m"] = float(np.linalg.norm(pred[-1] - true[-1]))
            rem.append(row)
    return rec, rows, rem, (lat, cpu), loglik, feats


def main():
    cfg = OmegaConf.merge(OmegaConf.create(DEFAULTS), OmegaConf.from_cli())
    warnings.simplefilter("ignore", ConvergenceWarning)
    import torch

    torch.set_num_threads(int(cfg.threads))
    rule = DisagreementRule(**OmegaConf.to_container(cfg.rule))
    if cfg.data == "lasa":
        from phmm_pyro.data import load_lasa

        data = load_lasa(rate=50.0)
        idx = {d.demo_id: int(str(d.demo_id).rsplit("-", 1)[1]) for d in data}
        train = DemonstrationSet([d for d in data if idx[d.demo_id] < 5])
        test = DemonstrationSet([d for d in data if idx[d.demo_id] >= 5])
        scen = None
    elif cfg.data == "reach3d":
        from phmm_pyro.scenarios.reach3d import make_reach_dataset

        train = make_reach_dataset(seed=int(cfg.train_seed))
        test = make_reach_dataset(seed=int(cfg.test_seed), n_per_primitive=int(
            cfg.n_per_primitive))
        scen = None
    else:
        from phmm_pyro.data.navigation import ScenarioConfig, make_navigation_dataset

        scen = ScenarioConfig(**OmegaConf.to_container(cfg.scenario))
        train = make_navigation_dataset(seed=int(cfg.train_seed), cfg=scen)
        test = make_navigation_dataset(seed=int(cfg.test_seed),
                                       n_per_primitive=int(cfg.n_per_primitive), cfg=scen)
    if cfg.model_path:
        system = MotionLanguageSystem.load(cfg.model_path)
    else:
        t0 = time.time()
        features = cfg.features or ("direction3d" if cfg.data == "reach3d" else None)
        if features is None:
            system = MotionLanguageSystem.fit(train)
        else:  # as phmm-train's features=NAME (conf/features/NAME.yaml)
            from hydra.utils import instantiate

            from phmm_pyro.cli import compose_config

            enc = instantiate(compose_config("train", [f"features={features}"]).features)
            system = MotionLanguageSystem.fit(train, features=enc)
        print(f"trained in {time.time() - t0:.0f} s", flush=True)
    prims = system.primitives
    # Only primitives the model knows can be recognised (a model may leave some out).
    test = DemonstrationSet([d for d in test if d.primitive in prims])
    records, rems, lats, cpus, rescore_lat, rescore_cpu = [], [], [], [], [], []
    pairs = []
    for i, d in enumerate(test):
        rec, rows, rem, lat, loglik, feats = run_demo(system, d, cfg, rule)
        lats.append(lat[0])
        cpus.append(lat[1])
        seq_all = np.column_stack([d.t, feats])
        for r in rows:
            k = r["k"]
            seq = seq_all[: k + 1]
            r["rescore"] = rescore(system, seq) if k + 1 >= system.library.phmms[
                prims[0]].thmm.n_states else prims[0]
            r["nearest"] = nearest_demo(train, d.t[: k + 1], d.xy[: k + 1])
            r["truth"] = d.primitive
            if r["fraction"] == 0.5:
                c0, t0 = time.thread_time(), time.perf_counter()
                rescore(system, seq)
                rescore_lat.append(time.perf_counter() - t0)
                rescore_cpu.append(time.thread_time() - c0)
            records.append(r)
        rems += rem
        if scen is not None:
            tempered = rule.tempered(loglik, system.library.phmms[prims[0]].thmm.dt_)
            for j, named in enumerate(prims):
                alarm = rule.first_alarm(d.t, tempered[:, j])
                frac = None if alarm is None else alarm / d.t[-1]
                part = 1.0 if named == d.primitive else parting_fraction(
                    d.primitive, named, d.env, scen)
                pairs.append({"performed": d.primitive, "named": named, "match":
                              named == d.primitive, "parting": part, "detected_at": frac})
        if (i + 1) % 10 == 0:
            print(f"{i + 1}/{len(test)} demos", flush=True)
    rec_df = pd.DataFrame(records)
    # Per demo and fraction (what each method answered), beside the table.
    rec_df.to_csv(str(cfg.out).removesuffix(".csv") + "_records.csv", index=False)
    out = []
    for f, g in rec_df.groupby("fraction"):
        for m in ("online", "rescore", "nearest"):
            out.append({"method": m, "metric": "accuracy", "fraction": f,
                        "value": float((g[m] == g["truth"]).mean())})
        out.append({"method": "online", "metric": "phase_error", "fraction": f,
                    "value": float(g["phase_err"].mean())})
        out.append({"method": "online", "metric": "elapsed_error", "fraction": f,
                    "value": float(g["elapsed_err"].mean())})
    if rems:
        rem_df = pd.DataFrame(rems)
        for f, g in rem_df.groupby("fraction"):
            for m in ("remainder_err_pct", "remainder_end_err_m", "said_remainder_err_pct",
                      "said_remainder_end_err_m"):
                out.append({"method": "online", "metric": m, "fraction": f,
                            "value": float(g[m].mean())})
                out.append({"method": "online", "metric": m + "_p90", "fraction": f,
                            "value": float(g[m].quantile(0.9))})
    # Wall-clock latency, and CPU time of the thread (the same work without the time the
    # process waits for a core: the machine may be shared).
    all_lat, all_cpu = np.concatenate(lats), np.concatenate(cpus)
    rl, rc = np.asarray(rescore_lat), np.asarray(rescore_cpu)
    for method, frac, series in (("online", np.nan, (all_lat, all_cpu)),
                                 ("rescore", 0.5, (rl, rc))):
        for clock, v in zip(("", "cpu_"), series, strict=True):
            for name, x in (("median", np.median(v)), ("p95", np.percentile(v, 95)),
                            ("mean", v.mean())):
                out.append({"method": method, "metric": f"{clock}latency_{name}_ms",
                            "fraction": frac, "value": 1e3 * x})
    out.append({"method": "online", "metric": "speedup_vs_rescore_at_50", "fraction": 0.5,
                "value": float(rl.mean() / all_lat.mean())})
    out.append({"method": "online", "metric": "cpu_speedup_vs_rescore_at_50", "fraction": 0.5,
                "value": float(rc.mean() / all_cpu.mean())})
    if pairs:
        pr = pd.DataFrame(pairs)
        mis = pr[~pr.match]
        early = mis[mis.parting < 0.5]
        late = mis[mis.parting >= 0.5]
        det = early.detected_at.notna() & (early.detected_at < 0.6)
        out += [
            {"method": "online", "metric": "disagree_early_before_60pct", "fraction": 0.6,
             "value": float(det.mean())},
            {"method": "online", "metric": "disagree_early_median_at", "fraction": np.nan,
             "value": float(early.detected_at.median())},
            {"method": "online", "metric": "disagree_late_before_end", "fraction": 1.0,
             "value": float(late.detected_at.notna().mean())},
            {"method": "online", "metric": "disagree_late_median_at", "fraction": np.nan,
             "value": float(late.detected_at.median())},
            {"method": "online", "metric": "false_alarm_rate", "fraction": np.nan,
             "value": float(pr[pr.match].detected_at.notna().mean())},
            {"method": "online", "metric": "n_early_pairs", "fraction": np.nan,
             "value": float(len(early))},
            {"method": "online", "metric": "n_late_pairs", "fraction": np.nan,
             "value": float(len(late))},
        ]
        alarms = pr[pr.match & pr.detected_at.notna()]
        if len(alarms):
            print("false alarms (matching pairs flagged, at fraction):\n" +
                  alarms[["performed", "detected_at"]].round(3).to_string(index=False))
        late_missed = late[late.detected_at.isna()].groupby(["performed", "named"]).size()
        if len(late_missed):
            print("late pairs never detected:\n" + late_missed.to_string())
        missed = early[~det].groupby(["performed", "named"]).size()
        if len(missed):
            print("early pairs detected late or never:\n" + missed.to_string())
    table = pd.DataFrame(out)
    table.insert(0, "data", cfg.data if scen is None else
                 f"navigation rate={scen.rate:g} noise={scen.noise:g} box_y={scen.box_y:g}")
    tmp = f"{cfg.out}.tmp"
    table.to_csv(tmp, index=False)
    import os

    os.replace(tmp, cfg.out)
    acc = table[table.metric == "accuracy"].pivot(index="fraction", columns="method",
                                                   values="value")
    print(acc.round(3).to_string())
    print(table[table.metric != "accuracy"].to_string(index=False))
    miss = rec_df[(rec_df.fraction == 1.0) & (rec_df.online != rec_df.truth)]
    if len(miss):
        print("misses at 100 %:\n" + miss[["truth", "online"]].to_string(index=False))


if __name__ == "__main__":
    main()
