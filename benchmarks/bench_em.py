"""EM benchmark: phmm-pyro's batched tHMM vs hmmlearn's GaussianHMM (and pomegranate).

    python benchmarks/bench_em.py out=em.csv [n_iter=10] [datasets=[navigation,lasa]]
        [scaling=true] [scaling_out=em_scaling.csv] [device=cpu] [clock=wall|cpu]
        [repeats=3] [baseline=[/path/to/checkout,...]]

Systems: ``phmm-pyro`` (numpy E-step backend), ``phmm-pyro-pyro`` (the E-step through
Pyro's DiscreteHMM), hmmlearn (scaling and log implementations), pomegranate. On a GPU run
it with ``device=cuda`` for the CUDA rows of both backends.

One row per (dataset, system): dataset, system, n_sequences, seconds_per_iteration (best of
``repeats`` runs), log_likelihood (after the fit), note. Every system fits the same model - left-to-right, 8 states, one
full-covariance Gaussian per state, no end state (hmmlearn has none) - from the same initial
parameters (equal time segments) with the same priors, so the log-likelihoods after
``n_iter`` iterations must agree. hmmlearn fits one primitive at a time (it has no batching
across models); phmm-pyro fits all primitives in one batched EM. pomegranate's DenseHMM is
run where it is installed (its model adds start/end probabilities, so its log-likelihood
is not the same model's; it is reported for speed).

With ``baseline`` (one checkout or a list), the phmm-pyro rows are also timed for each other
checkout's code, in the same run, right after this checkout's (a fresh process with
``PYTHONPATH`` on that checkout and this script): the ``code`` column says whose code a row
timed, so speed-ups are same-machine, same-load ratios.

With ``scaling=true`` a second table reports how the time per EM iteration (and the peak
resident memory, in a fresh process per configuration) grows with the sequence length
(100 to 10,000 samples, 10 sequences) and with the number of sequences (10 to 10,000,
200 samples each).
"""

from __future__ import annotations

import contextlib
import json
import os
import platform
import resource
import subprocess
import sys
import time
import warnings
from functools import partial
from pathlib import Path

import numpy as np
import pandas as pd
import torch
from omegaconf import OmegaConf

from phmm_pyro.data import load_lasa, make_navigation_dataset
from phmm_pyro.evaluation import markdown_table
from phmm_pyro.infer.em import initial_params
from phmm_pyro.invariants import InvariantEncoder
from phmm_pyro.models import ConvergenceWarning, TimeBasedHMM, fit_thmms
from phmm_pyro.ops.packing import pack
from phmm_pyro.ops.thmm import left_to_right_mask

N_STATES = 8
DEFAULTS = {"out": "em.csv", "n_iter": 10, "repeats": 3, "datasets": ["navigation", "lasa"],
            "scaling": False, "scaling_out": "em_scaling.csv", "device": "cpu",
            "systems": ["phmm-pyro", "phmm-pyro-pyro", "hmmlearn", "hmmlearn-log",
                        "pomegranate"],
            "clock": "wall", "baseline": None, "_scaling_child": None, "_worker": False}
CLOCKS = {"wall": time.perf_counter, "cpu": time.process_time}
_clock = CLOCKS["wall"]  # clock=cpu: process CPU seconds, steadier on a shared machine


def navigation_sequences(features="heading"):
    enc = InvariantEncoder(features)
    seqs = {}
    for d in make_navigation_dataset(seed=0):
        z = enc.encode(d.t, d.xy)
        seqs.setdefault(d.primitive, []).append(np.column_stack([d.t, z.values]))
    return seqs


def lasa_sequences():
    data = load_lasa()
    return {s: [np.column_stack([d.t, d.xy * 100]) for d in data.by_primitive(s)]
            for s in data.primitives}


def template(device, backend="numpy"):
    return TimeBasedHMM(n_states=N_STATES, end_state=False, transition_prior=2.0,
                        covariance_prior=1e-3, covariance_weight=1.0, device=device,
                        backend=backend)


def initial_parameters(tmpl, seqs):
    """The shared starting point: phmm-pyro's equal-time-segment initialisation."""
    names = list(seqs)
    arrays, groups, by_group = [], [], []
    for g, n in enumerate(names):
        a, _ = tmpl.prepare(seqs[n])
        arrays += a
        groups += [g] * len(a)
        by_group.append(a)
    packed = pack(arrays, groups, torch.device("cpu"))
    prior = tmpl.prior_for(by_group, torch.device("cpu"))
    init = initial_params(packed, len(names), N_STATES, 1, prior, False,
                           left_to_right_mask(N_STATES))
    return {n: (init.index(g).numpy(), prior.psi[g].numpy()) for g, n in enumerate(names)}


