"""The zoo's models as generative Pyro programs with proper priors (issue 19): sampling with
no data, Predictive, autoguides, NUTS, model relations, infer_discrete, sampled sentences,
and the priors' correspondence with EM-MAP's."""

import warnings

import numpy as np
import pyro
import pytest
import torch
from pyro import poutine
from pyro.infer import SVI, Predictive, Trace_ELBO
from pyro.infer.autoguide import init_to_value

from phmm_pyro import TimeBasedHMM
from phmm_pyro.invariants import InvariantEncoder
from phmm_pyro.models import ConvergenceWarning
from phmm_pyro.models.priors import InverseWishart, covariance_matrix, proper_df
from phmm_pyro.ops import single_thread

# EM's covariance prior is proper for covariance_weight > 2 D (D = 3 here: time and two
# features): with 9 its inverse-Wishart is the program's (df = 5), so EM-MAP is the MAP of
# the program's posterior (up to the means' broad Normal) and posterior means can be
# compared with it.
NU = 9.0


def small_thmm(navigation, n_components=1, step=8, n=4):
    enc = InvariantEncoder("heading")
    seqs = [np.column_stack([d.t, enc.encode(d.t, d.xy).values])[::step]
            for d in navigation.by_primitive("turn left")][:n]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        m = TimeBasedHMM(n_states=3, n_components=n_components, max_iter=200, tol=1e-10,
                         transition_prior=2.0, covariance_weight=NU).fit(seqs)
    return m, seqs


def em_values(m):
    return m.pyro_values()


@pytest.fixture(scope="module")
def fitted(navigation):
    return small_thmm(navigation)


# The priors ---------------------------------------------------------------------------------


def test_inverse_wishart_density_sampler_and_bijection():
    from scipy.stats import invwishart
    from torch.distributions import biject_to

    rng = np.random.default_rng(0)
    a = rng.normal(size=(3, 3))
    psi = a @ a.T + np.eye(3)
    b = rng.normal(size=(3, 3))
    S = b @ b.T + 0.5 * np.eye(3)
    d = InverseWishart(7.5, torch.tensor(psi))
    assert float(d.log_prob(torch.tensor(S))) == pytest.approx(
        invwishart(df=7.5, scale=psi).logpdf(S), rel=1e-12)
    # Bartlett draws: the sample mean is Psi / (df - D - 1) (df large enough for a finite
    # variance; 4 standard errors from scipy's variance formula).
    torch.manual_seed(0)
    df, n = 14.0, 20000
    s = InverseWishart(df, torch.tensor(psi)).sample((n,)).numpy()
    mean = psi / (df - 4)
    var = ((df - 2) * psi ** 2 + (df - 4) * np.outer(np.diag(psi), np.diag(psi))) / (
        (df - 3) * (df - 4) ** 2 * (df - 6))
    assert np.all(np.abs(s.mean(0) - mean) < 4 * np.sqrt(var / n))
    assert np.all(np.linalg.eigvalsh(s) > 0)
    # The support's bijection (what AutoNormal and NUTS use): inverse and Jacobian.
    t = biject_to(covariance_matrix)
    u = torch.randn(6, dtype=torch.float64)
    torch.testing.assert_close(t.inv(t(u)), u)
    i, j = torch.tril_indices(3, 3)
    jac = torch.autograd.functional.jacobian(lambda v: t(v)[i, j], u)
    assert float(t.log_abs_det_jacobian(u, t(u))) == pytest.approx(
        float(torch.linalg.slogdet(jac)[1]), rel=1e-10)
    with pytest.raises(ValueError, match="df must exceed"):
        InverseWishart(1.5, torch.tensor(psi))


def test_covariance_prior_is_ems_where_proper():
    """EM's M-step with no data gives Psi / nu; the inverse-Wishart's mode with df = nu - D -
    1 is Psi / (df + D + 1), the same. Where EM's prior is improper the weakest df with a
    finite mean is used."""
    from phmm_pyro.infer.em import Prior, SufficientStats, m_step
    from phmm_pyro.models import THMMParams

    D, nu = 3, 9.0
    psi = torch.diag(torch.tensor([0.1, 0.2, 0.3], dtype=torch.float64))
    prior = Prior(2.0, 1.0, psi[None], nu, torch.zeros(1, D, dtype=torch.float64))
    p0 = THMMParams(torch.tensor([[[0.5, 0.5], [0.0, 0.9]]], dtype=torch.float64),
                    torch.ones(1, 2, 1, dtype=torch.float64),
                    torch.zeros(1, 2, 1, D, dtype=torch.float64),
                    torch.eye(D, dtype=torch.float64).expand(1, 2, 1, D, D))
    z = torch.zeros
    stats = SufficientStats(None, z(1), z(1, 2, 2), z(1, 2, 1), z(1, 2, 1, D),
                            z(1, 2, 1, D, D), None)
    covs = m_step(p0, stats._replace(n_seq=z(1)), prior).covs
    df = proper_df(nu, D)
    assert df == nu - D - 1
    torch.testing.assert_close(covs[0, 0, 0], psi / (df + D + 1))
    assert proper_df(1.0, D) == D + 2  # EM's default nu = 1 is improper (df = -3)


