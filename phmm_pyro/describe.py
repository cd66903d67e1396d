"""Motion -> sentence: describe an observed trajectory in words (docs/design.md section 7).

1. Encode the trajectory invariantly.
2. Recognise the primitive by the likelihood of each primitive's tHMM (the PHMM with
   f = 0). Within it, score the trajectory under the parameterised tHMM for every candidate
   theta - the word vectors of the primitive's training sentences, crossed with the known
   environment values or, for an unknown feature, a grid of values (one batched pass): the
   best theta estimates the adverb and, by maximum likelihood over the grid, any unknown
   environment feature (e.g. the box size). The grid's best value of the unknown features
   is then refined by bounded L-BFGS on the likelihood with autograd gradients through the
   PHMM (:func:`phmm_pyro.infer.map.env_map`), within the grid's range.
3. Say only what the training sentences license (:func:`licensed_sentences`): a training
   sentence of the primitive, or one with its variant words (the words that differ between
   the primitive's training sentences: its adverbs) placed where they were taught. Among
   those whose variant words are exactly those of the estimated theta (the motion decides
   the adverb), the bigram score plus the motion-language posterior of the primitive
   picks the sentence. A free search over the vocabulary said "go to the box left of the
   box" for some demos; a licensed sentence is grammatical by construction.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import torch
from scipy.special import logsumexp

from .language import BigramModel, tokenize
from .ops.gaussian import mvn_log_prob

__all__ = ["Description", "adverb_log_prob", "choose_words", "describe_motion",
           "env_uncertainty", "licensed_sentences", "refine_env", "variant_words"]


@dataclass(frozen=True)
class Description:
    """Result of :func:`describe_motion`.

    Attributes
    ----------
    primitive : str
    probabilities : dict primitive -> posterior probability
    sentence : str
    theta : ndarray
        theta of the chosen sentence with the estimated environment.
    env : dict
        Known and estimated environment features.
    log_likelihood : float
        Of the trajectory under the chosen primitive and the estimated theta.
    candidates : list of (sentence, score)
        Up to ten sentence candidates with their bigram + motion-language score
        (``log P_bigram(s) + log P(primitive | s)``), best first.
    env_interval : dict or None
        With ``uncertainty=True``: estimated feature -> ``(mean, low, high)``, the posterior
        mean and central 90 % interval (:func:`env_uncertainty`).
    env_posterior : dict or None
        With ``uncertainty=True``: estimated feature -> ``{"map", "mean", "low", "high"}``,
        and ``"_method"`` (``laplace`` or ``nuts``), ``"_temperature"`` (feature -> the
        likelihood temperature used), ``"_level"``.
    novel : bool
        The motion is unlike everything taught (:mod:`phmm_pyro.system.novelty`);
        ``novelty`` says why, one reason per check that fired.
    """

    primitive: str
    probabilities: dict
    sentence: str
    theta: np.ndarray
    env: dict
    log_likelihood: float
    candidates: list
    env_interval: dict | None = None
    env_posterior: dict | None = None
    novel: bool = False
    novelty: tuple = ()


def _env_grid(lib, env, unknown_grid):
    names = lib.env_names
    grids = []
    for n in names:
        if n in env:
            v = float(env[n])
            if not np.isfinite(v):
                raise ValueError(f"environment feature {n!r} must be finite, got {v!r}")
            grids.append(np.array([v]))
        elif n in unknown_grid:
            grids.append(np.asarray(unknown_grid[n], dtype=np.float64))
        else:
            raise ValueError(f"environment feature {n!r} is neither given nor to be estimated "
                             f"(pass env={{{n!r}: ...}} or unknown={{{n!r}: grid}})")
    extra = [k for k in [*env, *unknown_grid] if k not in names]
    if extra:
        raise ValueError(f"unknown environment feature(s) {extra}; expected {list(names)}")
    mesh = np.meshgrid(*grids, indexing="ij")
    return np.stack([m.ravel() for m in mesh], axis=1) if names else np.zeros((1, 0))


def variant_words(sentences: Sequence[str]) -> set:
    """Words in some but not all of a primitive's training sentences (its adverbs)."""
    sets = [set(tokenize(x)) for x in sentences]
    return set.union(*sets) - set.intersection(*sets) if sets else set()