def run_phmm(seqs, n_iter, device, backend="numpy"):
    tmpl = template(device, backend)
    tmpl.max_iter, tmpl.tol = n_iter, 0.0
    fit_thmms({k: v[:2] for k, v in seqs.items()}, template=tmpl)  # warm-up
    start = _clock()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        models = fit_thmms(seqs, template=tmpl)
    if device != "cpu":
        torch.cuda.synchronize()
    elapsed = _clock() - start
    # n_iter M-steps and n_iter + 1 E-steps (the final parameters are scored too).
    ll = sum(float(m.score_samples(seqs[k]).sum()) for k, m in models.items())
    return elapsed / n_iter, ll


def run_hmmlearn(seqs, n_iter, init, implementation="scaling"):
    from hmmlearn.hmm import GaussianHMM

    total, ll = 0.0, 0.0
    D = next(iter(seqs.values()))[0].shape[1]
    allowed = left_to_right_mask(N_STATES).numpy()
    for name, s in seqs.items():
        p, psi = init[name]
        X = np.concatenate(s)
        lengths = [len(a) for a in s]
        model = GaussianHMM(
            n_components=N_STATES, covariance_type="full", n_iter=n_iter, tol=-np.inf,
            init_params="", params="tmc", implementation=implementation,
            transmat_prior=np.where(allowed, 2.0, 1.0),
            covars_prior=np.broadcast_to(psi, (N_STATES, D, D)).copy(),
            covars_weight=D + 1.0, means_weight=0, min_covar=0.0,
        )
        model.startprob_ = np.eye(N_STATES)[0]
        model.transmat_ = p["trans"]
        model.means_ = p["means"][:, 0]
        model.covars_ = p["covs"][:, 0]
        start = _clock()
        model.fit(X, lengths)
        total += _clock() - start
        ll += model.score(X, lengths)
    return total / n_iter, ll


def run_pomegranate(seqs, n_iter, init):
    from pomegranate.distributions import Normal
    from pomegranate.hmm import DenseHMM

    total, ll = 0.0, 0.0
    for name, s in seqs.items():
        p, _ = init[name]
        # pomegranate computes in float32.
        f32 = torch.float32
        dists = [Normal(torch.tensor(p["means"][i, 0], dtype=f32),
                        torch.tensor(p["covs"][i, 0], dtype=f32),
                        covariance_type="full", min_cov=1e-5) for i in range(N_STATES)]
        starts = np.full(N_STATES, 1e-12)
        starts[0] = 1.0
        model = DenseHMM(dists, edges=torch.tensor(np.maximum(p["trans"], 1e-30), dtype=f32),
                         starts=torch.tensor(starts / starts.sum(), dtype=f32),
                         max_iter=n_iter, tol=1e-30, verbose=False)
        X = [torch.tensor(a, dtype=f32) for a in s]
        start = _clock()
        model.fit(X)
        total += _clock() - start
        ll += float(sum(model.log_probability(x[None]).sum() for x in X))
    return total / n_iter, ll


def machine():
    cpu = platform.processor() or platform.machine()
    return (f"{platform.system()} {cpu}, {os.cpu_count()} cores, torch "
            f"{torch.__version__}, {torch.get_num_threads()} threads")


def main_table(cfg):
    loaders = {"navigation": navigation_sequences, "lasa": lasa_sequences}
    rows = []
    for ds in cfg.datasets:
        seqs = loaders[ds]()
        n = sum(len(v) for v in seqs.values())
        init = initial_parameters(template("cpu"), seqs)
        runs = {
            "phmm-pyro": partial(run_phmm, seqs, cfg.n_iter, cfg.device, "numpy"),
            "phmm-pyro-pyro": partial(run_phmm, seqs, cfg.n_iter, cfg.device, "pyro"),
            "hmmlearn": partial(run_hmmlearn, seqs, cfg.n_iter, init, "scaling"),
            "hmmlearn-log": partial(run_hmmlearn, seqs, cfg.n_iter, init, "log"),
            "pomegranate": partial(run_pomegranate, seqs, cfg.n_iter, init),
        }
        for system in cfg.systems:
            note = ""
            try:
                # Best of `repeats` runs: the least disturbed measurement of each system.
                results = [runs[system]() for _ in range(int(cfg.repeats))]
                sec = min(r[0] for r in results)
                ll = results[-1][1]
            except ImportError as e:
                sec, ll, note = float("nan"), float("nan"), f"not installed: {e.name}"
            except Exception as e:  # report, do not hide: a system that fails gets a note
                sec, ll, note = float("nan"), float("nan"), f"failed: {type(e).__name__}: {e}"
            label = {"phmm-pyro": "phmm-pyro numpy",
                     "phmm-pyro-pyro": "phmm-pyro pyro"}.get(system, system)
            if system.startswith("phmm-pyro"):
                label += f" ({cfg.device})"
            code = "this checkout" if system.startswith("phmm-pyro") else "-"
            rows.append({"dataset": ds, "system": label, "code": code,
                         "n_sequences": n, "seconds_per_iteration": sec,
                         "log_likelihood": ll, "note": note})
            print(f"{ds:12s} {label:18s} {sec:9.4f} s/iter  ll={ll:.6f} {note}", flush=True)
        if not cfg._worker:
            rows += baseline_rows(cfg, ds)
    return pd.DataFrame(rows)


