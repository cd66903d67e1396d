"""The models of the zoo as generative Pyro programs, for ``pyro.infer`` (SVI, NUTS,
Predictive, enumeration).

Each function is a Pyro model with proper priors (:mod:`phmm_pyro.models.priors`): called
without data it samples them (prior predictive; ``Predictive`` with a guide's or NUTS's
draws gives the posterior predictive), with data it scores them.

- :func:`thmm_model`: the tHMM. Sites ``transitions`` (N, 2): per state the Dirichlet over
  its two allowed moves (stay, advance; the last state's are stay and exit), concentration
  ``transition_prior``; ``weights`` (N, K), Dirichlet(``weight_prior``) (only when K > 1);
  ``means`` (N, K, D), Normal about the data's mean, scale twice the data's std;
  ``covs`` (N, K, D, D), inverse-Wishart with EM's ``Psi`` (support
  :data:`~phmm_pyro.models.priors.covariance_matrix`: unconstrained through a Cholesky
  factor, so every autoguide and NUTS apply); ``obs``:
  :class:`~phmm_pyro.distributions.TimeBasedHMMDistribution` over the padded sequences,
  ragged lengths masked, in a plate over sequences. EM-MAP's priors are these priors' MAP
  counterparts (:mod:`~phmm_pyro.models.priors` says how, and where EM's is improper).
- :func:`phmm_model`: a PHMM with the continuous environment part of theta as the latent
  site ``env`` (the word part is given) and one motion as the site ``obs`` of the PHMM's
  distribution at lambda(theta) (differentiable: NUTS and SVI use autograd).
- :func:`motion_language_model`: symbols -> latent states -> words with the latent state of
  every word enumerated (``config_enumerate``, ``TraceEnum_ELBO``); the words are the
  sample site ``word``.

The latent state paths of a tHMM: :mod:`phmm_pyro.models.pyro_states` (``infer_discrete``).
MAP by ``pyro.infer.SVI`` with an ``AutoDelta`` guide maximises the log posterior in the
parameters' own space (densities of the covariances, no Jacobians), as EM-MAP does:
:func:`~phmm_pyro.infer.svi.map_by_svi`. The inference routines live in
:mod:`phmm_pyro.infer` (``svi``, ``mcmc``, ``calibrate``) and are re-exported here.
"""

from __future__ import annotations

import numpy as np
import pyro
import pyro.distributions as dist
import torch

from ..distributions.thmm import TimeBasedHMMDistribution
from ..infer.calibrate import calibrate_temperature, env_grid_log_likelihood
from ..infer.em import Prior, initial_params, log_prior
from ..infer.mcmc import env_posterior_nuts
from ..infer.svi import env_map_by_svi, map_by_svi
from ..ops.chain import stay_to_transition
from ..ops.packing import Packed
from ..ops.thmm import DTYPE, THMMParams, left_to_right_mask
from .priors import InverseWishart, ZooPrior

__all__ = ["calibrate_temperature", "enumerated_log_likelihood",
           "env_grid_log_likelihood", "env_map_by_svi", "env_posterior_nuts", "map_by_svi",
           "motion_language_model", "motion_language_pyro_model", "phmm_model",
           "sites_to_params", "thmm_init_values", "thmm_log_posterior", "thmm_model"]


def _moves_to_trans(moves, end_state):
    """(N, 2) stay/move probabilities -> the (N, N) left-to-right matrix."""
    return stay_to_transition(moves[..., 0], end_state)


def sites_to_params(values: dict, end_state: bool = True) -> THMMParams:
    """THMMParams from a dict of :func:`thmm_model` site values (e.g. an AutoDelta's
    ``median()``, or one draw of a guide or of NUTS)."""
    moves = values["transitions"]
    covs = values["covs"]
    N, K = covs.shape[-4:-2]
    if "weights" in values:
        w = values["weights"]
    else:
        w = torch.ones(*covs.shape[:-4], N, K, dtype=covs.dtype, device=covs.device)
    if not end_state:
        last = torch.tensor([1.0, 0.0], dtype=moves.dtype, device=moves.device)
        moves = torch.cat([moves, last.expand(*moves.shape[:-2], 1, 2)], -2)
    return THMMParams(_moves_to_trans(moves, end_state), w, values["means"], covs)