# The tHMM program ----------------------------------------------------------------------------


def test_thmm_trace_without_data_samples_motions(fitted):
    m, _ = fitted
    pyro.set_rng_seed(0)
    tr = poutine.trace(m.pyro_model).get_trace()
    obs = tr.nodes["obs"]
    T = int(np.median(m.n_samples_))
    assert not obs["is_observed"]
    assert obs["value"].shape == (1, T, 1 + m.n_features_in_)
    assert torch.isfinite(obs["value"]).all()
    covs = tr.nodes["covs"]["value"]
    assert bool(covariance_matrix.check(covs).all())
    assert torch.isfinite(tr.log_prob_sum())
    tr2 = poutine.trace(m.pyro_model).get_trace(duration=12, n_sequences=3)
    assert tr2.nodes["obs"]["value"].shape == (3, 12, 1 + m.n_features_in_)
    assert not torch.equal(tr2.nodes["means"]["value"], tr.nodes["means"]["value"])


@pytest.mark.parametrize("n_components", [1, 2])
def test_thmm_model_relations_parents_of_obs(navigation, n_components):
    from pyro.infer.inspect import get_model_relations

    m, seqs = small_thmm(navigation, n_components=n_components, n=3)
    rel = get_model_relations(m.pyro_model, model_args=(seqs,))
    want = {"transitions", "means", "covs"} | ({"weights"} if n_components > 1 else set())
    assert set(rel["sample_sample"]["obs"]) == want
    assert rel["observed"] == ["obs"]
    assert set(rel["sample_sample"]) == want | {"obs"}
    graphviz = pytest.importorskip("graphviz")
    assert isinstance(pyro.render_model(m.pyro_model, model_args=(seqs,)), graphviz.Digraph)


def test_predictive_prior_and_posterior(fitted):
    """Prior predictive draws: the means are the prior's Normal (4 standard errors);
    posterior predictive motions (at EM-MAP) stay within the fitted model's spread about
    its mean path."""
    m, seqs = fitted
    prior = m.pyro_prior(seqs)
    T = int(np.median(m.n_samples_))
    pyro.set_rng_seed(1)
    draws = Predictive(m.pyro_model, num_samples=30)(None, prior, T)
    assert draws["obs"].shape == (30, 1, T, 1 + m.n_features_in_)
    # Predictive pads each site with the model's plate dimension (one here).
    assert draws["means"].shape == (30, 1, *m.params_.means.shape)
    post = {k: v.expand(30, *v.shape) for k, v in em_values(m).items()}
    pp = Predictive(m.pyro_model, posterior_samples=post, return_sites=["obs"])(
        None, prior, T)["obs"][:, 0]
    assert pp.shape == (30, T, 1 + m.n_features_in_)
    mean = m.distribution(duration=T).mean  # the GMR path of the fitted model
    sd = m.distribution(duration=T).variance.sqrt()
    # Each posterior predictive sample lies within the model's own spread of its mean path.
    z = ((pp - mean) / sd).abs().mean((0, 1))
    assert (z < 2).all(), z
    mu = draws["means"][:, 0]
    assert ((mu.mean(0) - prior.mean_loc).abs() < 4 * prior.mean_scale / np.sqrt(30)).all()
    ratio = mu.std(0) / prior.mean_scale
    assert ((ratio > 0.5) & (ratio < 1.5)).all(), ratio


def test_autoguides_run_from_their_default_inits(fitted):
    from pyro.infer.autoguide import (
        AutoDelta,
        AutoLaplaceApproximation,
        AutoMultivariateNormal,
        AutoNormal,
    )

    m, seqs = fitted
    prior = m.pyro_prior(seqs)
    with single_thread():
        for guide_class in (AutoDelta, AutoNormal, AutoMultivariateNormal,
                            AutoLaplaceApproximation):
            pyro.clear_param_store()
            pyro.set_rng_seed(0)
            guide = guide_class(m.pyro_model)
            svi = SVI(m.pyro_model, guide, pyro.optim.Adam({"lr": 0.01}), Trace_ELBO())
            losses = [svi.step(seqs, prior) for _ in range(15)]
            assert np.isfinite(losses).all(), guide_class.__name__
            assert losses[-1] < losses[0], guide_class.__name__


