"""``features=direction3d`` on reach3d datasets of other seeds, rates and noise: the default
model (``model=generalized``) generates each training demo from its own sentence and
environment; the error is the RMS position error along the phase, % of the demo's path
length (``tests/test_features_matrix.py``'s ``_own_demo_error``), per primitive, with the
encoder's ``branch_distance`` as configured and with it off (0: the encoding before it).

    python benchmarks/direction3d_check.py out=d3.csv [n_per_primitive=12]
        [datasets=[0:50:0.001,5:100:0.002,7:30:0.0005,3:50:0.003]]   # seed:rate:noise
        [branch=[0.02,0]] [features=direction3d]

Also reports the encoding's round trip (worst max error, % of path length) and how many
demos' mid-demo heading is more than pi from their primitive's median (a whole turn off).
"""

from __future__ import annotations

import sys
import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parent))


def _args(argv):
    out = {"out": None, "n_per_primitive": "12", "features": "direction3d",
           "datasets": "[0:50:0.001,5:100:0.002,7:30:0.0005,3:50:0.003]", "branch": "[0.02,0]"}
    for a in argv:
        k, _, v = a.partition("=")
        out[k] = v
    return out


def _list(v):
    return [x for x in v.strip("[]").split(",") if x]


def own_errors(system, demos):
    """Per demo: (primitive, RMS position error along the phase / path length)."""
    from phmm_pyro.ops.kinematics import path_length

    cols = ["x", "y", "z"][:demos.dim]
    s = np.linspace(0, 1, 200)
    out = []
    for d in demos:
        g = system.generate(d.sentence, d.env).trajectory[cols].to_numpy()
        gi = np.stack([np.interp(s, np.linspace(0, 1, len(g)), g[:, i])
                       for i in range(demos.dim)], 1)
        di = np.stack([np.interp(s, np.linspace(0, 1, len(d.pos)), d.pos[:, i])
                       for i in range(demos.dim)], 1)
        out.append((d.primitive, float(np.sqrt(np.mean(np.sum((gi - di) ** 2, 1)))
                                       / path_length(d.pos))))
    return out


def encoding_stats(enc, demos):
    worst, off, mids = 0.0, 0, {}
    for d in demos:
        z = enc.encode(d.t, d.pos)
        back = enc.decode_values(z.t, z.values, z.start)
        length = np.linalg.norm(np.diff(d.pos, axis=0), axis=1).sum()
        worst = max(worst, np.linalg.norm(back - d.pos, axis=1).max() / length)
        mids.setdefault(d.primitive, []).append(z.values[len(d.t) // 2, 1])
    for v in mids.values():
        off += int((np.abs(np.asarray(v) - np.median(v)) > np.pi).sum())
    return 100 * worst, off


def main(argv):
    from default_model import default_settings

    from phmm_pyro import MotionLanguageSystem
    from phmm_pyro.scenarios.reach3d import make_reach_dataset

    args = _args(argv)
    rows = []
    for spec in _list(args["datasets"]):
        seed, rate, noise = spec.split(":")
        data = make_reach_dataset(seed=int(seed), n_per_primitive=int(args["n_per_primitive"]),
                                  rate=float(rate), noise=float(noise))
        settings = default_settings([f"features={args['features']}", f"seed={seed}"], dim=3)
        for branch in _list(args["branch"]):
            kw = dict(settings, features=replace(settings["features"],
                                                 branch_distance=float(branch)))
            rt, off = encoding_stats(kw["features"], data)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                system = MotionLanguageSystem.fit(data, **kw)
            errs = pd.DataFrame(own_errors(system, data), columns=["primitive", "err"])
            row = {"seed": int(seed), "rate": float(rate), "noise": float(noise),
                   "branch_distance": float(branch), "round_trip_pct": rt,
                   "demos_turn_off": off, "own_error_pct": 100 * errs["err"].mean()}
            for p, g in errs.groupby("primitive"):
                row[p] = 100 * g["err"].mean()
            rows.append(row)
            print({k: round(float(v), 4) if isinstance(v, float) else v
                   for k, v in row.items()}, flush=True)
    table = pd.DataFrame(rows)
    if args["out"]:
        table.to_csv(args["out"], index=False)
    print(table.round(2).to_string(index=False))


if __name__ == "__main__":
    main(sys.argv[1:])
