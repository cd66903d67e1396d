"""The ops layer against independent references: brute-force enumeration of every state
path, a plain sequential log-space recursion, closed-form Gaussian conditioning."""

import functools
import itertools
import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from phmm_pyro.ops import (
    forward_backward,
    gaussian_condition,
    gmr,
    mvn_log_prob,
    posteriors_discrete_hmm,
    viterbi,
)

DT = torch.float64


def random_hmm(gen, B, T, N, sparse=False):
    log_init = torch.log_softmax(torch.randn(N, generator=gen, dtype=DT), -1)
    trans = torch.rand(B, N, N, generator=gen, dtype=DT)
    if sparse:  # left-to-right: forbidden transitions are exactly zero
        trans = torch.triu(trans) * (torch.triu(torch.ones(N, N), 2) == 0)
        log_init = torch.full((N,), -float("inf"), dtype=DT)
        log_init[0] = 0.0
    trans = trans / trans.sum(-1, keepdim=True)
    factors = 3 * torch.randn(B, T, N, generator=gen, dtype=DT)
    return log_init, trans.log(), factors


def brute_force(log_init, log_trans, factors, length):
    """Enumerate every path of one sequence: log Z, gamma, summed xi, best path."""
    N = factors.shape[-1]
    T = length
    logz_terms, paths = [], []
    for path in itertools.product(range(N), repeat=T):
        lp = log_init[path[0]] + factors[0, path[0]]
        for t in range(1, T):
            lp = lp + log_trans[path[t - 1], path[t]] + factors[t, path[t]]
        logz_terms.append(lp)
        paths.append(path)
    lps = torch.stack(logz_terms)
    logz = torch.logsumexp(lps, 0)
    post = torch.exp(lps - logz)
    gamma = torch.zeros(T, N, dtype=DT)
    xi = torch.zeros(N, N, dtype=DT)
    for p, path in zip(post, paths, strict=True):
        for t in range(T):
            gamma[t, path[t]] += p
        for t in range(1, T):
            xi[path[t - 1], path[t]] += p
    best = paths[int(torch.argmax(lps))]
    return logz, gamma, xi, best, lps.max()


CASES = [(1, 1), (2, 3), (3, 4), (4, 5), (3, 6), (4, 6)]


@pytest.mark.parametrize("N,T", CASES)
@pytest.mark.parametrize("ragged", [False, True])
@pytest.mark.parametrize("sparse", [False, True])
@pytest.mark.parametrize("method", [
    forward_backward, functools.partial(forward_backward, backend="torch"), posteriors_discrete_hmm,
])
def test_posteriors_match_brute_force(N, T, ragged, sparse, method):
    gen = torch.Generator().manual_seed(N * 100 + T)
    B = 4
    log_init, log_trans, factors = random_hmm(gen, B, T, N, sparse)
    lengths = torch.tensor([T, max(1, T - 1), max(1, T - 2), 1]) if ragged else None
    post = method(log_init, log_trans, factors, lengths)
    paths, best_lp = viterbi(log_init, log_trans, factors, lengths)
    for b in range(B):
        n = T if lengths is None else int(lengths[b])
        logz, gamma, xi, best, best_ref = brute_force(log_init, log_trans[b], factors[b], n)
        if not torch.isfinite(logz):
            assert post.log_likelihood[b] == -float("inf")
            continue
        torch.testing.assert_close(post.log_likelihood[b], logz, rtol=1e-10, atol=1e-10)
        torch.testing.assert_close(post.gamma[b, :n], gamma, rtol=1e-9, atol=1e-10)
        assert torch.all(post.gamma[b, n:] == 0)
        torch.testing.assert_close(post.xi[b], xi, rtol=1e-9, atol=1e-10)
        assert tuple(paths[b, :n].tolist()) == best
        assert torch.all(paths[b, n:] == -1)
        torch.testing.assert_close(best_lp[b], best_ref, rtol=1e-10, atol=1e-10)


def sequential_log_space(log_init, log_trans, factors):
    """A plain textbook log-space forward-backward of one sequence (independent reference)."""
    T, N = factors.shape
    la = torch.empty(T, N, dtype=DT)
    la[0] = log_init + factors[0]
    for t in range(1, T):
        la[t] = torch.logsumexp(la[t - 1][:, None] + log_trans, 0) + factors[t]
    lb = torch.zeros(T, N, dtype=DT)
    for t in range(T - 2, -1, -1):
        lb[t] = torch.logsumexp(log_trans + (factors[t + 1] + lb[t + 1])[None, :], 1)
    logz = torch.logsumexp(la[-1], 0)
    gamma = torch.exp(la + lb - logz)
    lxi = la[:-1, :, None] + log_trans[None] + (factors[1:] + lb[1:])[:, None, :] - logz
    return logz, gamma, torch.exp(lxi).sum(0)


