"""The novelty flag on held-out data: how often describe and online recognition flag a
motion unlike everything taught, and how often they flag held-out demonstrations.

    python benchmarks/novelty.py out=novelty.csv [train_seed=0] [test_seed=1]
        [n_per_primitive=25] [online=true] [model_path=MODEL] [cases=[heldout,stationary]]

The default model (``phmm-train model=generalized``, navigation, ``train_seed``) is trained
here (timed: the calibration's share of the fit is reported) unless ``model_path`` names
one. Each demonstration of ``test_seed`` (a seed the model never saw) is tested as it is
(``heldout``: should not be flagged) and transformed into motions never taught (should be):

- ``stationary``: at the start point for the demo's duration, sensor noise 0.5 mm;
- ``far_away``: translated by (100, 100) m, far from the scene;
- ``stretched_x10``: ten times slower, resampled at the demo's own rate;
- ``scaled_x10``: positions x10 about the start (ten times larger and faster);
- ``mirrored``: reflected through the start's x axis (y -> -y: it moves backwards);
- ``mirrored_x`` (for information): x -> -x, which maps each left primitive onto its
  right twin, a taught motion: not novel, and not counted in the targets.

For each: ``describe`` (the environment given) and, with ``online=true``, the
:class:`~phmm_pyro.online.OnlineRecognizer` streamed sample by sample (the flag latches, so
"flagged at the end of the motion" is "flagged at any sample"; the stream stops at the
first flag, whose time is reported as a fraction of the motion's duration). Writes the
summary to ``out`` and every case to ``*_cases.csv``.
"""

from __future__ import annotations

import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
from omegaconf import OmegaConf

DEFAULTS = {"out": "novelty.csv", "train_seed": 0, "test_seed": 1, "n_per_primitive": 25,
            "online": True, "model_path": None, "threads": 1, "cases": None}

CASES = ("heldout", "stationary", "far_away", "stretched_x10", "scaled_x10", "mirrored",
         "mirrored_x")
TARGET = {"heldout": "<= 5 %", "mirrored_x": "(taught)"}


def transform(case: str, t, pos, rng):
    """The case's motion from a held-out demonstration ``(t, pos)``."""
    start = pos[0]
    if case == "heldout":
        return t, pos
    if case == "stationary":
        return t, start + 5e-4 * rng.normal(size=pos.shape)
    if case == "far_away":
        return t, pos + 100.0
    if case == "stretched_x10":
        dt = float(np.median(np.diff(t)))
        ts = np.arange(0.0, 10 * t[-1] + 1e-9, dt)
        return ts, np.column_stack([np.interp(ts / 10, t, pos[:, j]) for j in range(2)])
    if case == "scaled_x10":
        return t, start + 10 * (pos - start)
    if case == "mirrored":
        return t, start + (pos - start) * [1.0, -1.0]
    if case == "mirrored_x":
        return t, start + (pos - start) * [-1.0, 1.0]
    raise ValueError(case)


def first_flag(system, env, t, pos):
    """Stream until the online novelty flag rises: (flagged, t of the flag, reasons)."""
    from phmm_pyro.online import OnlineRecognizer

    rec = OnlineRecognizer(system, env=env)
    for tk, (x, y) in zip(t, pos, strict=True):
        e = rec.update(tk, x, y)
        if e.novel:
            return True, float(tk - t[0]), e.novelty
    return False, float("nan"), ()


def kinds(reasons) -> str:
    return "|".join(r.split(" ", 1)[0] for r in reasons)


def main():
    cfg = OmegaConf.merge(OmegaConf.create(DEFAULTS), OmegaConf.from_cli())
    import torch

    torch.set_num_threads(int(cfg.threads))
    from phmm_pyro import MotionLanguageSystem
    from phmm_pyro.data import make_navigation_dataset

    fit_s = calib_s = float("nan")
    if cfg.model_path:
        system = MotionLanguageSystem.load(cfg.model_path)
    else:
        from phmm_pyro.cli import compose_config
        from phmm_pyro.cli.train import train

        tc = compose_config("train", ["model=generalized", "evaluate=false",
                                      f"seed={int(cfg.train_seed)}"])
        with warnings.catch_warnings(), tempfile.TemporaryDirectory() as tmp:
            warnings.simplefilter("ignore")
            r = train(tc, out_dir=tmp)
        system, fit_s = r["system"], float(r["metrics"]["fit_seconds"])
        calib_s = system.novelty.seconds
        print(f"fit {fit_s:.1f} s, of which the novelty calibration {calib_s:.1f} s "
              f"(+{100 * calib_s / (fit_s - calib_s):.0f} % over the fit without it)",
              flush=True)
    test = make_navigation_dataset(seed=int(cfg.test_seed),
                                   n_per_primitive=int(cfg.n_per_primitive))
    rng = np.random.default_rng(0)
    rows = []
    for i, d in enumerate(test):
        for case in cfg.cases or CASES:
            t, pos = transform(case, np.asarray(d.t, float), np.asarray(d.pos, float), rng)
            c0 = time.perf_counter()
            res = system.describe((t, pos), env=d.env)
            row = {"case": case, "demo_id": d.demo_id, "primitive": d.primitive,
                   "described": res.primitive, "describe_novel": res.novel,
                   "describe_reasons": kinds(res.novelty),
                   "describe_s": time.perf_counter() - c0}
            if cfg.online:
                flagged, at, why = first_flag(system, d.env, t, pos)
                row.update(online_novel=flagged, online_first_flag_s=at,
                           online_first_flag_fraction=at / float(t[-1] - t[0]),
                           online_reasons=kinds(why))
            rows.append(row)
        if i % 25 == 24:
            print(f"{i + 1}/{len(test)} demonstrations", flush=True)
    cases = pd.DataFrame(rows)
    agg = {"n": ("describe_novel", "size"), "describe_flag_pct": ("describe_novel", "mean")}
    if cfg.online:
        agg.update(online_flag_pct=("online_novel", "mean"),
                   online_first_flag_median_fraction=("online_first_flag_fraction", "median"),
                   online_first_flag_median_s=("online_first_flag_s", "median"))
    summary = cases.groupby("case", sort=False).agg(**agg).reset_index()
    for c in ("describe_flag_pct", "online_flag_pct"):
        if c in summary:
            summary[c] = 100 * summary[c]
    summary["target"] = [TARGET.get(c, ">= 95 %") for c in summary.case]
    summary["fit_s"], summary["calibration_s"] = fit_s, calib_s
    print(summary.to_string(index=False, float_format=lambda v: f"{v:.3g}"))
    out = Path(cfg.out)
    summary.to_csv(out, index=False)
    cases.to_csv(out.with_name(out.stem + "_cases.csv"), index=False)
    print(f"wrote {out} and {out.with_name(out.stem + '_cases.csv')}")


if __name__ == "__main__":
    main()
