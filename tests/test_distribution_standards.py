"""``TimeBasedHMMDistribution`` held to ``pyro.distributions``' standards (issue 19): shapes
over batch shapes, ``expand``, ``arg_constraints`` / ``support`` / validation, ``sample`` /
``log_prob`` consistency, ``mean`` / ``variance`` against Monte Carlo and brute-force state
marginals, ``filter`` on prefixes against ``ops.hmm.forward_backward``, ragged ``lengths=``
through ``TimeBasedHMM.distribution``.

Filtering on prefixes of a ``duration=T`` distribution against a dense forward pass is also in
``tests/test_thmm.py::test_filter_takes_any_prefix_whatever_the_duration``.
"""

import itertools
import warnings

import numpy as np
import pyro
import pytest
import torch

from phmm_pyro import TimeBasedHMM
from phmm_pyro.distributions import TimeBasedHMMDistribution
from phmm_pyro.models import ConvergenceWarning
from phmm_pyro.ops import mvn_log_prob
from phmm_pyro.ops.hmm import forward_backward
from phmm_pyro.ops.thmm import THMMParams

DT = torch.float64
N, K, D = 3, 2, 2


def random_params(batch_shape=(), seed=0, N=N, K=K, D=D) -> THMMParams:
    """A left-to-right tHMM with an end state per batch element (stays in [0.5, 0.9])."""
    g = torch.Generator().manual_seed(seed)
    stay = 0.5 + 0.4 * torch.rand(*batch_shape, N, generator=g, dtype=DT)
    trans = torch.diag_embed(stay) + torch.diag_embed(1 - stay[..., :-1], offset=1)
    weights = torch.rand(*batch_shape, N, K, generator=g, dtype=DT) + 0.2
    weights = weights / weights.sum(-1, keepdim=True)
    means = 2.0 * torch.randn(*batch_shape, N, K, D, generator=g, dtype=DT)
    a = torch.randn(*batch_shape, N, K, D, D, generator=g, dtype=DT)
    covs = 0.3 * a @ a.transpose(-1, -2) + 0.2 * torch.eye(D, dtype=DT)
    return THMMParams(trans, weights, means, covs)


def emissions(p: THMMParams, x):
    """log sum_k w_ik N(x_t | mu_ik, S_ik), (T, N), for one model and one sequence."""
    return torch.logsumexp(torch.log(p.weights)[None] + mvn_log_prob(
        x[:, None, None, :], p.means[None], p.covs[None]), -1)


# Shapes, expand, constraints --------------------------------------------------------------


@pytest.mark.parametrize("batch_shape", [(), (3,), (2, 3)])
def test_shapes_over_batch_shapes(batch_shape):
    T = 7
    d = TimeBasedHMMDistribution(random_params(batch_shape), duration=T)
    assert d.batch_shape == batch_shape and d.event_shape == (T, D)
    torch.manual_seed(0)
    for sample_shape in [(), (4,), (2, 1)]:
        x = d.sample(sample_shape)
        assert x.shape == (*sample_shape, *batch_shape, T, D)
        assert bool(d.support.check(x).all())
        lp = d.log_prob(x)
        assert lp.shape == (*sample_shape, *batch_shape) and torch.isfinite(lp).all()
    assert d.mean.shape == d.variance.shape == (*batch_shape, T, D)
    assert bool((d.variance > 0).all())
    m = d.state_marginals()
    assert m.shape == (*batch_shape, T, N)
    torch.testing.assert_close(m.sum(-1), torch.ones(*batch_shape, T, dtype=DT))
    # Without duration: event_shape (1, D) and log_prob takes any T.
    free = TimeBasedHMMDistribution(random_params(batch_shape))
    assert free.event_shape == (1, D) and free.batch_shape == batch_shape
    torch.testing.assert_close(free.log_prob(x), d.log_prob(x))
    with pytest.raises(ValueError, match="duration=T"):
        _ = free.mean


@pytest.mark.parametrize("batch_shape,new_shape", [((), (4,)), ((3,), (2, 3)),
                                                   ((2, 3), (5, 2, 3))])
def test_expand(batch_shape, new_shape):
    d = TimeBasedHMMDistribution(random_params(batch_shape), duration=6)
    e = d.expand(new_shape)
    assert e.batch_shape == new_shape and e.event_shape == d.event_shape
    assert e.duration == d.duration and e.end_state == d.end_state
    torch.manual_seed(1)
    x = e.sample()
    assert x.shape == (*new_shape, 6, D)
    torch.testing.assert_close(e.log_prob(x), d.log_prob(x), rtol=1e-12, atol=0)
    torch.testing.assert_close(e.mean, d.mean.expand(*new_shape, 6, D))
    for flag in (True, False):
        v = TimeBasedHMMDistribution(random_params(batch_shape), validate_args=flag)
        assert v.expand(new_shape)._validate_args is flag
        assert v.to("cpu")._validate_args is flag