def sharp_emissions(demo_xy, N, gen):
    """Full-covariance Gaussian emissions fitted to equal time segments, made sharp."""
    x = torch.as_tensor(demo_xy, dtype=DT)
    T = x.shape[0]
    seg = torch.div(torch.arange(T) * N, T, rounding_mode="floor")
    means = torch.stack([x[seg == i].mean(0) for i in range(N)])
    covs = torch.stack([torch.cov(x[seg == i].T) + 1e-8 * torch.eye(x.shape[1]) for i in range(N)])
    return mvn_log_prob(x[:, None, :], means[None], covs[None])


def left_to_right(N, stay=0.97):
    A = torch.zeros(N, N, dtype=DT)
    for i in range(N):
        A[i, i] = stay if i < N - 1 else 1.0
        if i < N - 1:
            A[i, i + 1] = 1 - stay
    log_init = torch.full((N,), -float("inf"), dtype=DT)
    log_init[0] = 0
    return log_init, A.log()


@pytest.mark.parametrize("source", ["lasa", "navigation"])
def test_long_sequences_match_sequential_log_space(source, navigation):
    if source == "lasa":
        from phmm_pyro.data import load_lasa

        demos = load_lasa(["GShape", "Sine"])
        seqs = [np.column_stack([d.t, d.xy * 1000]) for d in list(demos)[:4]]
    else:
        from phmm_pyro.invariants import InvariantEncoder

        enc = InvariantEncoder("heading")
        seqs = []
        for d in list(navigation)[::40]:
            z = enc.encode(d.t, d.xy)
            seqs.append(np.column_stack([d.t, z.values]))
    gen = torch.Generator().manual_seed(0)
    N = 8
    log_init, log_trans = left_to_right(N)
    factors = [sharp_emissions(s, N, gen) for s in seqs]
    T = max(f.shape[0] for f in factors)
    lengths = torch.tensor([f.shape[0] for f in factors])
    padded = torch.zeros(len(factors), T, N, dtype=DT)
    for b, f in enumerate(factors):
        padded[b, : f.shape[0]] = f
    spread = max(float(f.max() - f.min()) for f in factors)
    assert spread > 100  # sharp: per-step log factors span hundreds of nats
    fast = forward_backward(log_init, log_trans, padded, lengths)
    fast_torch = forward_backward(log_init, log_trans, padded, lengths, backend="torch")
    pyro_post = posteriors_discrete_hmm(log_init, log_trans, padded, lengths)
    for b, f in enumerate(factors):
        n = f.shape[0]
        logz, gamma, xi = sequential_log_space(log_init, log_trans, f)
        assert torch.isfinite(logz)
        for post in (fast, fast_torch, pyro_post):
            torch.testing.assert_close(post.log_likelihood[b], logz, rtol=1e-10, atol=1e-8)
            torch.testing.assert_close(post.gamma[b, :n], gamma, rtol=1e-6, atol=1e-8)
            torch.testing.assert_close(post.xi[b], xi, rtol=1e-6, atol=1e-6)
            torch.testing.assert_close(post.gamma[b, :n].sum(-1), torch.ones(n, dtype=DT),
                                       rtol=0, atol=1e-9)


def test_impossible_sequence_is_minus_inf_not_nan():
    log_init, log_trans = left_to_right(3)
    factors = torch.zeros(2, 4, 3, dtype=DT)
    factors[0, 2] = -float("inf")  # no state can emit step 2
    for backend in ("numpy", "torch"):
        post = forward_backward(log_init, log_trans, factors, backend=backend)
        assert post.log_likelihood[0] == -float("inf")
        assert torch.isfinite(post.log_likelihood[1])
        assert not torch.isnan(post.gamma).any() and not torch.isnan(post.xi).any()


