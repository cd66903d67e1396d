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


def measure(cfg) -> list[dict]:
    """Time the queries with whatever ``phmm_pyro`` is importable; rows without labels."""
    from phmm_pyro import MotionLanguageSystem

    warnings.simplefilter("ignore")
    torch.set_num_threads(1)
    if cfg.model_path:
        system = MotionLanguageSystem.load(cfg.model_path)
        sentences = sorted({s for v in system.training_sentences.values() for s in v})
    else:
        from phmm_pyro.data import make_navigation_dataset

        data = make_navigation_dataset(seed=0)
        system = MotionLanguageSystem.fit(data)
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
    return rows


def main():
    cfg = OmegaConf.merge(OmegaConf.create(DEFAULTS), OmegaConf.from_cli())
    if cfg.worker:  # the baseline's side: print the rows as JSON
        print(json.dumps(measure(cfg)))
        return
    import phmm_pyro

    here = Path(phmm_pyro.__file__).resolve().parents[1]
    rows = []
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
        rows += [{"code": f"before ({cfg.baseline})", **r}
                 for r in json.loads(proc.stdout.strip().splitlines()[-1])]
    rows += [{"code": f"after ({here})", **r} for r in measure(cfg)]
    machine = (f"{platform.system()} {platform.machine()}, {os.cpu_count()} cores, torch "
               f"{torch.__version__}, load {os.getloadavg()[0]:.1f}")
    table = pd.DataFrame(rows).assign(machine=machine)
    table.to_csv(cfg.out, index=False)
    print(table.drop(columns="machine").round(3).to_string(index=False))
    print(f"machine: {machine}\nwrote {cfg.out}")


if __name__ == "__main__":
    main()
