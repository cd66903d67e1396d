"""Latency of sentence + environment -> trajectory, before and after, in one run.

    python benchmarks/bench_generate.py out=generate.csv [n_queries=1000] [model_path=PATH]
        [baseline=/path/to/other/checkout] [baseline_model_path=PATH]

Trains the default system (model=generalized on the navigation data) unless ``model_path``
names a saved one, then times ``n_queries`` random queries (sentence from the training
sentences with an occasional unknown word, box size uniform in [0.8, 5]) one at a time and
in batches (``generate_batch``). With ``baseline`` the same queries are timed, in the same
run, by the library of another checkout (e.g. the code before a change) in a subprocess
(on ``baseline_model_path``, or a model it trains itself: model files need not be readable
across versions). One row per (code, mode): median and p95 latency per query in ms, wall
clock and CPU time of this process (CPU time is steadier on a shared machine).

Then a per-stage profile of single queries (CPU ms, median over the queries), each stage
called as ``generate`` calls it: the language model's recognition, the rest of the query's
preparation (environment check, theta, ambiguity, clamping), the PHMM's parameters, the
tHMM's GMR over time (on NumPy views of the parameters where the code takes them, as its
``generate`` does), the decoding to task space and its columns (the library's
``generate`` less the two before), the result (kinematic columns, bounds, obstacles) and
the trajectory DataFrame (built on access; included in the result before the change). A
loaded model's obstacles are those of the scenario it was trained on (as ``phmm-generate``
does). The stage table is written beside ``out`` as ``*_stages.csv``. With the same model
file for both codes, the trajectories of the first 20 queries are compared.
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import torch
from omegaconf import OmegaConf

DEFAULTS = {"out": "generate.csv", "n_queries": 1000, "model_path": None, "batch_size": 100,
            "seed": 0, "baseline": None, "baseline_model_path": None, "worker": False}


def measure(cfg) -> tuple[list[dict], dict, list]:
    """Time the queries with whatever ``phmm_pyro`` is importable: rows without labels, the
    stage profile, and the trajectories of the first 20 queries (to compare codes)."""
    from phmm_pyro import MotionLanguageSystem

    warnings.simplefilter("ignore")
    torch.set_num_threads(1)
    if cfg.model_path:
        from phmm_pyro.scenarios import scenario_from_config

        system = MotionLanguageSystem.load(cfg.model_path)
        scenario = scenario_from_config(system.config)
        system.obstacles = None if scenario is None else scenario.obstacles
        sentences = sorted({s for v in system.training_sentences.values() for s in v})
    else:
        from phmm_pyro.data import make_navigation_dataset
        from phmm_pyro.scenarios import NavigationScenario

        data = make_navigation_dataset(seed=0)
        system = MotionLanguageSystem.fit(data)
        system.obstacles = NavigationScenario().obstacles
        sentences = sorted(set(data.sentences))
    rng = np.random.default_rng(int(cfg.seed))
    queries = []
    for _ in range(int(cfg.n_queries)):
        s = sentences[rng.integers(len(sentences))]
        if rng.random() < 0.1:
            s = "please " + s
        queries.append((s, {"box_size": float(rng.uniform(0.8, 5.0))}))
    for q in queries[:20]:
        system.generate(*q)  # warm-up
    wall, cpu = [], []
    for q in queries:
        t0, c0 = time.perf_counter(), time.process_time()
        system.generate(*q)
        wall.append(1e3 * (time.perf_counter() - t0))
        cpu.append(1e3 * (time.process_time() - c0))
    bwall, bcpu = [], []
    bs = int(cfg.batch_size)
    for i in range(0, len(queries), bs):
        chunk = queries[i:i + bs]
        t0, c0 = time.perf_counter(), time.process_time()
        system.generate_batch(chunk)
        bwall += [1e3 * (time.perf_counter() - t0) / len(chunk)] * len(chunk)
        bcpu += [1e3 * (time.process_time() - c0) / len(chunk)] * len(chunk)
    rows = []
    for mode, w, c in (("single", wall, cpu), (f"batched ({bs} per call)", bwall, bcpu)):
        rows.append({"mode": mode, "n_queries": len(w), "median_ms": float(np.median(w)),
                     "p95_ms": float(np.percentile(w, 95)),
                     "median_cpu_ms": float(np.median(c))})
    sample = [system.generate(*q).trajectory.to_numpy().tolist() for q in queries[:20]]
    return rows, stage_profile(system, queries), sample


def gmr_over_time(thmm, params):
    """The tHMM's GMR over time as the library's generate calls it: on NumPy views of the
    parameters where the tHMM takes them (after issue 18's NumPy path), else the tensors."""
    try:
        return thmm.generate(params=type(params)(*(a.numpy()[0] for a in params)))
    except (AttributeError, TypeError):  # the code before: tensors only
        return thmm.generate(params=params.index(0))


def stage_profile(system, queries) -> dict:
    """CPU ms per stage of single-query generation: medians over ``queries``; the rows in
    parentheses are differences of those medians (a stage timed with what it calls)."""
    clock = time.process_time
    lib = system.library
    keys = ("recognize (language model)", "prepare (all, with recognize)",
            "parameters (PHMM)", "GMR over time (tHMM)",
            "library generate (parameters, GMR, decode, columns)",
            "result (policy, kinematics, obstacles)", "trajectory DataFrame (on access)")
    times = {k: [] for k in keys}
    for sentence, env in queries:
        c0 = clock()
        system.language_model.recognize(sentence)
        c1 = clock()
        q = system._prepare(sentence, env, None, None)
        c2 = clock()
        prim = q["primitive"] if isinstance(q, dict) else q.primitive
        theta = q["theta"] if isinstance(q, dict) else q.theta
        phmm = lib.phmms[prim]
        par = phmm.parameters(theta[None])
        c3 = clock()
        gmr_over_time(phmm.thmm, par.params)
        c4 = clock()
        motion = lib.generate(prim, theta)
        c5 = clock()
        res = system._result(q, motion, None)
        c6 = clock()
        res.trajectory  # noqa: B018 (built on access after the change, in result before)
        c7 = clock()
        for k, a, b in zip(keys, (c0, c1, c2, c3, c4, c5, c6), (c1, c2, c3, c4, c5, c6, c7),
                           strict=True):
            times[k].append(1e3 * (b - a))
    out = {k: float(np.median(v)) for k, v in times.items()}
    lib_ms = out["library generate (parameters, GMR, decode, columns)"]
    out["(prepare less recognize)"] = (out["prepare (all, with recognize)"]
                                       - out["recognize (language model)"])
    out["(decode and columns: library less parameters and GMR)"] = (
        lib_ms - out["parameters (PHMM)"] - out["GMR over time (tHMM)"])
    out["(total: prepare + library + result + DataFrame)"] = (
        out["prepare (all, with recognize)"] + lib_ms
        + out["result (policy, kinematics, obstacles)"]
        + out["trajectory DataFrame (on access)"])
    return out


def main():
    cfg = OmegaConf.merge(OmegaConf.create(DEFAULTS), OmegaConf.from_cli())
    if cfg.worker:  # the baseline's side: print the rows as JSON
        print(json.dumps(measure(cfg)))
        return
    import phmm_pyro

    here = Path(phmm_pyro.__file__).resolve().parents[1]
    rows, stages = [], {}
    if cfg.baseline:
        env = {**os.environ, "PYTHONPATH": str(Path(cfg.baseline).resolve()),
               "OMP_NUM_THREADS": "1"}
        args = [f"n_queries={cfg.n_queries}", f"batch_size={cfg.batch_size}",
                f"seed={cfg.seed}", "worker=true"]
        if cfg.baseline_model_path:
            args.append(f"model_path={cfg.baseline_model_path}")
        proc = subprocess.run([sys.executable, __file__, *args], env=env, capture_output=True,
                              text=True, timeout=3600)
        if proc.returncode != 0:
            raise SystemExit(f"error: the baseline run failed: {proc.stderr.strip()[-500:]}")
        before, stages[f"before ({cfg.baseline})"], sample_before = json.loads(
            proc.stdout.strip().splitlines()[-1])
        rows += [{"code": f"before ({cfg.baseline})", **r} for r in before]
    after, stages[f"after ({here})"], sample = measure(cfg)
    rows += [{"code": f"after ({here})", **r} for r in after]
    same_model = cfg.model_path and cfg.model_path == cfg.baseline_model_path
    if cfg.baseline and same_model:  # the same model file: the motions should not move
        diff = [np.inf if np.shape(a) != np.shape(b) else float(np.abs(np.subtract(a, b)).max())
                for a, b in zip(sample_before, sample, strict=True)]
        print(f"same model file, first {len(diff)} queries: max |after - before| = "
              f"{max(diff):.3g} ({'identical' if max(diff) == 0 else 'differ'})")
    machine = (f"{platform.system()} {platform.machine()}, {os.cpu_count()} cores, torch "
               f"{torch.__version__}, load {os.getloadavg()[0]:.1f}")
    table = pd.DataFrame(rows).assign(machine=machine)
    table.to_csv(cfg.out, index=False)
    print(table.drop(columns="machine").round(3).to_string(index=False))
    profile = pd.DataFrame(stages).rename_axis("stage (median CPU ms, single query)")
    out_stages = Path(cfg.out).with_name(Path(cfg.out).stem + "_stages.csv")
    profile.assign(machine=machine).to_csv(out_stages)
    print(profile.round(3).to_string())
    print(f"machine: {machine}\nwrote {cfg.out} and {out_stages}")


if __name__ == "__main__":
    main()