def test_shape_errors():
    with pytest.raises(ValueError, match=r"log_trans of shape \(3, 3\)"):
        forward_backward(torch.zeros(3), torch.zeros(3, 4), torch.zeros(1, 5, 3))
    with pytest.raises(ValueError, match="lengths must lie"):
        forward_backward(torch.zeros(3), torch.zeros(3, 3), torch.zeros(1, 5, 3), torch.tensor([6]))


# Gaussian conditioning --------------------------------------------------------------------------


def random_spd(gen, D):
    a = torch.randn(D, D, generator=gen, dtype=DT)
    return a @ a.T + 0.5 * torch.eye(D, dtype=DT)


@settings(max_examples=25, deadline=None)
@given(D=st.integers(2, 5), seed=st.integers(0, 10_000), data=st.data())
def test_gmr_one_component_equals_closed_form(D, seed, data):
    gen = torch.Generator().manual_seed(seed)
    perm = data.draw(st.permutations(range(D)))
    n_in = data.draw(st.integers(1, D - 1))
    i, o = list(perm[:n_in]), list(perm[n_in:])
    mu = torch.randn(D, generator=gen, dtype=DT)
    S = random_spd(gen, D)
    x = torch.randn(3, n_in, generator=gen, dtype=DT)
    res = gmr(torch.ones(1, dtype=DT), mu[None], S[None], i, o, x)
    # Closed form via the precision matrix (a different route from the Schur complement).
    P = torch.linalg.inv(S)
    P_oo, P_oi = P[o][:, o], P[o][:, i]
    cov = torch.linalg.inv(P_oo)
    mean = mu[o][None] - (cov @ P_oi @ (x - mu[i][None]).T).T
    torch.testing.assert_close(res.mean, mean, rtol=1e-9, atol=1e-10)
    torch.testing.assert_close(res.cov, cov.expand(3, -1, -1), rtol=1e-9, atol=1e-10)
    torch.testing.assert_close(res.responsibilities, torch.ones(3, 1, dtype=DT))


def test_gmr_mixture_moments_match_monte_carlo():
    gen = torch.Generator().manual_seed(3)
    K, D = 3, 3
    w = torch.tensor([0.2, 0.5, 0.3], dtype=DT)
    mu = torch.randn(K, D, generator=gen, dtype=DT)
    S = torch.stack([random_spd(gen, D) for _ in range(K)])
    x_in = torch.tensor([[0.3]], dtype=DT)
    res = gmr(w, mu, S, [0], [1, 2], x_in)
    # Exact reference: the conditional is itself a mixture of the conditioned components.
    cm, cc, lm = gaussian_condition(mu, S, [0], [1, 2], x_in)
    h = torch.softmax(torch.log(w) + lm[0], 0)
    mean = (h[:, None] * cm[0]).sum(0)
    cov = sum(h[k] * (cc[k] + torch.outer(cm[0, k] - mean, cm[0, k] - mean)) for k in range(K))
    torch.testing.assert_close(res.mean[0], mean)
    torch.testing.assert_close(res.cov[0], cov)
    torch.testing.assert_close(res.responsibilities[0], h)


def test_mvn_log_prob_matches_torch():
    gen = torch.Generator().manual_seed(5)
    S = random_spd(gen, 4)
    mu = torch.randn(4, generator=gen, dtype=DT)
    x = torch.randn(10, 4, generator=gen, dtype=DT)
    ref = torch.distributions.MultivariateNormal(mu, S).log_prob(x)
    torch.testing.assert_close(mvn_log_prob(x, mu, S), ref)
    with pytest.raises(ValueError, match="not positive definite"):
        mvn_log_prob(x, mu, -S)


@pytest.mark.parametrize("backend", ["numpy", "torch"])
def test_underflowing_steps_stay_exact(backend):
    """A sequence far from every state the chain can be in: the scaled forward mass
    underflows (~1e-300); the step is rescaled in log space and the sequence's posteriors
    are recomputed in log space, so everything still equals the textbook recursion."""
    N, T = 3, 7
    log_init = torch.tensor([0.0, -math.inf, -math.inf], dtype=DT)
    leave = 1e-152
    A = torch.tensor([[1 - leave, leave, 0], [0, 1 - leave, leave], [0, 0, 1]], dtype=DT)
    factors = torch.full((2, T, N), -800.0, dtype=DT)
    factors[:, :4, 0] = 0.0
    factors[:, 4:, 2] = 0.0  # jumps to state 2 after 4 steps: probability ~1e-304
    factors[1] = 3 * torch.randn(T, N, generator=torch.Generator().manual_seed(1), dtype=DT)
    lengths = torch.tensor([T, T - 1])
    post = forward_backward(log_init, A.log(), factors, lengths, backend=backend)
    for b in range(2):
        n = int(lengths[b])
        logz, gamma, xi = sequential_log_space(log_init, A.log(), factors[b, :n])
        torch.testing.assert_close(post.log_likelihood[b], logz, rtol=1e-12, atol=1e-9)
        torch.testing.assert_close(post.gamma[b, :n], gamma, rtol=1e-9, atol=1e-12)
        torch.testing.assert_close(post.xi[b], xi, rtol=1e-9, atol=1e-12)
    only_ll = forward_backward(log_init, A.log(), factors, lengths, backend=backend,
                               posteriors=False)
    torch.testing.assert_close(only_ll.log_likelihood, post.log_likelihood)
    assert only_ll.gamma is None


