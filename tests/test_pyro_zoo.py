"""The model zoo on Pyro: the tHMM as a pyro.distributions HMM (log_prob, sample, filter),
the Pyro E-step backend, and the models as Pyro programs."""

import math
import warnings

import numpy as np
import pytest
import torch

from phmm_pyro import TimeBasedHMM
from phmm_pyro.data import load_lasa
from phmm_pyro.distributions import TimeBasedHMMDistribution
from phmm_pyro.invariants import InvariantEncoder
from phmm_pyro.models import ConvergenceWarning, THMMParams
from phmm_pyro.ops import forward_backward, mvn_log_prob


def nav_sequences(navigation, primitive, n=None):
    enc = InvariantEncoder("heading")
    out = [np.column_stack([d.t, enc.encode(d.t, d.xy).values])
           for d in navigation.by_primitive(primitive)]
    return out[:n]


def lasa_sequences(shape, subsample=5):
    data = load_lasa([shape], subsample=subsample)
    return [np.column_stack([d.t, d.xy * 100]) for d in data.by_primitive(shape)]


def quiet_fit(model, seqs):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        return model.fit(seqs)


@pytest.fixture(scope="module")
def nav_model(navigation):
    seqs = nav_sequences(navigation, "go behind the box left")
    return quiet_fit(TimeBasedHMM(n_states=6, max_iter=20), seqs), seqs


@pytest.fixture(scope="module")
def lasa_model():
    seqs = lasa_sequences("GShape")
    return quiet_fit(TimeBasedHMM(n_states=6, time_axis="phase", max_iter=20), seqs), seqs


def small_params(N=3, K=1, D=2, stays=(0.8, 0.9, 0.7)):
    trans = torch.zeros(N, N)
    for i, a in enumerate(stays):
        trans[i, i] = a
        if i + 1 < N:
            trans[i, i + 1] = 1 - a
    means = torch.arange(N * K * D, dtype=torch.float64).reshape(N, K, D) * 1.5
    covs = torch.eye(D).expand(N, K, D, D) * 0.3
    return THMMParams(trans, torch.full((N, K), 1.0 / K), means, covs)


# The distribution ---------------------------------------------------------------------------


@pytest.mark.parametrize("which", ["nav", "lasa"])
def test_log_prob_equals_score(which, nav_model, lasa_model):
    model, seqs = nav_model if which == "nav" else lasa_model
    for s in seqs[:4]:
        x = model.transform(s)
        d = model.distribution(duration=x.shape[0])
        assert d.event_shape == (x.shape[0], 1 + model.n_features_in_)
        assert float(d.log_prob(x)) == pytest.approx(model.score(s), rel=1e-10)
        # Without duration the same distribution scores any length (Pyro's convention).
        assert float(model.distribution().log_prob(x)) == pytest.approx(model.score(s),
                                                                        rel=1e-10)


def test_log_prob_ragged_batch_by_lengths(nav_model):
    model, seqs = nav_model
    xs = [model.transform(s) for s in seqs[:5]]
    T = max(len(x) for x in xs)
    pad = torch.zeros(len(xs), T, xs[0].shape[1])
    for i, x in enumerate(xs):
        pad[i, :len(x)] = x
    lengths = torch.tensor([len(x) for x in xs])
    d = TimeBasedHMMDistribution(model.params_, duration=T, lengths=lengths)
    np.testing.assert_allclose(d.log_prob(pad).numpy(), model.score_samples(seqs[:5]),
                               rtol=1e-10)


def test_batch_of_models_sample_and_log_prob(nav_model):
    model, seqs = nav_model
    p = model.params_
    other = p._replace(means=p.means + 0.1)
    batch = THMMParams(*(torch.stack([a, b]) for a, b in zip(p, other, strict=True)))
    d = model.distribution(duration=80, params=batch)
    assert d.batch_shape == (2,) and d.event_shape == (80, 1 + model.n_features_in_)
    torch.manual_seed(0)
    x = d.sample()
    assert x.shape == (2, 80, 1 + model.n_features_in_) and torch.isfinite(x).all()
    y = d.sample((3,))
    assert y.shape == (3, 2, 80, 1 + model.n_features_in_)
    lp = d.log_prob(y)
    assert lp.shape == (3, 2) and torch.isfinite(lp).all()
    single = [TimeBasedHMMDistribution(q, duration=80).log_prob(y[:, i])
              for i, q in enumerate((p, other))]
    torch.testing.assert_close(lp, torch.stack(single, 1), rtol=1e-12, atol=0)