def test_arg_constraints_and_support_hold_on_valid_parameters():
    for end_state in (True, False):
        p = random_params((2,))
        if not end_state:  # the last state absorbing: its row sums to one
            p = p._replace(trans=p.trans.clone())
            p.trans[..., -1, -1] = 1.0
        d = TimeBasedHMMDistribution(p, end_state=end_state, duration=5,
                                     validate_args=True)
        assert set(d.arg_constraints) == {"trans", "weights", "means", "covs"}
        for name, c in d.arg_constraints.items():
            assert bool(c.check(getattr(d, name)).all()), name
    # Without an end state the last row must sum to one.
    with pytest.raises(ValueError, match="trans"):
        TimeBasedHMMDistribution(random_params(), end_state=False, validate_args=True)


def bad_parameters():
    p = random_params()
    tr = p.trans.clone()
    tr[0, 1] += 0.2  # row 1 sums to 1.2
    neg = p.covs.clone()
    neg[1, 0] = -neg[1, 0]
    mu = p.means.clone()
    mu[0, 0, 0] = float("nan")
    return [("trans", p._replace(trans=tr)), ("weights", p._replace(weights=p.weights * 2)),
            ("covs", p._replace(covs=neg)), ("means", p._replace(means=mu))]


@pytest.mark.parametrize("name,params", bad_parameters(), ids=lambda v: v
                         if isinstance(v, str) else "")
def test_parameters_off_their_constraint_are_refused(name, params):
    with pytest.raises(ValueError, match=f"parameter {name} .*constraint"):
        TimeBasedHMMDistribution(params, duration=5, validate_args=True)
    # validate_args=False skips the checks, as for every torch distribution.
    TimeBasedHMMDistribution(params, duration=5, validate_args=False)


@pytest.mark.parametrize("validate", [True, False])
def test_bad_values_are_refused(validate):
    d = TimeBasedHMMDistribution(random_params((3,)), duration=6, validate_args=validate)
    torch.manual_seed(2)
    x = d.sample()
    for bad_value in (float("nan"), float("inf")):
        y = x.clone()
        y[1, 4, 0] = bad_value
        with pytest.raises(ValueError, match="value has NaN or infinite entries"):
            d.log_prob(y)
        with pytest.raises(ValueError, match="value has NaN or infinite entries"):
            d.filter(y[..., :5, :])
        with pyro.validation_enabled(False):  # never a silent NaN
            with pytest.raises(ValueError, match="value has NaN or infinite"):
                d.log_prob(y)
    with pytest.raises(ValueError, match="expected value of shape"):
        d.log_prob(x[..., :1])  # wrong D
    with pytest.raises(ValueError, match="expected value with T=6"):
        d.log_prob(x[..., :5, :])
    if validate:
        with pytest.raises(ValueError, match="value's batch dimensions"):
            d.log_prob(torch.zeros(4, 6, D, dtype=DT))


def test_padding_past_lengths_may_hold_nan():
    p = random_params((2,))
    d = TimeBasedHMMDistribution(p, duration=9)
    torch.manual_seed(3)
    x = d.sample()
    padded = x.clone()
    padded[0, 6:] = float("nan")
    ragged = TimeBasedHMMDistribution(p, duration=9, lengths=torch.tensor([6, 9]))
    lp = ragged.log_prob(padded)
    ref = [TimeBasedHMMDistribution(p.index(0)).log_prob(x[0, :6]),
           TimeBasedHMMDistribution(p.index(1)).log_prob(x[1])]
    torch.testing.assert_close(lp, torch.stack(ref), rtol=1e-12, atol=0)


# sample / log_prob / mean / variance -------------------------------------------------------


