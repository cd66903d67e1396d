"""The models of the zoo as Pyro programs, for ``pyro.infer`` (SVI, NUTS, enumeration).

Each function is a Pyro model: its parameters are ``pyro.sample`` sites carrying the priors
EM-MAP uses, and its observations are scored by the model's distribution.

- :func:`thmm_model`: the tHMM. Sites ``transitions`` (N, 2): per state the Dirichlet over
  its two allowed moves (stay, advance; the last state's are stay and exit), concentration
  ``transition_prior``; ``weights`` (N, K), Dirichlet(``weight_prior``) (only when K > 1);
  ``means`` (N, K, D), flat (``ImproperUniform``: EM puts no prior on the means);
  ``scale_tril`` (N, K, D, D), the covariances' Cholesky factors with
  :class:`CovariancePrior`; ``obs``: :class:`~phmm_pyro.distributions.TimeBasedHMMDistribution`
  over the padded sequences, ragged lengths masked, in a plate over sequences.
- :func:`phmm_model`: a PHMM with the continuous environment part of theta as the latent
  site ``env`` (the word part is given) and one observed motion as the site ``obs`` of the
  PHMM's distribution at lambda(theta) (differentiable: NUTS and SVI use autograd).
- :func:`motion_language_model`: symbols -> latent states -> words with the latent state of
  every word enumerated (``config_enumerate``, ``TraceEnum_ELBO``).

MAP by ``pyro.infer.SVI`` with an ``AutoDelta`` guide maximises the same log posterior as
EM-MAP (Dirichlet densities differ from EM's by constants; the covariance prior is written
as a density of the Cholesky factor equal to EM's density of the covariance, with no
Jacobian, so the MAP is the same point): :func:`~phmm_pyro.infer.svi.map_by_svi`. The
inference routines live in :mod:`phmm_pyro.infer` (``svi``, ``mcmc``, ``calibrate``) and are
re-exported here.
"""

from __future__ import annotations

import numpy as np
import pyro
import pyro.distributions as dist
import torch
from pyro.distributions import constraints

from ..distributions.thmm import TimeBasedHMMDistribution
from ..infer.calibrate import calibrate_temperature, env_grid_log_likelihood
from ..infer.em import Prior, initial_params, log_prior
from ..infer.mcmc import env_posterior_nuts
from ..infer.svi import env_map_by_svi, map_by_svi
from ..ops.chain import stay_to_transition
from ..ops.packing import Packed
from ..ops.thmm import DTYPE, THMMParams, left_to_right_mask

__all__ = ["CovariancePrior", "calibrate_temperature", "enumerated_log_likelihood",
           "env_grid_log_likelihood", "env_map_by_svi", "env_posterior_nuts", "map_by_svi",
           "motion_language_model", "motion_language_pyro_model", "phmm_model",
           "sites_to_params", "thmm_init_values", "thmm_log_posterior", "thmm_model"]


class CovariancePrior(dist.TorchDistribution):
    r"""EM-MAP's covariance prior as a density of the Cholesky factor ``L`` of ``S = L L^T``:

    .. math:: \log p(L) = -\tfrac12 (\nu \log|S| + \mathrm{tr}(\Psi S^{-1}))

    (unnormalised: with EM's default ``nu`` it is improper, like a flat prior, and it
    cannot be sampled; use it for MAP or with an initialised MCMC). ``psi`` has shape
    ``batch_shape + (D, D)``.
    """

    arg_constraints = {"psi": constraints.positive_definite, "nu": constraints.positive}
    support = constraints.lower_cholesky

    def __init__(self, psi, nu, batch_shape=None, validate_args=None):
        D = psi.shape[-1]
        batch_shape = psi.shape[:-2] if batch_shape is None else torch.Size(batch_shape)
        self.psi = psi.expand(*batch_shape, D, D)
        self.nu = torch.as_tensor(nu, dtype=psi.dtype, device=psi.device)
        super().__init__(batch_shape, torch.Size((D, D)), validate_args=validate_args)

    def expand(self, batch_shape, _instance=None):
        return CovariancePrior(self.psi.expand(*batch_shape, *self.psi.shape[-2:]), self.nu,
                               batch_shape, validate_args=False)

    def log_prob(self, value):
        logdet = 2 * torch.log(torch.diagonal(value, dim1=-2, dim2=-1)).sum(-1)
        # tr(Psi S^-1) = ||L^-1 C||_F^2 with Psi = C C^T.
        c = torch.linalg.cholesky(self.psi)
        m = torch.linalg.solve_triangular(value, c.expand(*value.shape[:-2], *c.shape[-2:]),
                                          upper=False)
        return -0.5 * (self.nu * logdet + (m ** 2).sum((-1, -2)))

    def sample(self, sample_shape=()):
        raise NotImplementedError("CovariancePrior is an unnormalised MAP prior; initialise "
                                  "the site (e.g. init_to_value) instead of sampling it")


def _moves_to_trans(moves, end_state):
    """(N, 2) stay/move probabilities -> the (N, N) left-to-right matrix."""
    return stay_to_transition(moves[..., 0], end_state)


def sites_to_params(values: dict, end_state: bool = True) -> THMMParams:
    """THMMParams from a dict of :func:`thmm_model` site values (e.g. an AutoDelta's
    ``median()``)."""
    moves = values["transitions"]
    N = moves.shape[-2]
    L = values["scale_tril"]
    K = L.shape[-3]
    if "weights" in values:
        w = values["weights"]
    else:
        w = torch.ones(N, K, dtype=L.dtype, device=L.device)
    if not end_state:
        moves = torch.cat([moves, torch.tensor([[1.0, 0.0]], dtype=moves.dtype,
                                               device=moves.device)], 0)
    return THMMParams(_moves_to_trans(moves, end_state), w, values["means"],
                      L @ L.transpose(-1, -2))


