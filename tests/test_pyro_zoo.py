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
from phmm_pyro.ops import forward_backward, mvn_log_prob, single_thread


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
    import phmm_pyro.ops.hmm as hmm_ops

    exact = []
    real_fb = hmm_ops.forward_backward
    monkeypatch.setattr(hmm_ops, "forward_backward",
                        lambda *a, **k: exact.append(k.get("posteriors", True)) or
                        real_fb(*a, **k))
    quiet_fit(TimeBasedHMM(n_states=4, max_iter=3, tol=0.0, backend="pyro"), seqs)
    # One call per E-step (4: three iterations and the final scoring), all 6 demos batched,
    # and Pyro's gradients were used as they came: the exact recursion ran only to check
    # each E-step's logZ (tests/test_underflow.py), no sequence was recomputed.
    assert calls == [(6,)] * 4
    assert exact == [False] * 4


def test_pyro_posteriors_where_its_gradient_loses_mass(navigation):
    """On one of these demos Pyro's log-matmul-exp gradient (clamped at finfo.eps in its
    safe_log) loses posterior mass although logZ is right: the E-step detects it and the
    posteriors still equal the exact recursion's."""
    from phmm_pyro.infer.em import initial_params
    from phmm_pyro.ops import posteriors_discrete_hmm
    from phmm_pyro.ops.packing import pack
    from phmm_pyro.ops.thmm import hmm_factors, left_to_right_mask

    seqs = nav_sequences(navigation, "go straight", n=6)
    m = TimeBasedHMM(n_states=8, transition_prior=2.0)
    arrays, _ = m.prepare(seqs)
    packed = pack(arrays, np.zeros(6, dtype=int), torch.device("cpu"))
    prior = m.prior_for([arrays], torch.device("cpu"))
    p = initial_params(packed, 1, 8, 1, prior, True, left_to_right_mask(8))
    p = THMMParams(*(q.expand(6, *q.shape[1:]) for q in p))
    factors = hmm_factors(p, packed.x, packed.lengths, True)[:3]
    ref = forward_backward(*factors, packed.lengths)
    got = posteriors_discrete_hmm(*factors, packed.lengths)
    torch.testing.assert_close(got.log_likelihood, ref.log_likelihood, rtol=1e-12, atol=0)
    torch.testing.assert_close(got.gamma, ref.gamma, rtol=0, atol=1e-9)
    torch.testing.assert_close(got.xi, ref.xi, rtol=1e-9, atol=1e-9)


def test_bad_backend_rejected():
    with pytest.raises(ValueError, match="backend must be one of"):
        TimeBasedHMM(backend="jax").fit([np.column_stack([np.arange(20) * 0.1,
                                                          np.arange(20.0)])])


# Models as Pyro programs ----------------------------------------------------------------------


def _small_case(navigation, **hyper):
    seqs = [s[::6] for s in nav_sequences(navigation, "turn left", n=4)]
    return TimeBasedHMM(n_states=3, max_iter=200, tol=1e-10, transition_prior=2.0,
                        **hyper), seqs


# EM's covariance prior is the kernel of an inverse-Wishart with df = nu - D - 1, proper for
# nu > 2 D (D = 3 here): with this weight the Pyro program's prior is EM's, exactly.
PROPER_NU = 9.0


def test_thmm_pyro_model_log_joint_is_em_log_posterior(navigation):
    """With EM's covariance prior proper, the model's log joint is EM's log posterior plus
    the means' Normal log density plus a constant (the normalisers): the same objective at
    two different parameter points."""
    import pyro.distributions as dist
    from pyro import poutine

    from phmm_pyro.models.pyro_models import sites_to_params

    model, seqs = _small_case(navigation, covariance_weight=PROPER_NU)
    init = model.pyro_init_values(seqs)
    prior = model.pyro_prior(seqs)
    assert prior.df == PROPER_NU - 3 - 1
    other = dict(init, means=init["means"] + 0.05, covs=init["covs"] * 1.1)
    diffs = []
    quiet_fit(model, seqs)
    for vals in (init, other):
        tr = poutine.trace(poutine.condition(model.pyro_model, data=vals)).get_trace(
            seqs, prior)
        joint = float(tr.log_prob_sum())
        em = model.log_posterior(seqs, sites_to_params(vals))
        normal = float(dist.Normal(prior.mean_loc, prior.mean_scale).log_prob(
            vals["means"]).sum())
        diffs.append(joint - em - normal)
    assert diffs[0] == pytest.approx(diffs[1], abs=1e-8)