def test_state_marginals_equal_brute_force():
    """P(s_t = i) of paths from state 1 that leave the last state after sample T, by
    enumerating every left-to-right path."""
    p, T = random_params(), 6
    d = TimeBasedHMMDistribution(p, duration=T)
    A = p.trans
    ref = torch.zeros(T, N, dtype=DT)
    for path in itertools.product(range(N), repeat=T):
        if path[0] != 0 or path[-1] != N - 1:
            continue
        if any(b not in (a, a + 1) for a, b in zip(path, path[1:], strict=False)):
            continue
        w = torch.prod(torch.stack([A[a, b] for a, b in zip(path, path[1:],
                                                                   strict=False)]))
        w = w * (1 - A[N - 1, N - 1])
        ref[torch.arange(T), torch.tensor(path)] += w
    torch.testing.assert_close(d.state_marginals(), ref / ref.sum(-1, keepdim=True),
                               rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("batch_shape", [(), (2,)])
def test_monte_carlo_mean_and_variance(batch_shape):
    """The sample mean and variance of 20000 draws lie within 5 standard errors (estimated
    from the draws themselves) of ``mean`` and ``variance``, at every step and dimension."""
    S, T = 20000, 8
    d = TimeBasedHMMDistribution(random_params(batch_shape, seed=4), duration=T)
    torch.manual_seed(5)
    x = d.sample((S,))
    assert torch.isfinite(d.log_prob(x[:200])).all()
    mc_mean, mc_var = x.mean(0), x.var(0)
    se_mean = (mc_var / S).sqrt()
    m4 = ((x - mc_mean) ** 4).mean(0)
    se_var = ((m4 - mc_var ** 2) / S).sqrt()
    assert bool(((mc_mean - d.mean).abs() < 5 * se_mean).all()), \
        float(((mc_mean - d.mean).abs() / se_mean).max())
    assert bool(((mc_var - d.variance).abs() < 5 * se_var).all()), \
        float(((mc_var - d.variance).abs() / se_var).max())


def test_log_prob_is_the_likelihood_of_its_samples():
    """Samples score higher under their own model than under a shifted one, on average."""
    p = random_params((), seed=6)
    d = TimeBasedHMMDistribution(p, duration=10)
    shifted = TimeBasedHMMDistribution(p._replace(means=p.means + 3.0), duration=10)
    torch.manual_seed(7)
    x = d.sample((500,))
    assert float((d.log_prob(x) - shifted.log_prob(x)).mean()) > 0


# filter on prefixes --------------------------------------------------------------------------


@pytest.mark.parametrize("batch_shape", [(), (2,)])
def test_filter_on_prefixes_equals_the_reference_recursion(batch_shape):
    """``filter`` on prefixes of 1, 10 and T-1 samples of a duration-T distribution equals
    the last smoothed posterior of :func:`ops.hmm.forward_backward` on the prefix (no exit
    factor: the prefix goes on), built from dense emissions."""
    T = 30
    p = random_params(batch_shape, seed=8)
    d = TimeBasedHMMDistribution(p, duration=T)
    torch.manual_seed(9)
    x = d.sample()
    flat_p = THMMParams(*(q.reshape(-1, *q.shape[len(batch_shape):]) for q in p))
    flat_x = x.reshape(-1, T, D)
    log_init = torch.full((N,), -torch.inf, dtype=DT)
    log_init[0] = 0.0
    for t in (1, 10, T - 1):
        got = d.filter(x[..., :t, :])
        assert got.batch_shape == batch_shape
        steps = d.filter(x[..., :t, :], every_step=True)
        assert steps.shape == (*batch_shape, t, N)
        for b in range(flat_x.shape[0]):
            pb = flat_p.index(b)
            emis = emissions(pb, flat_x[b, :t])
            ref = forward_backward(log_init, torch.log(pb.trans), emis[None]).gamma[0, -1]
            torch.testing.assert_close(got.probs.reshape(-1, N)[b], ref, rtol=1e-9,
                                       atol=1e-12)
            torch.testing.assert_close(steps.reshape(-1, t, N)[b, -1], ref, rtol=1e-9,
                                       atol=1e-12)


# lengths= through the estimator -------------------------------------------------------------


def test_lengths_through_the_estimator_distribution():
    rng = np.random.default_rng(0)
    seqs = []
    for n in (40, 55, 47):
        t = np.arange(n) * 0.1
        seqs.append(np.column_stack([t, np.sin(t) + 0.05 * rng.standard_normal(n)]))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        model = TimeBasedHMM(n_states=3, max_iter=20).fit(seqs)
    xs = [model.transform(s) for s in seqs]
    T = max(len(x) for x in xs)
    padded = torch.zeros(len(xs), T, xs[0].shape[1], dtype=DT)
    for i, x in enumerate(xs):
        padded[i, :len(x)] = x
    lengths = torch.tensor([len(x) for x in xs])
    lp = model.distribution(duration=T, lengths=lengths).log_prob(padded)
    torch.testing.assert_close(lp, torch.as_tensor(model.score_samples(seqs), dtype=DT),
                               rtol=1e-9, atol=1e-9)
