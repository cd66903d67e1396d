"""The README's cross-validated tables (3-D, own data, LASA): write the user-style file, and
collect ``phmm-train -m ... evaluate=cv`` sweeps into one table (mean +- std over seeds).

    python benchmarks/cv_tables.py write=own.csv seed=0 [n_per_primitive=25]
    python benchmarks/cv_tables.py collect=[multirun/a,multirun/b] out=table.csv

``write``: a navigation-like CSV as a user would bring it, with two environment features:
the perturbed navigation scenario (``phmm_experiment.PERTURBED``: 30 Hz, other speed,
geometry, adverb factors and noise) plus ``env_mass`` (drawn independently of the adverb and
the box; a demo's time stretched by ``0.7 + 0.3 mass``, as ``tests/conftest.py``'s
``with_mass``).

``collect``: every ``metrics.json`` under the given sweep directories; one row per
configuration (``data``, ``features``, ``parametrisation``, ``dependency``, ``sharing``),
each cross-validated metric as mean +- std over the runs (seeds, or files of other seeds),
``n`` the number of runs. Prints a markdown table and writes ``out`` (CSV).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd

KEYS = ["data", "features", "parametrisation", "dependency", "sharing"]
CV = [("position_error_pct", "position %", 2), ("duration_error_pct", "duration %", 2),
      ("endpoint_error", "endpoint", 3), ("log_likelihood_per_sample", "log-lik/sample", 2),
      ("log_likelihood_per_sample_median", "(median)", 2),
      ("sentence_recognition_pct", "sentence %", 1), ("motion_recognition_pct", "motion %", 1)]


def _args(argv):
    out = {}
    for a in argv:
        k, _, v = a.partition("=")
        out[k] = v
    return out


def write_file(path, seed=0, n_per_primitive=25):
    """Write the perturbed navigation scenario with ``env_mass`` to ``path``."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from phmm_experiment import PERTURBED

    from phmm_pyro.data import (
        Demonstration,
        DemonstrationSet,
        make_navigation_dataset,
        save_demonstrations,
    )

    data = make_navigation_dataset(seed=seed, n_per_primitive=n_per_primitive, cfg=PERTURBED)
    rng = np.random.default_rng(1000 + seed)
    demos = []
    for d in data:
        m = float(rng.choice((0.5, 1.0, 1.5, 2.0)))
        demos.append(Demonstration(d.demo_id, d.sentence, d.primitive, d.t * (0.7 + 0.3 * m),
                                   d.pos, {**d.env, "mass": m}))
    return save_demonstrations(DemonstrationSet(demos), path)


def collect(dirs) -> pd.DataFrame:
    rows = []
    for d in dirs:
        for f in sorted(Path(d).rglob("metrics.json")):
            m = json.loads(f.read_text())
            cv = m.get("cross_validation")
            if not cv:
                continue
            row = {k: m["config"].get(k) for k in KEYS}
            row.update({k: cv[k] for k, _, _ in CV})
            row["seed"] = m["config"].get("seed")
            rows.append(row)
    if not rows:
        raise SystemExit(f"no cross-validated metrics.json under {dirs}")
    frame = pd.DataFrame(rows)
    out = []
    for key, g in frame.groupby(KEYS, sort=False):
        r = dict(zip(KEYS, key, strict=True))
        r["n"] = len(g)
        for k, _, _ in CV:
            r[k] = g[k].mean()
            r[k + "_std"] = g[k].std(ddof=1) if len(g) > 1 else 0.0
        out.append(r)
    return pd.DataFrame(out)


def markdown(table: pd.DataFrame) -> str:
    head = ["features", "parametrisation", "dependency", "sharing", "n"] + [h for _, h, _ in CV]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for _, r in table.iterrows():
        cells = [str(r[k]) for k in head[:5]]
        cells += [f"{r[k]:.{p}f} +- {r[k + '_std']:.{p}f}" for k, _, p in CV]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv):
    args = _args(argv)
    if "write" in args:
        path = write_file(args["write"], int(args.get("seed", 0)),
                          int(args.get("n_per_primitive", 25)))
        print(f"wrote {path}")
        return
    dirs = args.get("collect", "").strip("[]").split(",")
    table = collect([d for d in dirs if d])
    print(markdown(table))
    if args.get("out"):
        table.to_csv(args["out"], index=False)


if __name__ == "__main__":
    main(sys.argv[1:])