def test_gmr_mean_only_and_per_query_weights():
    from phmm_pyro.ops import gmr

    rng = np.random.default_rng(3)
    K, D = 4, 7
    A = rng.normal(size=(K, D, D))
    covs = torch.as_tensor(A @ A.transpose(0, 2, 1) + 0.5 * np.eye(D))
    means = torch.as_tensor(rng.normal(size=(K, D)))
    w = torch.as_tensor(rng.dirichlet(np.ones(K)))
    x = torch.as_tensor(rng.normal(size=(9, 3)))
    ref = gmr(w, means, covs, [4, 5, 6], [0, 1, 2, 3], x)
    mean_only = gmr(w, means, covs, [4, 5, 6], [0, 1, 2, 3], x, with_cov=False)
    assert mean_only.cov is None
    torch.testing.assert_close(mean_only.mean, ref.mean)
    # Per-query weights: each row its own mixture, the same as gmr with that row's weights.
    wq = torch.as_tensor(rng.dirichlet(np.ones(K), size=9))
    many = gmr(wq, means, covs, [4, 5, 6], [0, 1, 2, 3], x)
    for m in range(9):
        one = gmr(wq[m], means, covs, [4, 5, 6], [0, 1, 2, 3], x[m])
        torch.testing.assert_close(many.mean[m], one.mean, rtol=1e-12, atol=1e-12)
        torch.testing.assert_close(many.cov[m], one.cov, rtol=1e-12, atol=1e-12)


def test_gmr_with_precomputed_tables_equals_gmr_and_keeps_the_input_gradient():
    """condition_tables (the input-independent part, computed once per fitted model) gives
    the same GMR as computing everything per query, in NumPy and torch, and the gradient
    with respect to the input still flows (the PHMM's theta)."""
    from phmm_pyro.ops import gmr
    from phmm_pyro.ops.gaussian import condition_tables

    rng = np.random.default_rng(6)
    K, D = 5, 6
    A = rng.normal(size=(K, D, D))
    covs_np = A @ A.transpose(0, 2, 1) + 0.5 * np.eye(D)
    means_np = rng.normal(size=(K, D))
    w_np = rng.dirichlet(np.ones(K))
    x_np = rng.normal(size=(4, 2))
    ins, outs = [4, 1], [0, 2, 3, 5]
    for means, covs, w, x in ((means_np, covs_np, w_np, x_np),
                              tuple(map(torch.as_tensor, (means_np, covs_np, w_np, x_np)))):
        for with_cov in (True, False):
            tables = condition_tables(means, covs, ins, outs, with_cov=with_cov)
            ref = gmr(w, means, covs, ins, outs, x, with_cov=with_cov)
            got = gmr(w, means, covs, ins, outs, x, with_cov=with_cov, tables=tables)
            np.testing.assert_allclose(np.asarray(got.mean), np.asarray(ref.mean), rtol=1e-13)
            if with_cov:
                np.testing.assert_allclose(np.asarray(got.cov), np.asarray(ref.cov),
                                           rtol=1e-13, atol=1e-13)
    tables = condition_tables(torch.as_tensor(means_np), torch.as_tensor(covs_np), ins, outs,
                              with_cov=False)
    with pytest.raises(ValueError, match="no conditional covariances"):
        gmr(torch.as_tensor(w_np), None, None, ins, outs, torch.as_tensor(x_np), tables=tables)
    x = torch.as_tensor(x_np).requires_grad_()
    assert torch.autograd.gradcheck(
        lambda x: gmr(torch.as_tensor(w_np), None, None, ins, outs, x, with_cov=False,
                      tables=tables).mean, (x,))


