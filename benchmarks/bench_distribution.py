"""Cost of ``TimeBasedHMMDistribution``'s validation, before and after, in one run.

    python benchmarks/bench_distribution.py out=distribution.csv [baseline=/path/to/checkout]
        [repeats=50]

Times, for a single model and for a batch of 100 (the PHMM's many-theta case), the
construction with ``validate_args=False`` and ``True`` (the parameter constraints: the
positive-definite check of the covariances dominates), ``log_prob`` of one 100-step
sequence (which always checks the value for NaN / infinities) and ``log_prob`` with its
gradient with respect to the means (``log_prob_grad_ms``: the autograd path). Median over ``repeats``
calls, in ms, CPU time of this process (steadier than wall clock on a shared machine).
With ``baseline`` the same rows come from another checkout's library (e.g. the code before
the change) in a subprocess, in the same run. Prints the table and writes it to ``out``.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import time

CASES = [(1, 6, 1, 3), (100, 8, 1, 3)]  # (batch, N, K, D)
T = 100


def params(Q, N, K, D):
    import torch

    from phmm_pyro.ops.thmm import THMMParams

    g = torch.Generator().manual_seed(0)
    dt = torch.float64
    stay = 0.6 + 0.3 * torch.rand(Q, N, generator=g, dtype=dt)
    trans = torch.diag_embed(stay) + torch.diag_embed(1 - stay[..., :-1], offset=1)
    w = torch.full((Q, N, K), 1.0 / K, dtype=dt)
    means = torch.randn(Q, N, K, D, generator=g, dtype=dt)
    covs = torch.eye(D, dtype=dt).expand(Q, N, K, D, D).clone()
    return THMMParams(trans, w, means, covs)


def cpu_ms(fn, repeats):
    out = []
    for _ in range(repeats):
        t0 = time.process_time()
        fn()
        out.append((time.process_time() - t0) * 1e3)
    return statistics.median(out)


def measure(repeats: int) -> list[dict]:
    import torch

    from phmm_pyro.distributions import TimeBasedHMMDistribution as Dist

    rows = []
    for Q, N, K, D in CASES:
        p = params(Q, N, K, D)
        torch.manual_seed(0)
        x = Dist(p, duration=T, validate_args=False).sample()
        d = Dist(p, duration=T, validate_args=False)
        row = {"batch": Q, "N": N, "K": K, "D": D, "T": T}
        for v in (False, True):
            row[f"construct_validate_{v}_ms"] = cpu_ms(
                lambda v=v, p=p: Dist(p, duration=T, validate_args=v), repeats)
        row["log_prob_ms"] = cpu_ms(lambda d=d, x=x: d.log_prob(x), max(repeats // 5, 3))

        def with_gradient(p=p, x=x):
            means = p.means.clone().requires_grad_(True)
            lp = Dist(p._replace(means=means), duration=T, validate_args=False).log_prob(x)
            torch.autograd.grad(lp.sum(), means)

        row["log_prob_grad_ms"] = cpu_ms(with_gradient, max(repeats // 5, 3))
        rows.append(row)
    return rows


def main(argv):
    args = dict(a.split("=", 1) for a in argv)
    repeats = int(args.get("repeats", 50))
    if args.get("child"):
        print(json.dumps(measure(repeats)))
        return
    import pandas as pd

    tables = [pd.DataFrame(measure(repeats)).assign(code="this")]
    if "baseline" in args:
        env = dict(os.environ, PYTHONPATH=args["baseline"])
        res = subprocess.run([sys.executable, __file__, "child=1", f"repeats={repeats}"],
                             env=env, capture_output=True, text=True, check=True)
        tables.append(pd.DataFrame(json.loads(res.stdout)).assign(code="baseline"))
    table = pd.concat(tables, ignore_index=True)
    print(table.to_string(index=False, float_format=lambda v: f"{v:.3f}"))
    if "out" in args:
        table.to_csv(args["out"], index=False)


if __name__ == "__main__":
    main(sys.argv[1:])
