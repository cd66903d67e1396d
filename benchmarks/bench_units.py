"""Scale invariance: the default model trained on the navigation demonstrations in other units.

    python benchmarks/bench_units.py out=units.csv [scales=[1e-6,1e-3,1,1e3,1e6]]
        [time_too=false] [n_per_primitive=25]

For every factor s, the navigation demonstrations (seed 0) with positions x s (and, with
``time_too=true``, times x s as well) train ``phmm-train``'s default model
(:mod:`default_model`, the scene's obstacles scaled alike); every query of :data:`QUERIES`
is generated and its positions, times and speeds divided back by the scale. One row per s:
the units the system read off the data, the largest relative difference to the motions of
the s = 1 model over every query and column (``max_rel_error``; issue 20 asks for < 1e-6),
whether every query chose the same primitive, and the fit seconds.
"""

from __future__ import annotations

import time
import warnings

import numpy as np
import pandas as pd
from default_model import default_settings
from omegaconf import OmegaConf

from phmm_pyro.data import Demonstration, DemonstrationSet, make_navigation_dataset
from phmm_pyro.data.navigation import box_obstacles
from phmm_pyro.evaluation import markdown_table
from phmm_pyro.system import MotionLanguageSystem

DEFAULTS = {"out": "units.csv", "scales": [1e-6, 1e-3, 1.0, 1e3, 1e6], "time_too": False,
            "n_per_primitive": 25}
QUERIES = [("go straight", 2.0), ("turn left fast", 1.0), ("turn right slow", 3.0),
           ("go behind the box left slow", 3.0), ("go behind the box right", 1.5),
           ("go to the right of the box", 2.5), ("go to the left of the box fast", 1.0)]


def motions(scale: float, time_too: bool, n_per_primitive: int):
    """(system, fit seconds, [(primitive, positions, t, speed)] in the s = 1 units)."""
    T = scale if time_too else 1.0
    data = make_navigation_dataset(seed=0, n_per_primitive=n_per_primitive)
    data = DemonstrationSet([Demonstration(d.demo_id, d.sentence, d.primitive, d.t * T,
                                           d.pos * scale, d.env) for d in data])

    def obstacles(env):
        return [tuple(v * scale for v in b) for b in box_obstacles(env)]

    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        system = MotionLanguageSystem.fit(data, obstacles=obstacles, **default_settings())
    seconds = time.perf_counter() - t0
    out = []
    for query, box in QUERIES:
        r = system.generate(query, {"box_size": box})
        out.append((r.primitive, r.positions / scale, r.columns["t"] / T,
                    r.columns["speed"] * T / scale))
    return system, seconds, out


def rel(a, b) -> float:
    if np.shape(a) != np.shape(b):
        return float("inf")
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300))


def scale_table(scales, time_too: bool = False, n_per_primitive: int = 25) -> pd.DataFrame:
    _, _, ref = motions(1.0, time_too, n_per_primitive)
    rows = []
    for s in scales:
        system, seconds, got = motions(float(s), time_too, n_per_primitive)
        err = max(max(rel(g[i], r[i]) for i in (1, 2, 3)) for g, r in zip(got, ref, strict=True))
        rows.append({"scale": float(s), "time_too": bool(time_too),
                     "units_length": system.units.length, "units_time": system.units.time,
                     "max_rel_error": err,
                     "same_primitives": all(g[0] == r[0] for g, r in zip(got, ref, strict=True)),
                     "fit_s": round(seconds, 1)})
        print(rows[-1], flush=True)
    return pd.DataFrame(rows)


def main():
    cfg = OmegaConf.merge(OmegaConf.create(DEFAULTS), OmegaConf.from_cli())
    table = scale_table(list(cfg.scales), bool(cfg.time_too), int(cfg.n_per_primitive))
    table.to_csv(cfg.out, index=False)
    shown = table.assign(max_rel_error=table["max_rel_error"].map("{:.1e}".format),
                         units_length=table["units_length"].map("{:g}".format),
                         units_time=table["units_time"].map("{:g}".format),
                         scale=table["scale"].map("{:g}".format))
    print(markdown_table(shown))


if __name__ == "__main__":
    main()