def thmm_model(packed: Packed | None, n_states: int, n_components: int, prior: ZooPrior,
               end_state: bool = True, duration: int | None = None, n_sequences: int = 1):
    """The tHMM as a generative Pyro program (see the module docstring).

    ``packed``: the observed sequences (one model, group 0), scored; ``None``: the program
    samples ``n_sequences`` sequences of ``duration`` samples (the site ``obs``,
    ``(n_sequences, duration, D)``, in the model's time axis). ``prior``:
    :class:`~phmm_pyro.models.priors.ZooPrior`. Returns the THMMParams of the sampled
    sites.
    """
    N, K = int(n_states), int(n_components)
    D = prior.psi.shape[-1]
    dev = prior.psi.device
    n_rows = N if end_state else N - 1
    conc = torch.full((n_rows, 2), float(prior.transition), dtype=DTYPE, device=dev)
    values = {"transitions": pyro.sample("transitions", dist.Dirichlet(conc).to_event(1))}
    if K > 1:
        values["weights"] = pyro.sample("weights", dist.Dirichlet(torch.full(
            (N, K), float(prior.weight), dtype=DTYPE, device=dev)).to_event(1))
    values["means"] = pyro.sample("means", dist.Normal(
        prior.mean_loc.expand(N, K, D), prior.mean_scale.expand(N, K, D)).to_event(3))
    values["covs"] = pyro.sample("covs", InverseWishart(prior.df, prior.psi).expand(
        (N, K)).to_event(2))
    params = sites_to_params(values, end_state)
    if packed is None:
        if duration is None:
            raise ValueError("thmm_model without data needs duration (samples)")
        x, lengths, B, T = None, None, int(n_sequences), int(duration)
    else:
        _check_packed(packed)
        if packed.x.shape[-1] != D:
            raise ValueError(f"the prior has {D} dimensions, the data {packed.x.shape[-1]}")
        x, lengths = packed.x, packed.lengths
        B, T = x.shape[:2]
    with pyro.plate("sequences", B, dim=-1):
        pyro.sample("obs", TimeBasedHMMDistribution(
            THMMParams(*(p.expand(B, *p.shape) for p in params)), end_state, duration=T,
            lengths=lengths), obs=x)
    return params


def _check_packed(packed: Packed):
    if packed.group.numel() and int(packed.group.max()) != 0:
        raise ValueError("thmm_model scores the sequences of one model (group 0)")


def thmm_init_values(packed: Packed, n_states: int, n_components: int, prior: Prior,
                     end_state: bool = True) -> dict:
    """Site values of the EM's own starting point (equal time segments), for
    ``pyro.infer.autoguide.init_to_value``."""
    N = int(n_states)
    p = initial_params(packed, 1, N, int(n_components), prior, end_state,
                       left_to_right_mask(N, packed.x.device)).index(0)
    stay = torch.diagonal(p.trans)
    moves = torch.stack([stay, 1 - stay], -1)
    if not end_state:
        moves = moves[:-1]
    values = {"transitions": moves, "means": p.means, "covs": p.covs}
    if int(n_components) > 1:
        values["weights"] = p.weights
    return values


def thmm_log_posterior(params: THMMParams, packed: Packed, prior: Prior,
                       end_state: bool = True) -> float:
    """EM-MAP's objective (log-likelihood + :func:`~phmm_pyro.infer.em.log_prior`) at
    ``params`` (one model, no batch dimension)."""
    from ..infer.em import e_step

    p1 = THMMParams(*(q[None] for q in params))
    stats = e_step(p1, packed, 1, end_state, need_stats=False)
    mask = left_to_right_mask(params.n_states, params.trans.device)
    return float(stats.seq_log_lik.sum() + log_prior(p1, prior, mask, end_state)[0])


# PHMM -------------------------------------------------------------------------------------


def phmm_model(phmm, sequence, theta_words, env_low, env_high, temperature: float = 1.0,
               env_fixed=None, duration: int | None = None):
    """A PHMM's motion model with the continuous environment as the latent site ``env``.

    ``env ~ Uniform(env_low, env_high)`` (P,) (independent; e.g. the training range, widened);
    ``theta = [theta_words, env]``; the motion ``sequence`` (T, 1+F) is the site ``obs`` of
    the PHMM's distribution at lambda(theta)
    (:meth:`~phmm_pyro.models.phmm.ParametricHMM.distribution`), so gradients with respect
    to ``env`` are autograd's through theta -> lambda and the HMM likelihood.
    ``sequence=None``: ``obs`` is sampled, (1, ``duration``, 1+F) in the model's time axis
    (``duration`` in samples, default the median training length).
    ``temperature`` > 1 flattens the likelihood (a power posterior,
    ``p(x | env)^(1/temperature)``, by ``poutine.scale``): the tHMM treats the samples of a
    motion as independent given the states, so its likelihood is far more peaked than the
    spread of env across demonstrations warrants;
    :func:`~phmm_pyro.infer.calibrate.calibrate_temperature` picks it on training demos.
    ``env_fixed`` (n_env,), optional: known environment values, NaN where unknown; the
    site ``env`` then holds only the unknown ones (``env_low``/``env_high`` bound those).
    Returns the sampled env.
    """
    if not temperature > 0:
        raise ValueError(f"temperature must be > 0, got {temperature!r}")
    dev = phmm.device
    low = torch.as_tensor(np.asarray(env_low, dtype=np.float64), device=dev)
    high = torch.as_tensor(np.asarray(env_high, dtype=np.float64), device=dev)
    words = torch.as_tensor(np.asarray(theta_words, dtype=np.float64), device=dev)
    if sequence is None:
        x = None
        T = int(np.median(phmm.thmm.n_samples_)) if duration is None else int(duration)
    else:
        x = phmm.thmm.transform(sequence)[None]
        T = x.shape[1]
    env = pyro.sample("env", dist.Uniform(low, high).to_event(1))
    full = env
    if env_fixed is not None:
        fixed = torch.as_tensor(np.asarray(env_fixed, dtype=np.float64), device=dev)
        full = fixed.masked_scatter(torch.isnan(fixed), env)
    theta = torch.cat([words, full])[None]
    with pyro.poutine.scale(scale=1.0 / float(temperature)):
        pyro.sample("obs", phmm.distribution(theta, duration=T), obs=x)
    return env


