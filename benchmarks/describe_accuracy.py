"""describe on held-out demonstrations: primitive and adverb accuracy (issue 21).

    python benchmarks/describe_accuracy.py [scenario=default|perturbed] [seeds=[0]]
        [test_seed=11] [n_test=9] [reference=demo|task] [features=heading]
        [model=generalized|per_primitive] [env=known|unknown] [out=describe.csv]

Trains the model (``generalized``: the default ``model=generalized`` settings, effects +
gmm_groups shared + anchor + pooled speed; ``per_primitive``: the per-primitive GMM of the
older default) on the scenario's demos of ``seed`` and describes ``n_test`` demonstrations
per primitive of another seed (``test_seed``), with the box size known (``env=known``) or
estimated (``env=unknown``, a grid over 0.5-3.5). Prints the accuracy and, for every miss,
the primitive, the true and the said adverb; writes one row per described demo.
"""

from __future__ import annotations

import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
from omegaconf import OmegaConf

from phmm_pyro.data import make_navigation_dataset
from phmm_pyro.language import tokenize
from phmm_pyro.models import ConvergenceWarning
from phmm_pyro.system import MotionLanguageSystem

sys.path.insert(0, str(Path(__file__).parent))  # noqa: E402  (the sibling benchmark)
from phmm_experiment import SCENARIOS  # noqa: E402

DEFAULTS = {"scenario": "default", "seeds": [0], "test_seed": 11, "n_test": 9,
            "reference": "demo", "features": "heading", "model": "generalized",
            "env": "known", "out": None}
MODELS = {
    "generalized": dict(dependency="gmm_groups", sharing="shared",
                        phmm_kwargs={"parametrisation": "effects", "anchor": True,
                                     "speed": "pooled"}),
    "per_primitive": dict(dependency="gmm", sharing="per_primitive"),
}


def adverb_of(sentence):
    found = [w for w in tokenize(sentence) if w in ("fast", "slow")]
    return found[0] if found else "none"


def run(cfg, seed):
    scen = SCENARIOS[cfg.scenario]
    data = make_navigation_dataset(seed=seed, cfg=scen)
    test = make_navigation_dataset(seed=int(cfg.test_seed), n_per_primitive=int(cfg.n_test),
                                   cfg=scen)
    kw = dict(MODELS[cfg.model])
    enc = {"reference": cfg.reference} if cfg.reference != "demo" else {}
    from phmm_pyro.invariants import InvariantEncoder, PositionEncoder
    encoder = (PositionEncoder() if cfg.features == "position"
               else InvariantEncoder(features=cfg.features, **enc))
    if cfg.model == "generalized":  # what phmm-train passes: the encoder's kinds
        kw["phmm_kwargs"] = {**kw["phmm_kwargs"], "kinds": list(encoder.kinds(2))}
        if "speed" not in encoder.kinds(2):
            kw["phmm_kwargs"]["speed"] = "dependency"
    t0 = time.perf_counter()
    system = MotionLanguageSystem.fit(data, features=encoder, **kw)
    fit_s = time.perf_counter() - t0
    rows = []
    grid = np.arange(0.5, 3.51, 0.25)
    for d in test:
        env = dict(d.env) if cfg.env == "known" else {}
        unknown = None if cfg.env == "known" else {"box_size": grid}
        r = system.describe((d.t, d.xy), env=env, unknown=unknown)
        rows.append({"scenario": cfg.scenario, "seed": seed, "model": cfg.model,
                     "reference": cfg.reference, "features": cfg.features, "env": cfg.env,
                     "demo": d.demo_id, "primitive": d.primitive, "said": r.sentence,
                     "primitive_ok": r.primitive == d.primitive,
                     "adverb": adverb_of(d.sentence), "said_adverb": adverb_of(r.sentence),
                     "box_size": d.env["box_size"], "box_hat": r.env["box_size"],
                     "duration": d.duration})
    out = pd.DataFrame(rows)
    out["adverb_ok"] = out.adverb == out.said_adverb
    print(f"{cfg.scenario} seed={seed} {cfg.model} reference={cfg.reference} "
          f"features={cfg.features} env={cfg.env}: primitive {out.primitive_ok.mean():.1%}, "
          f"adverb {out.adverb_ok.mean():.1%} of {len(out)} [fit {fit_s:.0f} s]", flush=True)
    miss = out[~out.adverb_ok | ~out.primitive_ok]
    if len(miss):
        print(miss[["primitive", "adverb", "said_adverb", "box_size", "said",
                    "duration"]].to_string(index=False))
    return out


def main():
    cfg = OmegaConf.merge(OmegaConf.create(DEFAULTS), OmegaConf.from_cli())
    if cfg.scenario not in SCENARIOS:
        raise SystemExit(f"error: scenario must be one of {list(SCENARIOS)}")
    warnings.simplefilter("ignore", ConvergenceWarning)
    table = pd.concat([run(cfg, int(s)) for s in cfg.seeds], ignore_index=True)
    print(f"all: primitive {table.primitive_ok.mean():.1%}, adverb {table.adverb_ok.mean():.1%}"
          f" of {len(table)}")
    if cfg.out:
        table.to_csv(cfg.out, index=False)


if __name__ == "__main__":
    main()