def _distance_in_sds(samples: dict, em: dict):
    """Per site: the largest |posterior mean - EM-MAP| / posterior sd over its entries."""
    return {k: float(((samples[k].mean(0) - em[k]).abs() / samples[k].std(0).clamp_min(
        1e-300)).max()) for k in ("transitions", "means")}


@pytest.mark.slow
def test_svi_autonormal_posterior_mean_near_em_map(fitted):
    from pyro.infer.autoguide import AutoNormal

    m, seqs = fitted
    prior = m.pyro_prior(seqs)
    em = em_values(m)
    pyro.clear_param_store()
    pyro.set_rng_seed(0)
    guide = AutoNormal(m.pyro_model, init_loc_fn=init_to_value(values=em), init_scale=0.01)
    svi = SVI(m.pyro_model, guide, pyro.optim.Adam({"lr": 0.01}), Trace_ELBO())
    with single_thread():
        for _ in range(300):
            svi.step(seqs, prior)
        draws = Predictive(m.pyro_model, guide=guide, num_samples=400,
                           return_sites=["transitions", "means"])(seqs, prior)
    dist = _distance_in_sds(draws, em)
    print(f"AutoNormal posterior mean - EM-MAP, in posterior sds: {dist}")
    assert max(dist.values()) < 3.0, dist


@pytest.mark.slow
def test_nuts_posterior_mean_near_em_map(fitted):
    from pyro.infer import MCMC, NUTS

    m, seqs = fitted
    prior = m.pyro_prior(seqs)
    em = em_values(m)
    pyro.set_rng_seed(0)
    kernel = NUTS(m.pyro_model, max_tree_depth=5, init_strategy=init_to_value(values=em))
    mcmc = MCMC(kernel, num_samples=100, warmup_steps=100, disable_progbar=True)
    with single_thread():
        mcmc.run(seqs, prior)
    samples = mcmc.get_samples()
    dist = _distance_in_sds(samples, em)
    print(f"NUTS posterior mean - EM-MAP, in posterior sds: {dist}")
    assert max(dist.values()) < 3.0, dist


def test_infer_discrete_states(fitted):
    """infer_discrete over the enumerated states: temperature 0 is the Viterbi path
    (predict); temperature 1 draws left-to-right paths whose state occupancy matches the
    smoothed posteriors."""
    m, seqs = fitted
    seq = seqs[1]
    np.testing.assert_array_equal(m.sample_states(seq, temperature=0), m.predict(seq))
    pyro.set_rng_seed(0)
    n = 15
    paths = np.stack([m.sample_states(seq, temperature=1) for _ in range(n)])
    assert (paths[:, 0] == 0).all() and (paths[:, -1] == m.n_states - 1).all()
    assert set(np.diff(paths, axis=1).ravel().tolist()) <= {0, 1}
    # Time spent in each state: the draws' mean is the posterior's expectation (4 standard
    # errors, plus one sample's worth for the counts' discreteness).
    counts = np.stack([(paths == k).sum(1) for k in range(m.n_states)], -1)
    expected = m.posterior(seq).gamma[0].numpy().sum(0)
    se = counts.std(0, ddof=1) / np.sqrt(n)
    assert np.all(np.abs(counts.mean(0) - expected) <= 4 * se + 1.0 / n), (counts, expected)


# The PHMM and the motion-language programs ----------------------------------------------------


def test_phmm_program_samples_env_and_motion():
    from phmm_pyro.data import make_navigation_dataset
    from phmm_pyro.library import fit_library

    prim = "go behind the box left"
    navigation = make_navigation_dataset(seed=0, primitives=(prim,), n_per_primitive=9)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        lib = fit_library(navigation, dependency="gmm", sharing="per_primitive")
    phmm = lib.phmms[prim]
    words = lib.vocabulary.encode(navigation.by_primitive(prim)[0].sentence)[0]
    pyro.set_rng_seed(0)
    tr = poutine.trace(phmm.pyro_model).get_trace(None, words, [1.0], [3.0], duration=40)
    env = tr.nodes["env"]["value"]
    x = tr.nodes["obs"]["value"]
    assert 1.0 <= float(env) <= 3.0 and x.shape == (1, 40, 1 + phmm.thmm.n_features_in_)
    assert not tr.nodes["obs"]["is_observed"]
    # The sampled motion is scored by the same program at the sampled env.
    cond = poutine.trace(poutine.condition(phmm.pyro_model, data={"env": env, "obs": x}))
    lp = cond.get_trace(None, words, [1.0], [3.0], duration=40).log_prob_sum()
    theta = torch.cat([torch.as_tensor(words, dtype=torch.float64), env])[None]
    ref = phmm.distribution(theta, duration=40).log_prob(x) - np.log(2.0)
    assert float(lp) == pytest.approx(float(ref.sum()), rel=1e-10)