def test_sample_shapes_and_bad_input(nav_model):
    model, _ = nav_model
    d = model.distribution(duration=50)
    x = d.sample()
    assert x.shape == (50, 1 + model.n_features_in_) and torch.isfinite(x).all()
    with pytest.raises(ValueError, match="shorter than the 6 states"):
        model.distribution(duration=3)
    with pytest.raises(ValueError, match="expected value with T=50"):
        d.log_prob(torch.zeros(40, 1 + model.n_features_in_))
    with pytest.raises(ValueError, match="draw one sequence"):
        model.distribution().sample((2,))


def test_sampled_state_durations_and_emission_means():
    """Free-length samples: each state's duration is geometric with the model's stay
    probability (mean 1 / (1 - a_ii)); per-state emission means are the model's."""
    torch.manual_seed(1)
    p = small_params()
    d = TimeBasedHMMDistribution(p, end_state=True)
    n = 3000
    durs = np.zeros((n, 3))
    sums = torch.zeros(3, 2)
    counts = torch.zeros(3)
    for i in range(n):
        s, x = d.sample_with_states()
        assert s[0] == 0 and s[-1] == 2 and set(torch.diff(s).tolist()) <= {0, 1}
        durs[i] = torch.bincount(s, minlength=3).numpy()
        sums.index_add_(0, s, x)
        counts += torch.bincount(s, minlength=3)
    stay = np.array([0.8, 0.9, 0.7])
    mean, var = 1 / (1 - stay), stay / (1 - stay) ** 2
    se = np.sqrt(var / n)
    assert np.all(np.abs(durs.mean(0) - mean) < 4 * se), (durs.mean(0), mean)
    emp = sums / counts[:, None]
    se_mu = torch.sqrt(0.3 / counts)[:, None]
    assert (torch.abs(emp - p.means[:, 0]) < 4 * se_mu).all()


def test_fixed_duration_state_occupancy_matches_reference():
    """With duration T the path is conditioned on leaving the last state after sample T:
    the expected occupancy of each state equals the smoothed posteriors of the chain with
    no emissions and the exit factor at T (reference forward-backward)."""
    torch.manual_seed(2)
    p = small_params()
    T = 25
    d = TimeBasedHMMDistribution(p, end_state=True, duration=T)
    n = 20000
    s = d.sample_states((n,))
    assert s.shape == (n, T)
    assert (s[:, 0] == 0).all() and (s[:, -1] == 2).all()
    occ = torch.nn.functional.one_hot(s, 3).double().mean(0)  # (T, N)
    # Reference: the true chain, exit factor on the final step.
    A = p.trans
    L = torch.zeros(1, T, 3)
    L[0, -1] = torch.tensor([-math.inf, -math.inf, math.log(1 - 0.7)])
    A_abs = A.clone()
    A_abs[2, 2] = 1.0
    L[0, :, 2] += math.log(0.7)  # the stay factor on every step in the last state
    ref = forward_backward(torch.log(torch.tensor([1.0, 0, 0])), torch.log(A_abs), L).gamma[0]
    se = torch.sqrt(ref * (1 - ref) / n)
    assert (torch.abs(occ - ref) <= 4 * se + 1e-12).all()


def reference_filter(params, x):
    """Normalised forward variables of the plain sequential recursion of the chain itself
    (the last state's real stay probability a_NN in the matrix, no exit yet)."""
    emis = torch.logsumexp(torch.log(params.weights)[None] + mvn_log_prob(
        x[:, None, None, :], params.means[None], params.covs[None]), -1)  # (T, N)
    N = params.n_states
    A = params.trans
    alpha = torch.zeros(N)
    alpha[0] = 1.0
    alpha = alpha * torch.exp(emis[0] - emis[0].max())
    out = [alpha / alpha.sum()]
    for t in range(1, x.shape[0]):
        a = (out[-1] @ A) * torch.exp(emis[t] - emis[t].max())
        out.append(a / a.sum())
    return torch.stack(out)


