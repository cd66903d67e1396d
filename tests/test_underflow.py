"""Emissions spread over thousands of nats (a curvature spike): every likelihood and
posterior path equals brute-force enumeration / a textbook log-space recursion.

The failure this guards against: one sample makes the likeliest state's path fall e^-800
behind another (its forward value underflows in any recursion with one scale per step), and
later samples make it the dominant path again. A per-step check of the scaled mass does not
see it (each step loses only a factor ~e^-150); the scaled recursion gave a likelihood ~100
nats low here, and Pyro's DiscreteHMM ``-inf`` or too low a value. The references below are
written out independently of ``phmm_pyro.ops`` (itertools over all paths, scipy's
logsumexp, torch's MultivariateNormal).
"""

from __future__ import annotations

import functools
import itertools
import math

import numpy as np
import pytest
import torch
from scipy.special import logsumexp

from phmm_pyro.distributions import TimeBasedHMMDistribution
from phmm_pyro.infer.em import e_step
from phmm_pyro.ops import forward_backward, posteriors_discrete_hmm
from phmm_pyro.ops.packing import pack
from phmm_pyro.ops.partition import log_partition
from phmm_pyro.ops.thmm import THMMParams

DT = torch.float64
N, T = 3, 8


def _chain(stay=0.9):
    A = torch.zeros(N, N, dtype=DT)
    for i in range(N):
        A[i, i] = stay if i < N - 1 else 1.0
        if i < N - 1:
            A[i, i + 1] = 1 - stay
    log_init = torch.full((N,), -math.inf, dtype=DT)
    log_init[0] = 0.0
    return log_init, A.log()


def _spiky(seed=0):
    """(T, N) log-factors: at step 1 state 0 pays 800 nats (state 1 nothing), then state 1
    pays 150 a step for 6 steps: the path through the spike in state 0 wins by ~100."""
    g = torch.Generator().manual_seed(seed)
    L = 0.5 * torch.randn(T, N, generator=g, dtype=DT)
    L[1, 0] -= 800.0
    L[2:, 1:] -= 150.0
    return L


def _brute(log_init, log_trans, L, n=None):
    """log Z, gamma (n, N), summed xi (N, N) over every state path (numpy, scipy)."""
    li, lt, L = (np.asarray(v, dtype=np.float64) for v in (log_init, log_trans, L))
    n = len(L) if n is None else n
    paths = np.array(list(itertools.product(range(N), repeat=n)))
    lp = li[paths[:, 0]] + L[np.arange(n), paths].sum(1)
    lp = lp + lt[paths[:, :-1], paths[:, 1:]].sum(1)
    logz = logsumexp(lp)
    w = np.exp(lp - logz)
    gamma = np.zeros((n, N))
    xi = np.zeros((N, N))
    for t in range(n):
        np.add.at(gamma[t], paths[:, t], w)
        if t:
            np.add.at(xi, (paths[:, t - 1], paths[:, t]), w)
    return logz, gamma, xi


METHODS = {"numpy": forward_backward,
           "torch": functools.partial(forward_backward, backend="torch"),
           "pyro": posteriors_discrete_hmm}


@pytest.mark.parametrize("method", list(METHODS))
@pytest.mark.parametrize("dense", [False, True])
def test_posteriors_equal_brute_force_when_a_lost_path_comes_back(method, dense):
    """A batch of the spiky sequence between two ordinary ones, ragged: log Z, gamma and xi
    of each equal brute force to 1e-8 (neighbours untouched)."""
    log_init, log_trans = _chain()
    if dense:  # every transition allowed (the matrix-product recursion)
        log_trans = torch.log(torch.softmax(torch.randn(
            N, N, generator=torch.Generator().manual_seed(3), dtype=DT), -1))
    g = torch.Generator().manual_seed(1)
    L = torch.stack([torch.randn(T, N, generator=g, dtype=DT), _spiky(),
                     torch.randn(T, N, generator=g, dtype=DT)])
    lengths = torch.tensor([T, T, T - 2])
    post = METHODS[method](log_init, log_trans, L, lengths)
    for b in range(3):
        n = int(lengths[b])
        logz, gamma, xi = _brute(log_init, log_trans, L[b], n)
        assert math.isclose(float(post.log_likelihood[b]), logz, rel_tol=1e-8), b
        np.testing.assert_allclose(post.gamma[b, :n].numpy(), gamma, rtol=1e-8, atol=1e-12)
        assert torch.all(post.gamma[b, n:] == 0)
        np.testing.assert_allclose(post.xi[b].numpy(), xi, rtol=1e-8, atol=1e-12)
    only = METHODS[method](log_init, log_trans, L, lengths, posteriors=False)
    torch.testing.assert_close(only.log_likelihood, post.log_likelihood, rtol=1e-12, atol=0)