def test_gmr_is_differentiable():
    from phmm_pyro.ops import gmr

    rng = np.random.default_rng(4)
    K, D = 3, 3
    A = rng.normal(size=(K, D, D))
    covs = torch.as_tensor(A @ A.transpose(0, 2, 1) + 0.5 * np.eye(D)).requires_grad_()
    means = torch.as_tensor(rng.normal(size=(K, D))).requires_grad_()
    w = torch.as_tensor(rng.dirichlet(np.ones(K))).requires_grad_()
    x = torch.as_tensor(rng.normal(size=(5, 1))).requires_grad_()

    def f(w, means, covs, x):
        r = gmr(w, means, 0.5 * (covs + covs.transpose(-1, -2)), [0], [1, 2], x)
        return r.mean, r.cov

    assert torch.autograd.gradcheck(f, (w, means, covs, x))


def test_mvn_log_prob_batched_solve_equals_expanded():
    from phmm_pyro.ops import gaussian_weights, mvn_log_prob, quadratic_features

    rng = np.random.default_rng(5)
    K, D, M = 4, 3, 6
    A = rng.normal(size=(K, D, D))
    covs = torch.as_tensor(A @ A.transpose(0, 2, 1) + 0.5 * np.eye(D))
    means = torch.as_tensor(rng.normal(size=(K, D)))
    x = torch.as_tensor(rng.normal(size=(M, 1, D)))
    ref = torch.distributions.MultivariateNormal(means, covs).log_prob(x)  # (M, K)
    torch.testing.assert_close(mvn_log_prob(x, means, covs), ref, rtol=1e-12, atol=1e-12)
    # Through the quadratic features, about a shift, NumPy and torch alike.
    shift = torch.as_tensor(rng.normal(size=D))
    W = gaussian_weights(means, covs, shift)  # (K, Q)
    phi = quadratic_features(x[:, 0] - shift)  # (M, Q)
    torch.testing.assert_close(phi @ W.T, ref, rtol=1e-10, atol=1e-10)
    phi_np = quadratic_features((x[:, 0] - shift).numpy())
    np.testing.assert_allclose(phi_np @ W.numpy().T, ref.numpy(), rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("lib", ["numpy", "torch"])
def test_filter_step_equals_the_dense_log_space_step(lib):
    from phmm_pyro.ops import filter_start, filter_step, stay_to_transition

    rng = np.random.default_rng(6)
    B, N, T = 3, 5, 12
    stay = rng.uniform(0.3, 0.95, size=(B, N))
    A = stay_to_transition(stay)  # (B, N, N), banded
    factors = rng.normal(size=(B, T, N)) * 5
    la_ref = np.where(np.arange(N) == 0, 0.0, -np.inf) + factors[:, 0]
    conv = (lambda a: a) if lib == "numpy" else torch.as_tensor
    la = filter_start(conv(factors[:, 0]))
    with np.errstate(divide="ignore"):
        logA = np.log(A)
    for t in range(1, T):
        la_ref = np.logaddexp.reduce(la_ref[:, :, None] + logA, axis=1) + factors[:, t]
        la = filter_step(la, conv(np.log(stay)), conv(np.log1p(-stay[:, :-1])),
                         conv(factors[:, t]))
        np.testing.assert_allclose(np.asarray(la), la_ref, rtol=1e-12, atol=1e-12)


def test_chain_durations_and_transitions():
    from phmm_pyro.ops import (
        expected_state_durations,
        expected_steps,
        remaining_steps,
        stay_of,
        stay_to_transition,
    )

    stay = np.array([0.5, 0.75, 0.9])
    A = stay_to_transition(stay, end_state=True)
    np.testing.assert_allclose(A, [[0.5, 0.5, 0], [0, 0.75, 0.25], [0, 0, 0.9]])
    np.testing.assert_allclose(stay_to_transition(stay, end_state=False)[-1], [0, 0, 1])
    np.testing.assert_allclose(stay_of(A), stay)
    torch.testing.assert_close(stay_to_transition(torch.as_tensor(stay)), torch.as_tensor(A))
    np.testing.assert_allclose(expected_state_durations(stay), [2, 4, 10])
    assert expected_steps(stay) == pytest.approx(16)
    assert expected_steps(stay, end_state=False) == pytest.approx(7)
    # Remaining after this sample: the rest of this state's stay, then the later states'.
    np.testing.assert_allclose(remaining_steps(stay), [1 + 14, 3 + 10, 9])
    torch.testing.assert_close(remaining_steps(torch.as_tensor(stay)),
                               torch.as_tensor([15.0, 13.0, 9.0], dtype=torch.float64))
    # Gradients through log(A) (whose forbidden entries are -inf) stay finite.
    st = torch.tensor([0.5, 0.75, 0.9], dtype=torch.float64, requires_grad=True)
    x = torch.randn(3, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    torch.logsumexp(torch.log(stay_to_transition(st, end_state=False)) + x, -1).sum().backward()
    assert torch.isfinite(st.grad).all() and st.grad[:2].abs().min() > 0
    # Monte Carlo: a geometric stay per state (the exit after the last included).
    rng = np.random.default_rng(0)
    lengths = sum(rng.geometric(1 - a, size=200_000) for a in stay)
    assert lengths.mean() == pytest.approx(16, rel=0.01)


@pytest.mark.parametrize("backend", ["numpy", "torch"])
def test_underflow_in_one_sequence_leaves_its_neighbours_exact(backend):
    """The left-to-right recursion lays the running sequences' states side by side and
    shifts them by one: a sequence whose scaled mass underflows to zero, between two normal
    ones, must not reach them (forwards or backwards), and is itself recomputed exactly."""
    N, T = 3, 9
    log_init = torch.tensor([0.0, -math.inf, -math.inf], dtype=DT)
    leave = 1e-152
    A = torch.tensor([[1 - leave, leave, 0], [0, 1 - leave, leave], [0, 0, 1]], dtype=DT)
    gen = torch.Generator().manual_seed(2)
    factors = 2 * torch.randn(3, T, N, generator=gen, dtype=DT)
    factors[1] = -800.0  # exp(-800) is 0 in float64: the scaled mass is exactly zero
    factors[1, :4, 0] = 0.0
    factors[1, 4:, 2] = 0.0
    lengths = torch.tensor([T, T - 1, T - 2])
    post = forward_backward(log_init, A.log(), factors, lengths, backend=backend)
    for b in range(3):
        n = int(lengths[b])
        logz, gamma, xi = sequential_log_space(log_init, A.log(), factors[b, :n])
        assert torch.isfinite(logz)
        torch.testing.assert_close(post.log_likelihood[b], logz, rtol=1e-12, atol=1e-9)
        torch.testing.assert_close(post.gamma[b, :n], gamma, rtol=1e-9, atol=1e-12)
        torch.testing.assert_close(post.xi[b], xi, rtol=1e-9, atol=1e-12)


def test_numpy_logsumexp_over_eight_states_is_the_reduce_bit_for_bit():
    """The halvings path for a last axis of 8 (the online forward variable) gives exactly
    what NumPy's reduce gives: same maximum, same pairwise order of the sum, -inf rows."""
    from phmm_pyro.ops.backend import FLOOR, logaddexp, logsumexp

    def reduce_lse(a):
        m = np.maximum.reduce(a, axis=-1, keepdims=True)
        finite = np.isfinite(m)
        m = np.where(finite, m, 0.0)
        out = m + np.log(np.add.reduce(np.exp(np.fmax(a - m, FLOOR)), axis=-1, keepdims=True))
        out[~finite] = -np.inf
        return out

    rng = np.random.default_rng(0)
    for k in range(300):
        shape = [(7, 64, 8), (64, 8), (8,), (3, 5, 8)][k % 4]
        a = rng.standard_normal(shape) * [1e-3, 1.0, 50.0, 1e3, 1e5][k % 5]
        a[a < -1500] = -np.inf
        if k % 7 == 0:
            a[..., 3:] = -np.inf
        if k % 11 == 0:
            a[...] = -np.inf
        for axis in (-1, a.ndim - 1):
            np.testing.assert_array_equal(logsumexp(a, axis, keepdims=True), reduce_lse(a))
            np.testing.assert_array_equal(logsumexp(a, axis), reduce_lse(a)[..., 0])
    # a strided first argument: the same values as its contiguous copy
    x = rng.standard_normal((7, 64, 8)) * 50
    y = rng.standard_normal((7, 64, 7)) * 50
    np.testing.assert_array_equal(logaddexp(x[..., 1:], y), logaddexp(x[..., 1:].copy(), y))