def test_svi_autodelta_map_reaches_em_map(navigation):
    """AutoDelta's MAP on the program (EM's prior proper, the means' Normal made flat) is
    EM-MAP's log posterior."""
    from phmm_pyro.models.pyro_models import map_by_svi, sites_to_params

    model, seqs = _small_case(navigation, covariance_weight=PROPER_NU)
    quiet_fit(model, seqs)
    em = model.log_posterior(seqs)
    assert em == pytest.approx(model.history_[-1], rel=1e-12)
    prior = model.pyro_prior(seqs, mean_scale=1e8)
    with single_thread():  # tiny kernels: threads only add synchronisation
        vals, losses = map_by_svi(lambda: model.pyro_model(seqs, prior),
                                  model.pyro_init_values(seqs), num_steps=1000)
    svi = model.log_posterior(seqs, sites_to_params(vals))
    start = model.log_posterior(seqs, sites_to_params(model.pyro_init_values(seqs)))
    print(f"log posterior: EM-MAP {em:.4f}, SVI-MAP {svi:.4f}, start {start:.4f}")
    assert abs(svi - em) <= 1e-3 * abs(em)
    assert svi - start > 10 * abs(svi - em)  # SVI did the work, not the starting point


def test_motion_language_enumerated_marginal_equals_em(navigation):
    from pyro.infer import config_enumerate

    from phmm_pyro.language import MotionLanguageModel
    from phmm_pyro.models.pyro_models import enumerated_log_likelihood

    demos = list(navigation)
    symbols = [d.primitive for d in demos]
    sentences = [d.sentence for d in demos]
    eps = 1e-3
    lm = MotionLanguageModel(n_latent=4, n_restarts=2, smoothing=eps, tol=1e-9,
                             max_iter=5000).fit(symbols, sentences)
    assert len(lm.history_) < lm.max_iter  # converged: history_[-1] is at the kept params
    V = len(lm.vocabulary_)
    raw = (lm.p_word_given_latent_ - eps / V) / (1 - eps)  # EM's table before smoothing
    model = config_enumerate(lm.pyro_model)
    psl = torch.as_tensor(lm.p_latent_given_symbol_)
    ll = enumerated_log_likelihood(model, {"p_latent_given_symbol": psl,
                                           "p_word_given_latent": torch.as_tensor(raw)},
                                   symbols, sentences)
    assert ll == pytest.approx(lm.history_[-1], rel=1e-10)
    # At the smoothed tables: the sum over tokens of log P(w | symbol) the model uses.
    ll = enumerated_log_likelihood(model, {"p_latent_given_symbol": psl,
                                           "p_word_given_latent": torch.as_tensor(
                                               lm.p_word_given_latent_)},
                                   symbols, sentences)
    ref = sum(lm.score_tokens(sen.split())[lm.symbols_.index(sym)] - lm.log_prior_[
        lm.symbols_.index(sym)] for sym, sen in zip(symbols, sentences, strict=True))
    assert ll == pytest.approx(ref, rel=1e-10)


PRIM = "go behind the box left"


@pytest.fixture(scope="module")
def env_case():
    from phmm_pyro.data import make_navigation_dataset
    from phmm_pyro.library import fit_library
    from phmm_pyro.models.pyro_models import calibrate_temperature

    train = make_navigation_dataset(seed=0, primitives=(PRIM,))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        lib = fit_library(train, dependency="gmm", sharing="per_primitive")

    def prep(ds):
        out = []
        for d in ds:
            z = lib.encoder.encode(d.t, d.xy)
            out.append((np.column_stack([d.t, z.values]), lib.vocabulary.encode(d.sentence)[0],
                        float(d.env["box_size"])))
        return out

    tr = prep(train)
    phmm = lib.phmms[PRIM]
    tau = calibrate_temperature(phmm, *zip(*tr, strict=True), [0.5], [3.5])
    held_out = prep(make_navigation_dataset(seed=1, primitives=(PRIM,), n_per_primitive=9))
    return phmm, tau, held_out, lib, train


