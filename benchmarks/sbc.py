"""Simulation-based calibration (Talts et al. 2018) of the PHMM's environment posterior.

    python benchmarks/sbc.py out=sbc.csv [n_draws=200] [n_posterior=99] [n_bins=10]
        [primitive="go behind the box left"] [duration=60] [seed=0]

A PHMM is fitted to the navigation scenario's demos of one primitive (its continuous
environment feature: the box size). Then, ``n_draws`` times: the environment is drawn from
the prior of the PHMM's generative Pyro program (``ParametricHMM.pyro_model(None, ...)``,
Uniform over the training range), a motion of ``duration`` samples from the program
(the site ``obs``, the PHMM's distribution at lambda(theta(env))); the posterior of the
environment given that motion is computed on a grid (the program's own log density,
``phmm.distribution(theta).log_prob``, at a coarse grid over the prior box, then on a fine
grid where the coarse one has mass: exact up to the grid) and ``n_posterior`` draws are taken
from it; the rank of the true value among them is recorded. If the inference is the
program's posterior, the ranks are uniform on {0, ..., n_posterior}: the chi-square test
over ``n_bins`` equal bins of ranks gives the p-value.

One row per draw to ``out``: draw, env_true, rank, posterior_mean, posterior_sd; the bin
counts and the p-value are printed (and written to ``out`` with ``_summary`` added).
"""

from __future__ import annotations

import time
import warnings

import numpy as np
import pandas as pd
import pyro
import torch
from omegaconf import OmegaConf
from pyro import poutine
from scipy.stats import chisquare

from phmm_pyro.data import make_navigation_dataset
from phmm_pyro.library import fit_library
from phmm_pyro.models import ConvergenceWarning

DEFAULTS = {"out": "sbc.csv", "n_draws": 200, "n_posterior": 99, "n_bins": 10,
            "primitive": "go behind the box left", "duration": 60, "seed": 0,
            "n_coarse": 121, "n_fine": 401}


def grid_log_density(phmm, words, grid, x):
    """``log p(x | env)`` (Q,) for every env of ``grid`` (Q,), one batched pass."""
    theta = np.column_stack([np.broadcast_to(words, (len(grid), len(words))), grid])
    with torch.no_grad():
        d = phmm.distribution(torch.as_tensor(theta, device=phmm.device),
                              duration=x.shape[0])
        return d.log_prob(x.expand(len(grid), *x.shape)).cpu().numpy()


def grid_posterior(phmm, words, low, high, x, n_coarse, n_fine):
    """A fine grid and the posterior density on it (uniform prior on [low, high])."""
    coarse = np.linspace(low, high, n_coarse)
    lp = grid_log_density(phmm, words, coarse, x)
    step = coarse[1] - coarse[0]
    keep = coarse[lp > lp.max() - 40.0]
    lo, hi = max(low, keep.min() - step), min(high, keep.max() + step)
    fine = np.linspace(lo, hi, n_fine)
    lp = grid_log_density(phmm, words, fine, x)
    return fine, np.exp(lp - lp.max())


def draws_from_grid(grid, density, n, rng):
    """Inverse-CDF draws from the piecewise-linear density on ``grid``."""
    mass = 0.5 * (density[1:] + density[:-1]) * np.diff(grid)
    cdf = np.concatenate([[0.0], np.cumsum(mass)])
    cdf /= cdf[-1]
    return np.interp(rng.uniform(size=n), cdf, grid)


def main():
    cfg = OmegaConf.merge(OmegaConf.create(DEFAULTS), OmegaConf.from_cli())
    torch.set_num_threads(1)
    prim = str(cfg.primitive)
    train = make_navigation_dataset(seed=0, primitives=(prim,))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        lib = fit_library(train, dependency="gmm", sharing="per_primitive")
    phmm = lib.phmms[prim]
    sizes = np.array([float(d.env["box_size"]) for d in train])
    low, high = float(sizes.min()), float(sizes.max())
    words = lib.vocabulary.encode(train[0].sentence)[0]
    rng = np.random.default_rng(int(cfg.seed))
    pyro.set_rng_seed(int(cfg.seed))
    rows = []
    t0 = time.perf_counter()
    for i in range(int(cfg.n_draws)):
        tr = poutine.trace(phmm.pyro_model).get_trace(None, words, [low], [high],
                                                      duration=int(cfg.duration))
        truth = float(tr.nodes["env"]["value"][0])
        x = tr.nodes["obs"]["value"][0]
        grid, dens = grid_posterior(phmm, words, low, high, x, int(cfg.n_coarse),
                                    int(cfg.n_fine))
        post = draws_from_grid(grid, dens, int(cfg.n_posterior), rng)
        rows.append({"draw": i, "env_true": truth, "rank": int((post < truth).sum()),
                     "posterior_mean": float(post.mean()),
                     "posterior_sd": float(post.std())})
    seconds = time.perf_counter() - t0
    df = pd.DataFrame(rows)
    df.to_csv(cfg.out, index=False)
    L, B = int(cfg.n_posterior), int(cfg.n_bins)
    counts = np.bincount(df["rank"].to_numpy() * B // (L + 1), minlength=B)
    p = float(chisquare(counts).pvalue)
    summary = pd.DataFrame([{"primitive": prim, "n_draws": len(df), "n_posterior": L,
                             "n_bins": B, "chi2_p_value": p,
                             "bin_counts": " ".join(map(str, counts)),
                             "mean_posterior_sd": float(df["posterior_sd"].mean()),
                             "prior_range": high - low, "seconds": seconds}])
    summary.to_csv(str(cfg.out).removesuffix(".csv") + "_summary.csv", index=False)
    print(f"SBC of the environment posterior ({prim}, box size in [{low:.2f}, {high:.2f}], "
          f"{len(df)} draws, {L} posterior draws each, {seconds:.0f} s)")
    print(f"rank bins: {counts.tolist()}  chi-square p-value: {p:.3f}")
    print(f"mean posterior sd {df['posterior_sd'].mean():.4f} (prior range {high - low:.2f})")


if __name__ == "__main__":
    main()