@pytest.fixture(scope="module")
def language(navigation):
    from phmm_pyro.language import MotionLanguageModel

    demos = list(navigation)
    symbols = [d.primitive for d in demos]
    sentences = [d.sentence for d in demos]
    lm = MotionLanguageModel(n_latent=4, n_restarts=2, smoothing=1e-3, tol=1e-9,
                             max_iter=5000).fit(symbols, sentences)
    return lm, symbols, sentences


def test_motion_language_history_and_log_likelihood(language):
    """history_ is EM's log-likelihood before smoothing (the enumerated marginal at EM's
    tables); log_likelihood is the fitted (smoothed) model's (the enumerated marginal at
    its tables): they differ, each equals its own reference."""
    from pyro.infer import config_enumerate

    from phmm_pyro.models.pyro_models import enumerated_log_likelihood

    lm, symbols, sentences = language
    model = config_enumerate(lm.pyro_model)
    psl = torch.as_tensor(lm.p_latent_given_symbol_)
    fitted = enumerated_log_likelihood(model, {"p_latent_given_symbol": psl,
                                               "p_word_given_latent": torch.as_tensor(
                                                   lm.p_word_given_latent_)},
                                       symbols, sentences)
    assert lm.log_likelihood(symbols, sentences) == pytest.approx(fitted, rel=1e-10)
    # Smoothing moves the tables off EM's maximum: it costs likelihood on the training data.
    assert lm.history_[-1] - fitted > 1e-3
    with pytest.raises(ValueError, match="unknown"):
        lm.log_likelihood(symbols[:1], ["qwertyuiop"])


def test_motion_language_samples_sentences(language):
    """With no sentences the program samples words for each symbol: their frequencies are
    P(w | symbol) = sum_s P(w | s) P(s | symbol) of the fitted tables (4 standard errors)."""
    lm, symbols, _ = language
    sym = symbols[0]
    post = {"p_latent_given_symbol": torch.as_tensor(lm.p_latent_given_symbol_)[None],
            "p_word_given_latent": torch.as_tensor(lm.p_word_given_latent_)[None]}
    pyro.set_rng_seed(0)
    n = 4000
    words = Predictive(lm.pyro_model, posterior_samples=post, return_sites=["word"])(
        [sym], None, n)["word"][0]
    assert words.shape == (n,)
    freq = np.bincount(words.numpy(), minlength=len(lm.vocabulary_)) / n
    p = (lm.p_latent_given_symbol_ @ lm.p_word_given_latent_)[lm.symbols_.index(sym)]
    assert np.all(np.abs(freq - p) <= 4 * np.sqrt(p * (1 - p) / n) + 1e-12)
    from phmm_pyro.language.pyro_model import sample_sentences

    out = sample_sentences(lm, sym, n_sentences=3, n_words=4, seed=0)
    assert len(out) == 3 and all(len(s.split()) == 4 for s in out)
    assert all(w in lm.vocabulary_ for s in out for w in s.split())
    with pytest.raises(ValueError, match="unknown"):
        sample_sentences(lm, "no such primitive")


def zoo_blocks():
    """The python blocks of the README's "Pyro zoo" section."""
    import re
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    section = text.split("### Pyro zoo", 1)[1].split("\n## ", 1)[0]
    return re.findall(r"```python\n(.*?)```", section, flags=re.S)


@pytest.mark.slow
def test_readme_pyro_zoo_examples_run(capsys):
    blocks = zoo_blocks()
    assert len(blocks) == 2
    with warnings.catch_warnings(), single_thread():
        warnings.simplefilter("ignore")
        for i, block in enumerate(blocks):
            exec(compile(block, f"README Pyro zoo block {i}", "exec"), {})
    out = capsys.readouterr().out
    assert "prior-predictive motions (4, 1," in out and "posterior-predictive motions" in out
    assert "90 % [" in out and "Viterbi path by infer_discrete [0" in out