def test_phmm_pyro_model_nuts_runs(env_case):
    from pyro import poutine

    from phmm_pyro.models.pyro_models import env_grid_log_likelihood, env_posterior_nuts

    phmm, tau, held_out, _, _ = env_case
    seq, words, _ = held_out[4]
    # The model's log joint at env is the PHMM likelihood (tempered) plus the flat prior.
    env = torch.tensor([1.7])
    tr = poutine.trace(poutine.condition(phmm.pyro_model, data={"env": env})).get_trace(
        seq, words, [0.5], [3.5], temperature=tau)
    ref = env_grid_log_likelihood(phmm, seq, words, [[1.7]])[0] / tau - math.log(3.0)
    assert float(tr.log_prob_sum()) == pytest.approx(ref, rel=1e-10)
    with single_thread():
        s = env_posterior_nuts(phmm, seq, words, [0.5], [3.5], num_samples=20,
                               warmup_steps=20, temperature=tau)
    assert s.shape == (20, 1) and np.isfinite(s).all()
    assert ((s >= 0.5) & (s <= 3.5)).all() and s.std() > 0


@pytest.mark.slow
def test_phmm_env_nuts_interval_coverage(env_case):
    """NUTS on the env site of each held-out demo (other seed): the 90 % interval contains
    the true box size on most demos (the likelihood temperature was calibrated on the
    training demos only)."""
    from phmm_pyro.models.pyro_models import env_posterior_nuts

    phmm, tau, held_out, _, _ = env_case
    hits = []
    for i, (seq, words, true) in enumerate(held_out):
        with single_thread():
            s = env_posterior_nuts(phmm, seq, words, [0.5], [3.5], num_samples=100,
                                   warmup_steps=100, temperature=tau, seed=i)
        lo, hi = np.quantile(s[:, 0], [0.05, 0.95])
        hits.append(lo <= true <= hi)
        print(f"demo {i}: box {true}: mean {s.mean():.3f}, 90 % [{lo:.3f}, {hi:.3f}]")
    print(f"temperature {tau:.1f}; coverage {np.mean(hits):.2f} ({sum(hits)}/{len(hits)})")
    assert np.mean(hits) >= 0.7


@pytest.mark.slow
def test_describe_uncertainty_map_and_interval(env_case):
    from phmm_pyro.data import make_navigation_dataset
    from phmm_pyro.describe import describe_motion
    from phmm_pyro.language import BigramModel, MotionLanguageModel
    from phmm_pyro.models.pyro_models import env_grid_log_likelihood

    phmm, tau, _, lib, train = env_case
    mlm = MotionLanguageModel(n_latent=2).fit([d.primitive for d in train], train.sentences)
    bigram = BigramModel().fit(train.sentences)
    d = list(make_navigation_dataset(seed=1, primitives=(PRIM,), n_per_primitive=9))[5]
    grid = np.linspace(0.5, 3.5, 13)
    kw = dict(unknown={"box_size": grid}, training_sentences={PRIM: train.sentences})
    plain = describe_motion(lib, mlm, bigram, d.t, d.xy, **kw)
    assert plain.env_interval is None
    with single_thread():
        r = describe_motion(lib, mlm, bigram, d.t, d.xy, uncertainty=True, temperature=tau,
                            num_samples=30, **kw)
    mean, lo, hi = r.env_interval["box_size"]
    assert 0.5 <= lo <= mean <= hi <= 3.5 and hi > lo
    # The MAP (SVI) reaches the maximum of the likelihood over the range (a fine grid
    # around the coarse grid's best value; the MAP does not depend on the temperature).
    # The likelihood is flat there (0.2 nats over 0.2 in box size on this demo), so the
    # check is on its value, not its location.
    z = lib.encoder.encode(d.t, d.xy)
    seq = np.column_stack([d.t, z.values])
    words = r.theta[: len(lib.vocabulary)]
    fine = np.linspace(max(0.5, plain.env["box_size"] - 0.5),
                       min(3.5, plain.env["box_size"] + 0.5), 201)
    ll = env_grid_log_likelihood(phmm, seq, words, fine[:, None])
    at = env_grid_log_likelihood(phmm, seq, words, [[r.env["box_size"]],
                                                    [plain.env["box_size"]]])
    assert at[0] >= ll.max() - 0.05
    assert at[0] >= at[1]  # refined the grid estimate, never worse
