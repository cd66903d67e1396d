"""Latency of sentence + environment -> trajectory.

    python benchmarks/bench_generate.py out=generate.csv [n_queries=1000] [model_path=PATH]

Trains the default system (model=generalized on the navigation data) unless ``model_path``
names a saved one, then times ``n_queries`` random queries (sentence from the training
sentences with an occasional unknown word, box size uniform in [0.8, 5]) one at a time and
in batches (``generate_batch``). One row per mode: median and p95 latency per query (ms).
"""

from __future__ import annotations

import os
import platform
import time
import warnings

import numpy as np
import pandas as pd
import torch
from omegaconf import OmegaConf

from phmm_pyro import MotionLanguageSystem
from phmm_pyro.data import make_navigation_dataset

DEFAULTS = {"out": "generate.csv", "n_queries": 1000, "model_path": None, "batch_size": 100,
            "seed": 0}


def main():
    cfg = OmegaConf.merge(OmegaConf.create(DEFAULTS), OmegaConf.from_cli())
    warnings.simplefilter("ignore")
    if cfg.model_path:
        system = MotionLanguageSystem.load(cfg.model_path)
        sentences = sorted({s for v in system.training_sentences.values() for s in v})
    else:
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
    single = []
    for q in queries:
        t0 = time.perf_counter()
        system.generate(*q)
        single.append(1e3 * (time.perf_counter() - t0))
    batched = []
    bs = int(cfg.batch_size)
    for i in range(0, len(queries), bs):
        chunk = queries[i:i + bs]
        t0 = time.perf_counter()
        system.generate_batch(chunk)
        batched += [1e3 * (time.perf_counter() - t0) / len(chunk)] * len(chunk)
    machine = (f"{platform.system()} {platform.machine()}, {os.cpu_count()} cores, torch "
               f"{torch.__version__}")
    rows = [{"mode": "single", "n_queries": len(single), "median_ms": np.median(single),
             "p95_ms": np.percentile(single, 95), "machine": machine},
            {"mode": f"batched ({bs} per call)", "n_queries": len(batched),
             "median_ms": np.median(batched), "p95_ms": np.percentile(batched, 95),
             "machine": machine}]
    table = pd.DataFrame(rows)
    table.to_csv(cfg.out, index=False)
    print(table.round(3).to_string(index=False))
    print(f"wrote {cfg.out}")


if __name__ == "__main__":
    main()