# Motion-language model --------------------------------------------------------------------


def motion_language_model(symbol_index, word_index, n_symbols: int, n_words: int,
                          n_latent: int, concentration: float = 1.0):
    """Motion symbols -> latent states -> words (Takano & Nakamura) as a Pyro model.

    ``symbol_index``, ``word_index``: LongTensors (W,) of every word token of the training
    sentences with its sentence's symbol. Sites: ``p_latent_given_symbol`` (L, S) and
    ``p_word_given_latent`` (S, V), Dirichlet(``concentration``) rows (1: flat, EM's MLE);
    ``latent`` (W,), each token's latent state, enumerated in parallel; ``word`` (W,), the
    tokens' word indices: observed ``word_index``, or sampled when it is None (words for
    the symbols ``symbol_index``). The enumerated marginal likelihood is
    ``sum_tokens log sum_s P(w|s) P(s|symbol)``, EM's objective. Returns the words.
    """
    W = symbol_index.shape[0]
    with pyro.plate("symbols", n_symbols, dim=-1):
        psl = pyro.sample("p_latent_given_symbol", dist.Dirichlet(
            torch.full((n_symbols, n_latent), float(concentration), dtype=DTYPE)))
    with pyro.plate("latents", n_latent, dim=-1):
        pws = pyro.sample("p_word_given_latent", dist.Dirichlet(
            torch.full((n_latent, n_words), float(concentration), dtype=DTYPE)))
    with pyro.plate("tokens", W, dim=-1):
        s = pyro.sample("latent", dist.Categorical(psl[symbol_index]),
                        infer={"enumerate": "parallel"})
        return pyro.sample("word", dist.Categorical(pws[s]), obs=word_index)


def motion_language_pyro_model(lm, symbols, sentences, tokenize, n_words: int = 5):
    """:func:`motion_language_model` of (symbol, sentence) pairs, for a
    :class:`~phmm_pyro.language.MotionLanguageModel` ``lm`` (its fitted symbols and
    vocabulary when fitted, else those of the pairs in order of appearance).

    ``sentences=None``: the program samples ``n_words`` word tokens for each symbol (the
    site ``word``, (len(symbols) * n_words,), symbol by symbol; the model has no sentence
    length of its own); it needs a fitted ``lm`` for the vocabulary."""
    symbols = list(symbols)
    if sentences is None:
        if not hasattr(lm, "symbols_"):
            raise ValueError("sampling sentences needs a fitted model (its vocabulary)")
        if int(n_words) < 1:
            raise ValueError(f"n_words must be >= 1, got {n_words!r}")
        tokens = [[None] * int(n_words) for _ in symbols]
    else:
        sentences = list(sentences)
        if len(symbols) != len(sentences):
            raise ValueError(f"expected equally many symbols and sentences, got "
                             f"{len(symbols)} and {len(sentences)}")
        tokens = [tokenize(s) for s in sentences]
    if not symbols:
        raise ValueError("expected at least one symbol")
    if hasattr(lm, "symbols_"):
        sym, words = list(lm.symbols_), list(lm.vocabulary_.words)
        n_latent = lm.p_latent_given_symbol_.shape[1]
    else:
        sym = list(dict.fromkeys(symbols))
        words = sorted({w for t in tokens for w in t})
        n_latent = int(lm.n_latent)
    si, wi = {s: i for i, s in enumerate(sym)}, {w: i for i, w in enumerate(words)}
    bad = sorted({s for s in symbols if s not in si} | {w for t in tokens for w in t
                                                         if w is not None and w not in wi})
    if bad:
        raise ValueError(f"symbols or words unknown to the fitted model: {bad}")
    sym_idx = torch.tensor([si[s] for s, t in zip(symbols, tokens, strict=True) for _ in t])
    word_idx = None if sentences is None else torch.tensor([wi[w] for t in tokens for w in t])
    return motion_language_model(sym_idx, word_idx, len(sym), len(words), n_latent)


def enumerated_log_likelihood(model, values: dict, *args) -> float:
    """``log p(observations | values)`` of a model with enumerated discrete latents, by
    ``TraceEnum_ELBO`` on the model conditioned on the continuous sites ``values`` (their
    prior densities are taken out again)."""
    from pyro import poutine
    from pyro.infer import TraceEnum_ELBO

    cond = poutine.condition(model, data=values)

    def guide(*a):
        pass

    elbo = TraceEnum_ELBO(max_plate_nesting=1)
    with torch.no_grad():
        loss = float(elbo.loss(cond, guide, *args))
        tr = poutine.trace(poutine.block(cond, hide=["latent", "word"])).get_trace(*args)
        tr.compute_log_prob()
        prior = sum(float(n["log_prob_sum"]) for n in tr.nodes.values()
                    if n["type"] == "sample" and n["name"] in values)
    return -loss - prior