def licensed_sentences(training_sentences: Mapping[str, Sequence[str]],
                       primitive: str) -> list[str]:
    """The sentences ``describe`` may say for ``primitive``, in a stable order.

    Licensed: a training sentence of the primitive, or its base (a training sentence of
    the primitive without its variant words) with variant words inserted at a position
    where the primitive's training sentences taught each of them - counted from the end of
    the sentence or from its start, as taught.
    """
    own = list(dict.fromkeys(" ".join(tokenize(x)) for x in training_sentences[primitive]))
    varying = variant_words(own)
    def positions(sents):
        out = {}  # word -> set of ("start"/"end", offset)
        for x in sents:
            tok = tokenize(x)
            for i, w in enumerate(tok):
                if w in varying:
                    out.setdefault(w, set()).update({("start", i), ("end", len(tok) - 1 - i)})
        return out

    taught = positions(own)  # the variant words occur in the primitive's own sentences
    bases = list(dict.fromkeys(" ".join(w for w in x.split() if w not in varying)
                               for x in own))
    out = list(own)
    for base in bases:
        tok = base.split()
        for w in sorted(taught):
            for side, k in sorted(taught[w]):
                i = k if side == "start" else len(tok) - k
                if 0 <= i <= len(tok):
                    cand = " ".join(tok[:i] + [w] + tok[i:])
                    if cand not in out:
                        out.append(cand)
    return out


