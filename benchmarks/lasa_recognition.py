"""LASA recognition: one tHMM per shape, leave-one-demo-out, classify by likelihood.

    python benchmarks/lasa_recognition.py out=lasa_recognition.csv [subsample=5] [n_states=8]

For each of the 7 folds, the tHMMs of all 30 shapes are fitted in one batched EM on the
other 6 demos (raw positions in cm, phase time axis); each held-out demo is assigned to the
shape whose model scores it highest. One row per shape: correct / 7, and the confusions.
"""

from __future__ import annotations

import warnings

import numpy as np
import pandas as pd
from omegaconf import OmegaConf

from phmm_pyro.data import load_lasa
from phmm_pyro.models import ConvergenceWarning, fit_thmms

DEFAULTS = {"out": "lasa_recognition.csv", "subsample": 5, "n_states": 8, "max_iter": 30}


def main():
    cfg = OmegaConf.merge(OmegaConf.create(DEFAULTS), OmegaConf.from_cli())
    warnings.simplefilter("ignore", ConvergenceWarning)
    data = load_lasa(subsample=int(cfg.subsample))
    seqs = {s: [np.column_stack([d.t, d.xy * 100]) for d in data.by_primitive(s)]
            for s in data.primitives}
    rows = {s: {"shape": s, "correct": 0, "confused_with": []} for s in seqs}
    for k in range(7):
        train = {s: [x for i, x in enumerate(v) if i != k] for s, v in seqs.items()}
        models = fit_thmms(train, n_states=int(cfg.n_states), time_axis="phase",
                           max_iter=int(cfg.max_iter))
        for s, v in seqs.items():
            scores = {n: m.score(v[k]) for n, m in models.items()}
            best = max(scores, key=scores.get)
            if best == s:
                rows[s]["correct"] += 1
            else:
                rows[s]["confused_with"].append(best)
        print(f"fold {k + 1}/7 done", flush=True)
    table = pd.DataFrame([{**r, "accuracy": r["correct"] / 7,
                           "confused_with": ", ".join(r["confused_with"])}
                          for r in rows.values()])
    table.to_csv(cfg.out, index=False)
    print(table.to_string(index=False))
    print(f"overall: {table.correct.sum()}/{7 * len(table)} = "
          f"{table.correct.sum() / (7 * len(table)):.1%}")


if __name__ == "__main__":
    main()