def _check_packed(packed: Packed):
    if packed.group.numel() and int(packed.group.max()) != 0:
        raise ValueError("thmm_model scores the sequences of one model (group 0)")


def thmm_model(packed: Packed, n_states: int, n_components: int, prior: Prior,
               end_state: bool = True):
    """The tHMM as a Pyro model over packed sequences (see module docstring).

    ``prior`` is the EM's :class:`~phmm_pyro.infer.em.Prior` of one model (G = 1).
    Returns the THMMParams of the sampled sites.
    """
    _check_packed(packed)
    N, K = int(n_states), int(n_components)
    x = packed.x
    D = x.shape[-1]
    dev = x.device
    n_rows = N if end_state else N - 1
    conc = torch.full((n_rows, 2), float(prior.transition), dtype=DTYPE, device=dev)
    with pyro.plate("states", n_rows, dim=-1):
        moves = pyro.sample("transitions", dist.Dirichlet(conc))
    values = {"transitions": moves}
    if K > 1:
        with pyro.plate("mixture_states", N, dim=-1):
            values["weights"] = pyro.sample(
                "weights", dist.Dirichlet(torch.full((N, K), float(prior.weight), dtype=DTYPE,
                                                     device=dev)))
    values["means"] = pyro.sample("means", dist.ImproperUniform(
        constraints.real, torch.Size(), torch.Size((N, K, D))))
    values["scale_tril"] = pyro.sample(
        "scale_tril", CovariancePrior(prior.psi[0], prior.nu, (N, K)).to_event(2))
    params = sites_to_params(values, end_state)
    B, T, _ = x.shape
    with pyro.plate("sequences", B, dim=-1):
        pyro.sample("obs", TimeBasedHMMDistribution(
            THMMParams(*(p.expand(B, *p.shape) for p in params)), end_state, duration=T,
            lengths=packed.lengths), obs=x)
    return params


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
    values = {"transitions": moves, "means": p.means,
              "scale_tril": torch.linalg.cholesky(p.covs)}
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
               env_fixed=None):
    """A PHMM's motion model with the continuous environment as the latent site ``env``.

    ``env ~ Uniform(env_low, env_high)`` (P,) (independent; e.g. the training range, widened);
    ``theta = [theta_words, env]``; the observed motion ``sequence`` (T, 1+F) is the site
    ``obs`` of the PHMM's distribution at lambda(theta)
    (:meth:`~phmm_pyro.models.phmm.ParametricHMM.distribution`), so gradients with respect
    to ``env`` are autograd's through theta -> lambda and the HMM likelihood.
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
    x = phmm.thmm.transform(sequence)
    env = pyro.sample("env", dist.Uniform(low, high).to_event(1))
    full = env
    if env_fixed is not None:
        fixed = torch.as_tensor(np.asarray(env_fixed, dtype=np.float64), device=dev)
        full = fixed.masked_scatter(torch.isnan(fixed), env)
    theta = torch.cat([words, full])[None]
    with pyro.poutine.scale(scale=1.0 / float(temperature)):
        pyro.sample("obs", phmm.distribution(theta, duration=x.shape[0]), obs=x[None])
    return env


# Motion-language model --------------------------------------------------------------------


def motion_language_model(symbol_index, word_index, n_symbols: int, n_words: int,
                          n_latent: int, concentration: float = 1.0):
    """Motion symbols -> latent states -> words (Takano & Nakamura) as a Pyro model.

    ``symbol_index``, ``word_index``: LongTensors (W,) of every word token of the training
    sentences with its sentence's symbol. Sites: ``p_latent_given_symbol`` (L, S) and
    ``p_word_given_latent`` (S, V), Dirichlet(``concentration``) rows (1: flat, EM's MLE);
    ``latent`` (W,), each token's latent state, enumerated in parallel; ``word`` observed.
    The enumerated marginal likelihood is ``sum_tokens log sum_s P(w|s) P(s|symbol)``, EM's
    objective.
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
        pyro.sample("word", dist.Categorical(pws[s]), obs=word_index)


def motion_language_pyro_model(lm, symbols, sentences, tokenize):
    """:func:`motion_language_model` of (symbol, sentence) pairs, for a
    :class:`~phmm_pyro.language.MotionLanguageModel` ``lm`` (its fitted symbols and
    vocabulary when fitted, else those of the pairs in order of appearance)."""
    symbols, sentences = list(symbols), list(sentences)
    if len(symbols) != len(sentences) or not symbols:
        raise ValueError(f"expected equally many symbols and sentences (> 0), got "
                         f"{len(symbols)} and {len(sentences)}")
    tokens = [tokenize(s) for s in sentences]
    if hasattr(lm, "symbols_"):
        sym, words = list(lm.symbols_), list(lm.vocabulary_.words)
        n_latent = lm.p_latent_given_symbol_.shape[1]
    else:
        sym = list(dict.fromkeys(symbols))
        words = sorted({w for t in tokens for w in t})
        n_latent = int(lm.n_latent)
    si, wi = {s: i for i, s in enumerate(sym)}, {w: i for i, w in enumerate(words)}
    bad = sorted({s for s in symbols if s not in si} | {w for t in tokens for w in t
                                                         if w not in wi})
    if bad:
        raise ValueError(f"symbols or words unknown to the fitted model: {bad}")
    sym_idx = torch.tensor([si[s] for s, t in zip(symbols, tokens, strict=True) for _ in t])
    word_idx = torch.tensor([wi[w] for t in tokens for w in t])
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