@pytest.mark.parametrize("which", ["nav", "lasa"])
def test_filter_equals_reference_forward(which, nav_model, lasa_model):
    model, seqs = nav_model if which == "nav" else lasa_model
    x = model.transform(seqs[1])
    ref = reference_filter(model.params_, x)
    d = model.distribution()
    for t in (5, len(x) // 2, len(x)):
        post = d.filter(x[:t])
        torch.testing.assert_close(post.probs, ref[t - 1], rtol=1e-8, atol=1e-12)
    every = d.filter(x, every_step=True)
    torch.testing.assert_close(every, ref, rtol=1e-8, atol=1e-12)


# The EM engine on Pyro --------------------------------------------------------------------


def _fit_both(seqs_by_model, **hyper):
    from phmm_pyro import fit_thmms

    out = {}
    for backend in ("numpy", "pyro"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)
            out[backend] = fit_thmms(seqs_by_model, n_states=6, max_iter=10, tol=0.0,
                                     backend=backend, **hyper)
    return out["numpy"], out["pyro"]


def _assert_same_fit(a, b):
    for name in a:
        ha, hb = np.array(a[name].history_), np.array(b[name].history_)
        assert len(ha) == len(hb) == 11
        np.testing.assert_allclose(hb, ha, rtol=1e-8, atol=0)
        for pa, pb in zip(a[name].params_, b[name].params_, strict=True):
            torch.testing.assert_close(pb, pa, rtol=1e-6, atol=1e-9)


def test_pyro_backend_equals_numpy_navigation(navigation):
    seqs = {p: nav_sequences(navigation, p, n=8)
            for p in ("go straight", "turn left", "go behind the box right")}
    _assert_same_fit(*_fit_both(seqs, time_axis="phase"))


def test_pyro_backend_equals_numpy_lasa():
    seqs = {s: lasa_sequences(s, subsample=5) for s in ("GShape", "Sine", "Angle")}
    _assert_same_fit(*_fit_both(seqs, time_axis="phase"))


def test_pyro_backend_calls_discrete_hmm_log_prob(navigation, monkeypatch):
    import pyro.distributions as dist

    calls = []
    real = dist.DiscreteHMM.log_prob

    def counting(self, value):
        calls.append(tuple(self.batch_shape))
        return real(self, value)

    monkeypatch.setattr(dist.DiscreteHMM, "log_prob", counting)
    seqs = nav_sequences(navigation, "turn right", n=6)
    quiet_fit(TimeBasedHMM(n_states=4, max_iter=3, tol=0.0, backend="numpy"), seqs)
    assert calls == []
    quiet_fit(TimeBasedHMM(n_states=4, max_iter=3, tol=0.0, backend="pyro"), seqs)
    # One call per E-step (4: three iterations and the final scoring), all 6 demos batched.
    assert calls == [(6,)] * 4


def test_bad_backend_rejected():
    with pytest.raises(ValueError, match="backend must be one of"):
        TimeBasedHMM(backend="jax").fit([np.column_stack([np.arange(20) * 0.1,
                                                          np.arange(20.0)])])


# Models as Pyro programs ----------------------------------------------------------------------


def _small_case(navigation):
    seqs = [s[::6] for s in nav_sequences(navigation, "turn left", n=4)]
    return TimeBasedHMM(n_states=3, max_iter=200, tol=1e-10, transition_prior=2.0), seqs


def test_thmm_pyro_model_log_joint_is_em_log_posterior(navigation):
    """The model's log joint differs from EM's log posterior by a constant (Dirichlet
    normalisers): the same objective at two different parameter points."""
    from pyro import poutine

    from phmm_pyro.models.pyro_models import sites_to_params

    model, seqs = _small_case(navigation)
    init = model.pyro_init_values(seqs)
    other = dict(init, means=init["means"] + 0.05, scale_tril=init["scale_tril"] * 1.1)
    diffs = []
    for vals in (init, other):
        tr = poutine.trace(poutine.condition(model.pyro_model, data=vals)).get_trace(seqs)
        joint = float(tr.log_prob_sum())
        quiet_fit(model, seqs)
        em = model.log_posterior(seqs, sites_to_params(vals))
        diffs.append(joint - em)
    assert diffs[0] == pytest.approx(diffs[1], abs=1e-8)


def test_svi_autodelta_map_reaches_em_map(navigation):
    from phmm_pyro.models.pyro_models import map_by_svi, sites_to_params

    model, seqs = _small_case(navigation)
    quiet_fit(model, seqs)
    em = model.log_posterior(seqs)
    assert em == pytest.approx(model.history_[-1], rel=1e-12)
    vals, losses = map_by_svi(lambda: model.pyro_model(seqs), model.pyro_init_values(seqs),
                              num_steps=1500, lr=0.03)
    svi = model.log_posterior(seqs, sites_to_params(vals))
    start = model.log_posterior(seqs, sites_to_params(model.pyro_init_values(seqs)))
    print(f"log posterior: EM-MAP {em:.4f}, SVI-MAP {svi:.4f}, start {start:.4f}")
    assert abs(svi - em) <= 1e-3 * abs(em)
    assert svi - start > 10 * abs(svi - em)  # SVI did the work, not the starting point