def baseline_rows(cfg, ds):
    """The phmm-pyro rows of ``ds`` timed on each baseline checkout's code (a worker)."""
    paths = cfg.baseline
    if paths is None:
        return []
    paths = [paths] if isinstance(paths, str) else list(paths)
    systems = [s for s in cfg.systems if s.startswith("phmm-pyro")]
    rows = []
    for path in paths:
        env = {**os.environ, "PYTHONPATH": str(Path(path).resolve()), "OMP_NUM_THREADS":
               os.environ.get("OMP_NUM_THREADS", "1")}
        args = [f"datasets=[{ds}]", f"systems=[{','.join(systems)}]", f"n_iter={cfg.n_iter}",
                f"repeats={cfg.repeats}", f"device={cfg.device}", f"clock={cfg.clock}",
                "_worker=true"]
        proc = subprocess.run([sys.executable, __file__, *args], env=env, capture_output=True,
                              text=True, timeout=3600)
        if proc.returncode != 0:
            raise SystemExit(f"error: the baseline run on {path} failed: "
                             f"{proc.stderr.strip()[-500:]}")
        for r in json.loads(proc.stdout.strip().splitlines()[-1]):
            r["code"] = str(path)
            rows.append(r)
            print(f"{ds:12s} {r['system']:18s} {r['seconds_per_iteration']:9.4f} s/iter  "
                  f"ll={r['log_likelihood']:.6f} (code of {path})", flush=True)
    return rows


def scaling_child(spec):
    """Run one scaling configuration in this (fresh) process; print a JSON line."""
    length, count, n_iter, device = spec
    rng = np.random.default_rng(0)
    seqs = []
    for _ in range(count):
        t = np.arange(length) * 0.02
        f = np.column_stack([np.sin(t / t[-1] * np.pi), np.cos(t / t[-1] * 3)])
        seqs.append(np.column_stack([t, f + 0.05 * rng.standard_normal(f.shape)]))
    tmpl = TimeBasedHMM(n_states=N_STATES, end_state=True, max_iter=n_iter, tol=0.0,
                        device=device, max_elements=1_000_000)
    start = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        fit_thmms({"x": seqs}, template=tmpl)
    elapsed = (time.perf_counter() - start) / n_iter
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # MiB on Linux
    print(json.dumps({"length": length, "n_sequences": count, "seconds_per_iteration": elapsed,
                      "peak_rss_mib": rss}))


def scaling_table(cfg):
    configs = [(L, 10) for L in (100, 300, 1000, 3000, 10000)]
    configs += [(200, n) for n in (10, 100, 1000, 3000, 10000)]
    rows = []
    for length, count in configs:
        n_iter = 3
        out = subprocess.run(
            [sys.executable, __file__, f"_scaling_child=[{length},{count},{n_iter},"
             f"{cfg.device}]"], capture_output=True, text=True, check=True)
        row = json.loads(out.stdout.strip().splitlines()[-1])
        row["samples"] = length * count
        row["us_per_sample"] = 1e6 * row["seconds_per_iteration"] / row["samples"]
        rows.append(row)
        print(f"length {length:6d} x {count:6d} sequences: {row['seconds_per_iteration']:8.3f} "
              f"s/iter, {row['us_per_sample']:.2f} us/sample, peak RSS "
              f"{row['peak_rss_mib']:.0f} MiB", flush=True)
    return pd.DataFrame(rows)


def main():
    cfg = OmegaConf.merge(OmegaConf.create(DEFAULTS), OmegaConf.from_cli())
    if cfg._scaling_child is not None:
        length, count, n_iter, device = cfg._scaling_child
        scaling_child((int(length), int(count), int(n_iter), str(device)))
        return
    global _clock
    if cfg.clock not in CLOCKS:
        raise SystemExit(f"error: clock must be one of {sorted(CLOCKS)}, got {cfg.clock!r}")
    _clock = CLOCKS[cfg.clock]
    if cfg._worker:  # a baseline's side: the rows as JSON on the last line
        with contextlib.redirect_stdout(sys.stderr):
            table = main_table(cfg)
        print(json.dumps(table.to_dict("records")))
        return
    print(f"machine: {machine()}, clock {cfg.clock}, load average "
          f"{' '.join(f'{v:.2f}' for v in os.getloadavg())}")
    table = main_table(cfg)
    table.to_csv(cfg.out, index=False)
    print()
    print(markdown_table(table, digits=6))
    print(f"\nwrote {cfg.out} (load average at the end "
          f"{' '.join(f'{v:.2f}' for v in os.getloadavg())})")
    if cfg.scaling:
        sc = scaling_table(cfg)
        sc.to_csv(cfg.scaling_out, index=False)
        print(f"wrote {cfg.scaling_out}")


if __name__ == "__main__":
    main()
