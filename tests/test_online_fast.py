"""The online recognizer's fast per-sample arithmetic equals the plain log-space one.

The filter bank steps its P x J chains as one block-diagonal chain (contiguous arrays);
``logaddexp`` skips ``log1p(exp(d))`` where it cannot change the result; ``logsumexp(...,
negligible=True)`` leaves out terms too small to reach the last bit. Each is checked against
the plain formula on values spread over thousands of nats (curvature-like emissions), with
unreachable (-inf) states and results near 0 (where a tiny correction does change bits).
"""

from __future__ import annotations

import numpy as np
import torch

from phmm_pyro.online.filter import FilterBank
from phmm_pyro.ops.backend import FLOOR, logaddexp, logsumexp
from phmm_pyro.ops.hmm import filter_start, filter_step
from phmm_pyro.ops.thmm import THMMParams


def _dense_logaddexp(x, y):
    m = np.maximum(x, y)
    with np.errstate(invalid="ignore"):
        d = np.minimum(x, y) - m
    return m + np.log1p(np.exp(np.fmax(d, FLOOR)))


def _spread(rng, shape, scale=2000.0):
    """Values over thousands of nats, some -inf, some within 1 of 0 and some pairs close."""
    a = rng.standard_normal(shape) * scale
    a[rng.random(shape) < 0.1] = -np.inf
    small = rng.random(shape) < 0.05
    a[small] = rng.uniform(-1.0, 1.0, small.sum())
    return a


def test_sparse_logaddexp_is_the_dense_formula_bit_for_bit():
    rng = np.random.default_rng(0)
    for k in range(40):
        shape = [(7, 64, 7), (3584,), (5, 13)][k % 3]
        x = _spread(rng, shape)
        # pairs within a few nats of each other, and pairs near 0 with tiny corrections
        y = np.where(rng.random(shape) < 0.3, x + rng.normal(0, 3, shape), _spread(rng, shape))
        y[..., :2] = np.where(np.abs(x[..., :2]) < 1, x[..., :2] - 45.0, y[..., :2])
        np.testing.assert_array_equal(logaddexp(x, y), _dense_logaddexp(x, y))
    x = _spread(rng, (7, 64, 8))  # a strided first argument, as the forward step passes it
    y = _spread(rng, (7, 64, 7))
    np.testing.assert_array_equal(logaddexp(x[..., 1:], y), _dense_logaddexp(x[..., 1:], y))
    # a correction of e^-45 to a result near 0 changes its bits: it must not be skipped
    x, y = np.full(100, 1e-6), np.full(100, 1e-6 - 45.0)
    got = logaddexp(x, y)
    assert (got != 1e-6).all() and np.array_equal(got, _dense_logaddexp(x, y))


def test_logsumexp_negligible_is_within_the_last_bit():
    rng = np.random.default_rng(1)
    for k in range(60):
        shape = [(7, 64, 8), (448, 8), (8,)][k % 3]
        a = _spread(rng, shape, scale=[5.0, 60.0, 2000.0][k % 3])
        a[..., k % 8] = np.where(np.isfinite(a[..., k % 8]), a[..., k % 8], 0.0)
        exact = logsumexp(a, -1)
        fast = logsumexp(a, -1, negligible=True)
        np.testing.assert_array_max_ulp(fast, exact, maxulp=1)
    a = np.full((4, 8), -np.inf)  # rows without a finite term: -inf, no warning
    a[0, 3] = 2.0
    np.testing.assert_array_equal(logsumexp(a, -1, negligible=True), [2.0] + [-np.inf] * 3)


def _bank(rng, P=3, J=5, N=8):
    D = 3
    stay = rng.uniform(0.6, 0.95, (P, N))
    trans = torch.zeros(P, N, N, dtype=torch.float64)
    for i in range(N):  # the last state's exit (1 - its stay) is no transition
        trans[:, i, i] = torch.as_tensor(stay[:, i])
        if i + 1 < N:
            trans[:, i, i + 1] = torch.as_tensor(1 - stay[:, i])
    means = torch.as_tensor(rng.standard_normal((P, N, 1, D)))
    means[..., 0] = torch.linspace(0.05, 0.95, N, dtype=torch.float64)[None, :, None]
    covs = torch.eye(D, dtype=torch.float64).expand(P, N, 1, D, D).clone() * 0.01
    params = THMMParams(trans, torch.ones(P, N, 1, dtype=torch.float64), means, covs)
    return FilterBank(params, np.full(P, 0.02), True, 1.0 / np.linspace(1.0, 3.0, J))


def test_chain_step_is_the_per_hypothesis_log_space_step():
    """The bank's one-chain step gives, bit for bit, filter_step over (P, J, N) with the
    (P, 1, N) transitions, on emissions spread over thousands of nats."""
    rng = np.random.default_rng(2)
    bank = _bank(rng)
    P, J, N, _ = bank.shape
    for rate in (1.0, 0.7):
        bank.reset()
        bank.set_rate(rate)
        ref = None
        for _t in range(30):
            lf = rng.standard_normal((P, J, N)) * 1500.0
            lf[rng.random((P, J, N)) < 0.02] = -np.inf
            got = bank.step(lf.copy())
            ref = filter_start(lf) if ref is None else filter_step(
                ref, bank.log_stay, bank.log_move, lf)
            assert got.shape == (P, J, N)
            np.testing.assert_array_equal(got, ref)
        # the spread really is thousands of nats (most pairs far apart, a few close)
        fin = np.isfinite(got)
        spread = np.where(fin, got, -np.inf).max(-1) - np.where(fin, got, np.inf).min(-1)
        assert spread[np.isfinite(spread)].max() > 1000.0


def test_negligible_logsumexp_on_the_bank():
    """On a filtered bank (the recognizer's L), the negligible path is within the last bit."""
    rng = np.random.default_rng(3)
    bank = _bank(rng)
    for _t in range(20):
        la = bank.step(rng.standard_normal(bank.shape[:3]) * 800.0)
        np.testing.assert_array_max_ulp(logsumexp(la, -1, negligible=True),
                                        logsumexp(la, -1), maxulp=1)