@pytest.mark.parametrize("backend", ["numpy", "torch"])
def test_factors_above_one_cannot_hide_a_loss(backend):
    """Unnormalised potentials (initial weights summing to e, transition rows to e^100):
    the scales' certificate allows for them, and the spiky sequence is still exact."""
    log_init, log_trans = _chain()
    log_init, log_trans = log_init + 1.0, log_trans + 100.0
    L = _spiky()[None]
    post = forward_backward(log_init, log_trans, L, backend=backend)
    logz, gamma, xi = _brute(log_init, log_trans, L[0])
    assert math.isclose(float(post.log_likelihood[0]), logz, rel_tol=1e-10)
    np.testing.assert_allclose(post.gamma[0].numpy(), gamma, rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(post.xi[0].numpy(), xi, rtol=1e-8, atol=1e-12)


def test_the_spike_defeats_one_scale_per_step():
    """The case is the one meant: without the log-space fallback the scaled recursion's
    result is far off (its path weights at step 1 differ by more than e^708)."""
    log_init, log_trans = _chain()
    L = _spiky()
    logz = _brute(log_init, log_trans, L)[0]
    # The scaled recursion's answer = the best path that avoids state 0 at step 1 (what it
    # keeps), about 100 nats below the truth.
    avoid = L.clone()
    avoid[1, 0] = -math.inf
    kept = _brute(log_init, log_trans, avoid)[0]
    assert logz - kept > 50
    assert math.isclose(float(forward_backward(log_init, log_trans, L[None]).log_likelihood),
                        logz, rel_tol=1e-10)


def _brute_torch(log_init, log_trans, L):
    """log Z over every path, in torch (differentiable, any order): the gradient reference."""
    paths = torch.tensor(list(itertools.product(range(N), repeat=L.shape[0])))
    lp = log_init[paths[:, 0]] + L[torch.arange(L.shape[0]), paths].sum(1)
    trans = torch.where(torch.isfinite(log_trans), log_trans, torch.full_like(log_trans, -1e4))
    lp = lp + trans[paths[:, :-1], paths[:, 1:]].sum(1)
    return torch.logsumexp(lp, 0)


@pytest.fixture(params=["exact scan", "recursion + checked scan"])
def path(request, monkeypatch):
    """Both ways ``log_partition`` computes: small problems' exact scan, and (budget 0) the
    exact recursion's value with the matmul scan's gradient and its log-space fallback."""
    if request.param != "exact scan":
        import phmm_pyro.ops.partition as part

        monkeypatch.setattr(part, "EXACT_SCAN_BUDGET", 0)
    return request.param


def test_log_partition_gradients_and_hessian_equal_brute_force(path):
    """``log_partition`` (the distribution's log_prob): value, gradient with respect to the
    factors and the (unnormalised) transition logits, and the Hessian with respect to the
    factors (``create_graph``), each equal the brute-force sum's, on both paths."""
    log_init, log_trans = _chain()
    L = _spiky().requires_grad_(True)
    lt = log_trans.clone().requires_grad_(True)
    ours = log_partition(log_init, lt, L[None])[0]
    ref = _brute_torch(log_init, lt, L)
    assert math.isclose(float(ours.detach()), float(ref.detach()), rel_tol=1e-10)
    g = torch.autograd.grad(ours, (L, lt))
    g_ref = torch.autograd.grad(ref, (L, lt))
    torch.testing.assert_close(g[0], g_ref[0], rtol=1e-8, atol=1e-12)
    band = torch.isfinite(log_trans)  # the forbidden entries' gradient is zero in both
    torch.testing.assert_close(g[1][band], g_ref[1][band], rtol=1e-8, atol=1e-12)
    assert torch.all(g[1][~band] == 0)
    # 3^5 paths: 15 x 15 Hessians, spiky (the log-space fallback) and not (the scan)
    for short in (_spiky()[:5], torch.randn(5, N, generator=torch.Generator().manual_seed(4),
                                            dtype=DT)):
        H = torch.autograd.functional.hessian(
            lambda x: log_partition(log_init, log_trans, x[None])[0], short)
        H_ref = torch.autograd.functional.hessian(
            lambda x: _brute_torch(log_init, log_trans, x), short)
        torch.testing.assert_close(H, H_ref, rtol=1e-7, atol=1e-10)


def _spiky_thmm():
    """A 3-state tHMM over o = [tau, feature] with narrow feature variances: an outlier at
    one sample costs state 1 ~1100 nats, the other states ~340 (and ~150 a sample where
    the feature is state 1's): a curvature spike."""
    means = torch.tensor([[0.15, 0.0], [0.5, 3.0], [0.85, 0.0]], dtype=DT)[:, None]
    covs = torch.diag_embed(torch.tensor([[0.02, 0.03], [0.02, 1e-3], [0.02, 0.03]],
                                         dtype=DT))[:, None]
    trans = torch.tensor([[0.9, 0.1, 0.0], [0.0, 0.9, 0.1], [0.0, 0.0, 0.95]], dtype=DT)
    return THMMParams(trans, torch.ones(N, 1, dtype=DT), means, covs)


def _seq(n=40, spike_at=20, spike=4.5):
    tau = torch.linspace(0, 1, n, dtype=DT)
    f = torch.where((tau > 0.3) & (tau < 0.7), torch.full_like(tau, 3.0), torch.zeros_like(tau))
    f[spike_at] = spike  # in state 1's phase, 1.5 off its mean of 3 (variance 1e-3)
    return torch.stack([tau, f], -1)


def _textbook(params, x, end=True):
    """log p(x) of the tHMM: torch's MultivariateNormal, scipy's logsumexp over the full
    matrix, the last state's exit after the final sample."""
    lb = torch.distributions.MultivariateNormal(params.means[:, 0], params.covs[:, 0]).log_prob(
        x[:, None, :]).numpy()
    A = params.trans.numpy()
    logA = np.where(A > 0, np.log(np.where(A > 0, A, 1.0)), -np.inf)
    la = np.full(N, -np.inf)
    la[0] = lb[0, 0]
    for k in range(1, len(lb)):
        la = logsumexp(la[:, None] + logA, axis=0) + lb[k]
    return float(la[-1] + np.log1p(-A[-1, -1])) if end else float(logsumexp(la))


def test_distribution_log_prob_equals_the_textbook_over_batch_and_lengths(path):
    """``log_prob`` with batch shape (2,), ragged lengths, on spiky sequences and prefixes;
    finite, equal to the textbook recursion to 1e-8, and differentiable in the means."""
    p = _spiky_thmm()
    x = _seq()
    spread = torch.distributions.MultivariateNormal(p.means[:, 0], p.covs[:, 0]).log_prob(
        x[20, None, :])
    assert float(spread.max() - spread.min()) > 700  # beyond one scale's e^708
    batch = torch.stack([x, _seq(spike_at=16, spike=-4.0)])
    lengths = torch.tensor([40, 25])
    d = TimeBasedHMMDistribution(THMMParams(*(q.expand(2, *q.shape) for q in p)),
                                 lengths=lengths)
    lp = d.log_prob(batch)
    assert lp.shape == (2,)
    for b in range(2):
        ref = _textbook(p, batch[b, :int(lengths[b])])
        assert math.isclose(float(lp[b]), ref, rel_tol=1e-8), (b, float(lp[b]), ref)
    for k in (21, 26, 33):  # prefixes ending after the spike
        ref = _textbook(p, x[:k])
        assert math.isclose(float(TimeBasedHMMDistribution(p).log_prob(x[:k])), ref,
                            rel_tol=1e-8), k
    means = p.means.clone().requires_grad_(True)
    out = TimeBasedHMMDistribution(p._replace(means=means)).log_prob(x)
    (g,) = torch.autograd.grad(out, means)
    assert torch.isfinite(g).all() and g.abs().sum() > 0
    h = 1e-6
    for i, j in ((1, 1), (0, 0), (2, 1)):
        e = torch.zeros_like(p.means)
        e[i, 0, j] = h
        fd = (TimeBasedHMMDistribution(p._replace(means=p.means + e)).log_prob(x)
              - TimeBasedHMMDistribution(p._replace(means=p.means - e)).log_prob(x)) / (2 * h)
        assert math.isclose(float(g[i, 0, j]), float(fd), rel_tol=1e-5, abs_tol=1e-4)


@pytest.mark.parametrize("backend", ["numpy", "pyro"])
def test_e_step_statistics_equal_the_log_space_reference(backend):
    """EM's E-step on the spiky sequences: each log-likelihood equals the textbook one and
    the state counts / transition counts equal the brute-force-free log-space posteriors."""
    p = _spiky_thmm()
    seqs = [_seq().numpy(), _seq(spike_at=16, spike=-4.0)[:25].numpy(), _seq(30, 14).numpy()]
    packed = pack(seqs, np.zeros(len(seqs), dtype=int), torch.device("cpu"))
    params = THMMParams(*(q[None] for q in p))
    stats = e_step(params, packed, 1, True, backend=backend)
    ll = np.empty(len(seqs))
    ll[packed.order] = stats.seq_log_lik.numpy()
    for i, s in enumerate(seqs):
        assert math.isclose(ll[i], _textbook(p, torch.as_tensor(s)), rel_tol=1e-8), i
    scores = e_step(params, packed, 1, True, need_stats=False, backend=backend).seq_log_lik
    torch.testing.assert_close(scores, stats.seq_log_lik, rtol=1e-12, atol=0)
    # The expected counts: a plain log-space forward-backward over the same emissions.
    counts, xi = np.zeros(N), np.zeros((N, N))
    for s in seqs:
        x = torch.as_tensor(s)
        lb = torch.distributions.MultivariateNormal(p.means[:, 0], p.covs[:, 0]).log_prob(
            x[:, None, :]).numpy()
        lb[-1, :-1] = -np.inf
        lb[-1, -1] += np.log1p(-float(p.trans[-1, -1]))
        A = p.trans.numpy()
        logA = np.where(A > 0, np.log(np.where(A > 0, A, 1.0)), -np.inf)
        n = len(lb)
        la, lbk = np.full((n, N), -np.inf), np.zeros((n, N))
        la[0, 0] = lb[0, 0]
        for k in range(1, n):
            la[k] = logsumexp(la[k - 1][:, None] + logA, axis=0) + lb[k]
        for k in range(n - 2, -1, -1):
            lbk[k] = logsumexp(logA + (lb[k + 1] + lbk[k + 1])[None, :], axis=1)
        z = logsumexp(la[-1])
        counts += np.exp(la + lbk - z).sum(0)
        xi += np.exp(la[:-1, :, None] + logA[None] + (lb[1:] + lbk[1:])[:, None, :] - z).sum(0)
    np.testing.assert_allclose(stats.n[0, :, 0].numpy(), counts, rtol=1e-8)
    np.testing.assert_allclose(stats.xi[0].numpy(), xi, rtol=1e-8, atol=1e-10)


@pytest.mark.slow
def test_curvature_demo_and_its_prefixes_equal_the_textbook():
    """The demo that showed it (tests/test_online_features.py's navigation-curvature case):
    ``log_prob`` of every 5th prefix and ``score`` of the whole demo equal the textbook
    recursion to 1e-8 (they were -inf on the 10- to 40-sample prefixes, 748 nats low on the
    whole demo)."""
    from test_online_features import _exact_stream, _textbook_log_likelihood

    system, d, T, rec, e, feats, _ = _exact_stream(("navigation", "curvature"))
    thmm = system.library.phmms["turn right"].thmm
    tau = (d.t - d.t[0]) / T
    v = torch.as_tensor(np.column_stack([tau, feats]))
    dist = thmm.distribution()
    for k in [*range(10, len(tau), 5), len(tau)]:
        ref = _textbook_log_likelihood(thmm.params_, tau[:k], feats[:k])
        assert math.isclose(float(dist.log_prob(v[:k])), ref, rel_tol=1e-8), k
    assert math.isclose(thmm.score(np.column_stack([d.t, feats])),
                        _textbook_log_likelihood(thmm.params_, tau, feats), rel_tol=1e-8)
