"""Latency of ``ParametricHMM.parameters`` for one query (theta -> valid tHMM parameters),
before and after, in one run.

    python benchmarks/bench_parameters.py out=parameters.csv [n_queries=300] [rounds=3]
        [baseline=/path/to/other/checkout]

Fits ``model=generalized``'s PHMMs (effects, gmm_groups, shared, pooled speed, anchor) on
the navigation data (seed 0), then times ``n_queries`` random single queries (sentence from
the training sentences, box size uniform in [0.8, 5]) one at a time, ``rounds`` times,
alternating with the ``baseline`` checkout (a subprocess with that checkout on the path)
so both see the same load. One row per (code, round): median and p95 wall and CPU ms.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import torch
from omegaconf import OmegaConf

DEFAULTS = {"out": "parameters.csv", "n_queries": 300, "rounds": 3, "seed": 0,
            "baseline": None, "worker": False}


def _library():
    from phmm_pyro.data import make_navigation_dataset
    from phmm_pyro.library import fit_library

    data = make_navigation_dataset(seed=0)
    lib = fit_library(data, dependency="gmm_groups", sharing="shared",
                      phmm_kwargs={"parametrisation": "effects", "anchor": True,
                                   "speed": "pooled"})
    return data, lib


def measure(cfg, rounds: int) -> list[dict]:
    """Time the queries with whatever ``phmm_pyro`` is importable."""
    warnings.simplefilter("ignore")
    torch.set_num_threads(1)
    data, lib = _library()
    rng = np.random.default_rng(int(cfg.seed))
    sentences = sorted(set(data.sentences))
    primitive = {d.sentence: d.primitive for d in data}
    queries = []
    for _ in range(int(cfg.n_queries)):
        s = sentences[rng.integers(len(sentences))]
        queries.append((primitive[s], lib.theta(s, {"box_size": float(rng.uniform(0.8, 5))})[0]))
    for p, th in queries[:30]:
        lib.phmms[p].parameters(th)  # warm-up
    rows = []
    for _ in range(rounds):
        wall, cpu = [], []
        for p, th in queries:
            t0, c0 = time.perf_counter(), time.process_time()
            lib.phmms[p].parameters(th)
            wall.append(1e3 * (time.perf_counter() - t0))
            cpu.append(1e3 * (time.process_time() - c0))
        rows.append({"median_ms": float(np.median(wall)), "p95_ms": float(np.percentile(wall, 95)),
                     "median_cpu_ms": float(np.median(cpu))})
    return rows


def main():
    cfg = OmegaConf.merge(OmegaConf.create(DEFAULTS), OmegaConf.from_cli())
    if cfg.worker:
        print(json.dumps(measure(cfg, 1)))
        return
    import phmm_pyro

    here = Path(phmm_pyro.__file__).resolve().parents[1]
    rows = []
    for r in range(int(cfg.rounds)):
        if cfg.baseline:
            env = {**os.environ, "PYTHONPATH": str(Path(cfg.baseline).resolve()),
                   "OMP_NUM_THREADS": "1"}
            proc = subprocess.run([sys.executable, __file__, f"n_queries={cfg.n_queries}",
                                   f"seed={cfg.seed}", "worker=true"], env=env,
                                  capture_output=True, text=True, timeout=3600)
            if proc.returncode != 0:
                raise SystemExit(f"error: the baseline run failed: {proc.stderr[-500:]}")
            rows += [{"code": f"before ({cfg.baseline})", "round": r, **x}
                     for x in json.loads(proc.stdout.strip().splitlines()[-1])]
        rows += [{"code": f"after ({here})", "round": r, **x} for x in measure(cfg, 1)]
    table = pd.DataFrame(rows).assign(load=os.getloadavg()[0])
    table.to_csv(cfg.out, index=False)
    print(table.round(3).to_string(index=False))
    if cfg.baseline:
        med = table.groupby("code").median_cpu_ms.median()
        print(f"CPU median ratio after / before: {med.iloc[0] / med.iloc[1]:.2f}"
              if med.index[0].startswith("after") else
              f"CPU median ratio after / before: {med.iloc[1] / med.iloc[0]:.2f}")
    print(f"wrote {cfg.out}")


if __name__ == "__main__":
    main()
