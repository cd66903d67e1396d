"""model=generalized on every ``features`` option (issue 21): own-demo errors per dataset.

    python benchmarks/features_matrix.py [--out features_matrix.csv] [--n 8] [--states 6]

For each (data, features) it trains ``model=generalized`` (no evaluation), generates each
training demo's sentence in its environment, and reports the mean RMS position error along
the phase over the demo's path length, the mean |duration error| over the demo's duration,
and describe's primitive accuracy on the demos. Refused combinations print their one-line
reason. Prints the table and writes it as CSV.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
import warnings

import numpy as np
import pandas as pd

FEATURES = ("heading", "curvature", "angular_rate", "direction3d", "position")


def resample(p, n=200):
    s = np.linspace(0, 1, n)
    u = np.linspace(0, 1, len(p))
    return np.stack([np.interp(s, u, p[:, i]) for i in range(p.shape[1])], 1)


def measure(system, demos):
    from phmm_pyro.ops.kinematics import path_length

    cols = ["x", "y", "z"][:demos.dim]
    pos, dur, ok = [], [], 0
    for d in demos:
        res = system.generate(d.sentence, d.env)
        g = res.trajectory[cols].to_numpy()
        pos.append(np.sqrt(np.mean(np.sum((resample(g) - resample(d.pos)) ** 2, 1)))
                   / path_length(d.pos))
        T = d.t[-1] - d.t[0]
        dur.append(abs(res.duration - T) / T)
        frame = pd.DataFrame({"t": d.t, **{c: d.pos[:, i] for i, c in enumerate(cols)}})
        ok += system.describe(frame, env=dict(d.env)).primitive == d.primitive
    return float(np.mean(pos)), float(np.mean(dur)), ok / len(demos)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="features_matrix.csv")
    ap.add_argument("--n", type=int, default=8, help="demos per primitive (navigation, reach3d)")
    ap.add_argument("--states", type=int, default=6)
    ap.add_argument("--data", nargs="+", default=["navigation", "reach3d", "lasa"])
    args = ap.parse_args(argv)
    from hydra.utils import instantiate

    from phmm_pyro.cli import compose_config
    from phmm_pyro.cli.train import train

    rows = []
    for data in args.data:
        extra = ["+data.shapes=[Angle,CShape,Sshape,GShape]"] if data == "lasa" else \
            [f"data.n_per_primitive={args.n}"]
        for feat in FEATURES:
            cfg = compose_config("train", ["model=generalized", f"data={data}",
                                           f"features={feat}", "evaluate=false",
                                           f"n_states={args.states}", *extra])
            t0 = time.perf_counter()
            try:
                with warnings.catch_warnings(), tempfile.TemporaryDirectory() as tmp:
                    warnings.simplefilter("ignore")
                    system = train(cfg, out_dir=tmp)["system"]
            except SystemExit:
                rows.append(dict(data=data, features=feat, status="refused"))
                continue
            fit_s = time.perf_counter() - t0
            pos, dur, acc = measure(system, instantiate(cfg.data).load())
            rows.append(dict(data=data, features=feat, status="ok", position_error=pos,
                             duration_error=dur, describe_accuracy=acc, fit_s=fit_s))
            print(rows[-1], file=sys.stderr, flush=True)
    table = pd.DataFrame(rows)
    print(table.to_string(index=False, float_format=lambda v: f"{v:.4f}"))
    table.to_csv(args.out, index=False)


if __name__ == "__main__":
    main()