def describe_motion(lib, language_model, bigram: BigramModel, t, xy,
                    env: Mapping[str, float] | None = None,
                    unknown: Mapping[str, Sequence[float]] | None = None,
                    training_sentences: Mapping[str, Sequence[str]] | None = None,
                    uncertainty: bool = False, temperature=None,
                    num_samples: int = 100, seed: int = 0, refine: bool = True,
                    calibration=None, method: str | None = None,
                    novelty=None) -> Description:
    """Describe a trajectory ``(t, xy)``; see the module docstring.

    Parameters
    ----------
    lib : PrimitiveLibrary
    language_model : a fitted motion-language model (``word_log_prob``, ``symbols_``)
    bigram : fitted BigramModel
    env : known environment features
    unknown : feature -> grid of candidate values to estimate by maximum likelihood
    training_sentences : primitive -> its training sentences (required): their word
        vectors are the candidate theta_l, and they license what may be said
    uncertainty : bool
        The posterior of the estimated environment features (a uniform prior over each
        feature's grid range, jointly): MAP (the refined estimate), posterior mean and
        90 % interval per feature, by the tempered Laplace approximation or NUTS
        (``method``; ``num_samples`` draws after as many warm-up steps):
        :func:`env_uncertainty`. ``QueryError`` when no feature is unknown.
    temperature : float or mapping feature -> float, optional
        Likelihood temperature of that posterior, one for every feature or one per feature;
        default ``calibration``'s (an
        :class:`~phmm_pyro.infer.env_posterior.EnvCalibration`, one per feature, calibrated
        on held-out folds at training time). 1 is the tHMM's own likelihood, whose intervals
        are far too narrow (it treats the samples as independent given the states). NUTS
        tempers with one number: the largest of them.
    """
    env, unknown = dict(env or {}), dict(unknown or {})
    if uncertainty and not unknown:
        from .errors import QueryError

        raise QueryError("uncertainty=True needs an unknown environment feature: every one "
                         "is given (leave one out of env to get its posterior)")
    grid = _env_grid(lib, env, unknown)
    z = lib.encoder.encode(t, xy)
    seq = np.column_stack([np.asarray(t, dtype=np.float64), z.values])
    if training_sentences is None:
        raise ValueError("training_sentences is required: primitive -> its training sentences")
    best = {}
    for prim, phmm in lib.phmms.items():
        sents = sorted(set(training_sentences[prim]))
        thetas, labels = [], []
        for s in sents:
            words, _ = lib.vocabulary.encode(s)
            for g in grid:
                thetas.append(np.concatenate([words, g]))
                labels.append((s, tuple(g)))
        thetas = np.array(thetas)
        par = phmm.parameters(thetas)
        ll = phmm.thmm.score_under(seq, par.params)
        k = int(np.argmax(ll))
        best[prim] = (float(ll[k]), labels[k], thetas[k], phmm.thmm.score(seq))
    names = list(best)
    # The primitive by the likelihood of its tHMM (f = 0): maximising over theta as well
    # lets a detour with a tiny box explain a straight line (measured: 93.7 % vs 96.8 %
    # right on held-out demos); theta is then estimated within the recognised primitive.
    lls = np.array([best[p][3] for p in names])
    post = np.exp(lls - logsumexp(lls))
    prim = names[int(np.argmax(lls))]
    reasons = () if novelty is None else novelty.check(
        t, xy, getattr(z, "speed", None), prim, float(lls.max()) / len(seq), float(post.max()))
    _, (_, env_values), theta_hat, _ = best[prim]
    env_hat = dict(zip(lib.env_names, map(float, env_values), strict=True))
    log_lik = best[prim][0]
    if refine and unknown:
        env_hat, log_lik = refine_env(lib.phmms[prim], seq, theta_hat[: len(lib.vocabulary)],
                                      lib.env_names, env, unknown, env_hat)
        theta_hat = np.concatenate([theta_hat[: len(lib.vocabulary)], list(env_hat.values())])
    # The adverb: by the effect coordinates the modifiers drive (see adverb_log_prob).
    words_hat = choose_words(lib, prim, seq, training_sentences[prim], env_hat,
                             theta_hat[: len(lib.vocabulary)])
    if not np.array_equal(words_hat, theta_hat[: len(lib.vocabulary)]):
        if refine and unknown:
            env_hat, log_lik = refine_env(lib.phmms[prim], seq, words_hat, lib.env_names, env,
                                          unknown, env_hat)
        theta_hat = np.concatenate([words_hat, list(env_hat.values())])
        log_lik = float(lib.phmms[prim].thmm.score_under(
            seq, lib.phmms[prim].parameters(theta_hat[None]).params)[0])
    # Licensed sentences with exactly the variant words (adverbs) of the estimated theta,
    # ranked by bigram + motion-language score: the motion decides the adverb.
    varying = variant_words(training_sentences[prim])
    wanted = set(lib.vocabulary.decode(theta_hat[: len(lib.vocabulary)])) & varying
    sym = list(language_model.symbols_).index(prim)
    ranked = []
    for cand in licensed_sentences(training_sentences, prim):
        if set(cand.split()) & varying != wanted:
            continue
        sc = language_model.score_tokens(cand.split())
        ranked.append((cand, float(bigram.log_prob(cand) + sc[sym] - logsumexp(sc))))
    ranked.sort(key=lambda x: -x[1])
    if not ranked:  # cannot happen: theta_hat comes from a training sentence of prim
        ranked = [(" ".join(tokenize(best[prim][1][0])), float("nan"))]
    sentence = ranked[0][0]
    interval = posterior = None
    if uncertainty:
        posterior = env_uncertainty(lib.phmms[prim], seq, theta_hat[: len(lib.vocabulary)],
                                    lib.env_names, env, unknown, env_hat, temperature,
                                    num_samples=num_samples, seed=seed,
                                    calibration=calibration, method=method, is_map=refine)
        interval = {n: (v["mean"], v["low"], v["high"]) for n, v in posterior.items()
                    if not n.startswith("_")}
        env_hat.update({n: v["map"] for n, v in posterior.items() if not n.startswith("_")})
    words, _ = lib.vocabulary.encode(sentence)
    theta = np.concatenate([words, list(env_hat.values())])
    return Description(prim, {n: float(p) for n, p in zip(names, post, strict=True)}, sentence,
                       theta, env_hat, log_lik, ranked[:10], interval, posterior,
                       bool(reasons), reasons)


def adverb_log_prob(lib, primitive: str, sequence, thetas) -> np.ndarray | None:
    """log p(f_d | theta) (Q,) of the motion's own effect coordinates under each candidate
    theta (Q, P): ``f_d`` measured on ``sequence`` ([t, features]) as the training demos'
    are (the layout's ``encode``, after a one-step adaptation for the layouts that need
    one), ``f(theta)`` the PHMM's prediction (``change``), and independent Gaussian
    residuals per coordinate whose variances are pooled over the library's training demos
    (their own f against the prediction at their theta). ``None`` where the predictions
    do not depend on the candidates (``dependency=none``). Why not the tHMM likelihood:
    docs/design.md, "Describe's adverb"."""
    phmm = lib.phmms[primitive]

    def predict(p, theta):  # f(theta) (Q, M) as p decodes it
        x = torch.as_tensor(np.asarray(theta, dtype=np.float64), dtype=p.lambda_bar.means.dtype,
                            device=p.device)
        return p.change(x)[0].cpu().numpy()

    with torch.no_grad():
        pred = predict(phmm, thetas)
        if np.ptp(pred, axis=0).max() <= 0:
            return None
        res = [p.f_ + p.f_offset_.cpu().numpy() - predict(p, p.theta_)
               for p in lib.phmms.values() if p.layout.size == phmm.layout.size]
        var = np.maximum(np.mean(np.concatenate(res) ** 2, axis=0), 1e-8)
        adapted = None
        if phmm.layout.needs_adaptation:
            from .infer.adapt import adapt_to_demos
            adapted = adapt_to_demos(phmm.thmm, [sequence], phmm.n_adapt_iter, phmm.relevance)
        f_d = phmm.layout.encode(adapted, phmm.thmm.params_, thmm=phmm.thmm,
                                 sequences=[sequence]).cpu().numpy()[0]
    return np.asarray(mvn_log_prob(f_d[None], pred, np.diag(var)[None]), dtype=np.float64)


def choose_words(lib, primitive, sequence, sentences, env_hat, words_hat) -> np.ndarray:
    """The word vector, among those of ``sentences`` (the primitive's training sentences),
    that maximises :func:`adverb_log_prob` at ``env_hat``; ``words_hat`` (the tHMM
    likelihood's choice) where the coordinates cannot tell the candidates apart."""
    words = np.unique(np.stack([lib.vocabulary.encode(x)[0] for x in sentences]), axis=0)
    env_values = np.array([env_hat[n] for n in lib.env_names], dtype=np.float64)
    thetas = np.column_stack([words, np.tile(env_values, (len(words), 1))])
    scores = adverb_log_prob(lib, primitive, sequence, thetas)
    if scores is None or not np.isfinite(scores).all():
        return np.asarray(words_hat, dtype=np.float64)
    return words[int(np.argmax(scores))].astype(np.float64)


def refine_env(phmm, sequence, theta_words, env_names, env, unknown, start) -> tuple[dict, float]:
    """MAP of the unknown environment features of one motion by bounded L-BFGS with
    autograd gradients (:func:`phmm_pyro.infer.map.env_map`), from ``start`` (feature ->
    value, e.g. the grid's best), within each feature's grid range: the candidates the
    caller allows, and the prior box of :func:`env_uncertainty` (bounded to the training
    range alone, the estimate sat on its edge while the posterior's MAP lay beyond it).
    Returns the env (all features) and the log-likelihood there."""
    from .infer.map import env_map

    names = [n for n in env_names if n not in env]
    low = [float(np.min(unknown[n])) for n in names]
    high = [float(np.max(unknown[n])) for n in names]
    fixed = np.array([float(env[n]) if n in env else np.nan for n in env_names])
    values, ll = env_map(phmm, sequence, theta_words, fixed, np.array(low), np.array(high),
                         [float(start[n]) for n in names])
    out = dict(start)
    out.update({n: float(v) for n, v in zip(names, values, strict=True)})
    return out, ll


def env_uncertainty(phmm, sequence, theta_words, env_names, env, unknown, start,
                    temperature=None, level: float | None = None,
                    num_samples: int = 100, seed: int = 0, calibration=None,
                    method: str | None = None, is_map: bool = True) -> dict:
    """Posterior of the unknown environment features of one motion under a PHMM, with a
    uniform prior over each feature's range in ``unknown``, at ``temperature`` (one number
    or feature -> number; default ``calibration``'s, per feature):
    :func:`phmm_pyro.system.uncertainty.posterior_summary` (the tempered Laplace
    approximation at the MAP ``start``, or NUTS with ``method="nuts"`` at the largest of the
    temperatures). Returns feature -> ``{"map", "mean", "low", "high"}`` and ``"_method"``,
    ``"_temperature"`` (feature -> temperature),
    ``"_level"``."""
    from .system.uncertainty import posterior_summary

    return posterior_summary(phmm, sequence, theta_words, env_names, env, unknown, start,
                             calibration, is_map, method=method, level=level,
                             temperature=temperature, num_samples=num_samples, seed=seed)
