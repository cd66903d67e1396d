"""Motion-language models: P(words | motion symbol), and sentence -> symbol recognition.

:class:`MotionLanguageModel` (Takano & Nakamura): motion symbols -> latent states -> words,
``P(w | lambda) = sum_s P(w | s) P(s | lambda)``, trained by EM on (symbol, sentence) pairs
(an asymmetric pLSA), with several seeded restarts. :class:`NaiveBayesLanguageModel` is the
ablation without the latent layer: ``P(w | lambda)`` estimated directly with add-alpha
smoothing. Both share one interface:

- ``fit(symbols, sentences)``;
- ``word_log_prob()`` -> (n_symbols, V) array of ``log P(w | lambda)``;
- ``recognize(sentence)`` -> :class:`Recognition` with the symbols ranked by posterior
  ``P(lambda | words) ~ P(lambda) prod_k P(w_k | lambda)`` over the known words.

Unknown words are reported in the result, never silently dropped; a sentence with no
known word raises ``ValueError``.

Modifier words (:mod:`~phmm_pyro.language.modifiers`: words such as the adverbs, found in the
data as those that occur with many symbols at one rate) get one probability shared by every
symbol, ``P(w | lambda) = M q(w)``, with ``M`` the modifiers' share of the training tokens
and ``q`` their pooled frequencies; the other words share the rest, ``(1 - M) P'(w |
lambda)``, ``P'`` fitted on them alone. A modifier therefore cancels in the posterior: a
known modifier never seen with a symbol is no evidence against it. ``modifier_level=None``
switches this off (every word an ordinary word, the models of before).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..ops.backend import logsumexp
from .modifiers import MODIFIER_LEVEL, find_modifiers
from .tokenize import Vocabulary, tokenize

__all__ = ["LANGUAGE_MODELS", "MotionLanguageModel", "NaiveBayesLanguageModel", "Recognition",
           "make_language_model"]


@dataclass(frozen=True)
class Recognition:
    """Result of sentence -> symbol recognition.

    Attributes
    ----------
    symbols : tuple of str
        All symbols, most probable first.
    probabilities : ndarray
        Their posterior probabilities (sum to one), same order.
    tokens : tuple of str
        The sentence's tokens.
    unknown_words : tuple of str
        Tokens not in the vocabulary (ignored by the recognition, reported here).
    """

    symbols: tuple
    probabilities: np.ndarray
    tokens: tuple
    unknown_words: tuple

    @property
    def best(self) -> str:
        return self.symbols[0]

    @property
    def probability(self) -> float:
        return float(self.probabilities[0])


def _array(arrays, key, shape, neg_inf=False):
    """``arrays[key]`` as float64 of exactly ``shape``, finite (``neg_inf``: -inf allowed),
    or ``ValueError`` naming it."""
    if key not in arrays:
        raise ValueError(f"missing tensor {key!r}")
    a = np.asarray(arrays[key], dtype=np.float64)
    if a.shape != tuple(shape):
        raise ValueError(f"{key}: expected shape {tuple(shape)}, got {a.shape}")
    if not (np.isfinite(a) | (neg_inf & (a == -np.inf))).all():
        raise ValueError(f"{key}: contains NaN or inf" + (" (other than -inf)" if neg_inf
                                                          else ""))
    return a


def _numbers(meta, key):
    v = meta.get(key)
    if not isinstance(v, list) or not all(
            isinstance(x, int | float) and not isinstance(x, bool) and np.isfinite(x)
            for x in v):
        raise ValueError(f"{key}: expected a list of finite numbers, got {v!r}")
    return [float(x) for x in v]


def _check_level(level):
    if level is not None and (isinstance(level, bool) or not isinstance(level, int | float)
                              or not 0 < level < 1):
        raise ValueError(f"modifier_level must be None or in (0, 1), got {level!r}")
    return None if level is None else float(level)


class _LanguageModelBase:
    def _check_pairs(self, symbols, sentences):
        symbols, sentences = list(symbols), list(sentences)
        if len(symbols) != len(sentences) or not symbols:
            raise ValueError(f"expected equally many symbols and sentences (> 0), got "
                             f"{len(symbols)} and {len(sentences)}")
        self.symbols_ = tuple(dict.fromkeys(symbols))
        self.vocabulary_ = Vocabulary.from_sentences(sentences)
        sym_idx = {s: i for i, s in enumerate(self.symbols_)}
        counts = np.zeros((len(self.symbols_), len(self.vocabulary_)))
        for sym, sen in zip(symbols, sentences, strict=True):
            for w in tokenize(sen):
                counts[sym_idx[sym], self.vocabulary_.index[w]] += 1
        prior = np.bincount([sym_idx[s] for s in symbols], minlength=len(self.symbols_))
        self.log_prior_ = np.log(prior / prior.sum())
        self.modifiers_ = (() if self.modifier_level is None else find_modifiers(
            symbols, sentences, self.symbols_, self.vocabulary_, self.modifier_level))
        return counts

    def _modifier_part(self, counts):
        """``(mask (V,), M, q (V,))``: the modifier words, their share of the tokens and
        their pooled frequencies (``q`` zero on ordinary words); ``M = 0`` without any."""
        mask = np.zeros(counts.shape[1], dtype=bool)
        mask[[self.vocabulary_.index[w] for w in self.modifiers_]] = True
        n_mod = counts[:, mask].sum(0)
        share = float(n_mod.sum() / counts.sum()) if mask.any() else 0.0
        q = np.zeros(counts.shape[1])
        if mask.any():
            q[mask] = n_mod / n_mod.sum()
        return mask, share, q

    def _check_fitted(self):
        if not hasattr(self, "log_pw_"):
            raise RuntimeError(f"this {type(self).__name__} is not fitted yet; call fit first")

    # State ------------------------------------------------------------------------------
    #: Fitted attributes :meth:`state_dict` stores (subclasses extend it).
    FITTED = ("symbols_", "vocabulary_", "log_prior_", "log_pw_", "modifiers_")

    def hyperparameters(self) -> dict:
        """The ``__init__`` arguments, JSON-able."""
        raise NotImplementedError

    def state_dict(self) -> tuple[dict, dict]:
        """``(arrays, meta)``: ``log_prior`` (S,) and ``log_pw`` (S, V) (and the latent
        model's factors) as NumPy arrays; JSON-able metadata with ``kind``, the
        hyper-parameters, ``symbols`` and ``vocabulary``. Raises ``RuntimeError`` if the
        model is not fitted or has a fitted attribute (trailing underscore) it does not know
        how to store, so that a new attribute cannot be lost silently."""
        self._check_fitted()
        unknown = sorted(k for k in vars(self) if k.endswith("_") and not k.startswith("_")
                         and k not in self.FITTED)
        if unknown:
            raise RuntimeError(f"{type(self).__name__}.state_dict does not store {unknown}; "
                               "add them to FITTED and to state_dict / from_state")
        arrays = {"log_prior": np.asarray(self.log_prior_, dtype=np.float64),
                  "log_pw": np.asarray(self.log_pw_, dtype=np.float64)}
        meta = {"kind": self.kind, "hyper": self.hyperparameters(),
                "symbols": list(self.symbols_), "vocabulary": list(self.vocabulary_.words),
                "modifiers": list(self.modifiers_)}
        self._store_extra(arrays, meta)
        return arrays, meta

    def _store_extra(self, arrays, meta):
        pass

    @classmethod
    def from_state(cls, arrays, meta):
        """Rebuild a fitted model from :meth:`state_dict`'s output, checking every shape
        and value (``ValueError`` naming the entry otherwise)."""
        if meta.get("kind") != cls.kind:
            raise ValueError(f"the state is of a {meta.get('kind')!r} language model, not "
                             f"{cls.kind!r}")
        try:
            lm = cls(**dict(meta.get("hyper", {})))
        except TypeError as e:
            raise ValueError(f"{cls.kind} language model settings: {e}") from e
        symbols = meta.get("symbols")
        if (not isinstance(symbols, list) or not symbols
                or len(set(map(repr, symbols))) != len(symbols)):
            raise ValueError(f"symbols: expected a non-empty list of distinct names, got "
                             f"{symbols!r}")
        lm.symbols_ = tuple(symbols)
        lm.vocabulary_ = Vocabulary(meta.get("vocabulary") or ())
        S, V = len(lm.symbols_), len(lm.vocabulary_)
        lm.log_prior_ = _array(arrays, "log_prior", (S,))
        # log P(w | symbol) may be -inf (a word never seen with a symbol, no smoothing).
        lm.log_pw_ = _array(arrays, "log_pw", (S, V), neg_inf=True)
        mods = meta.get("modifiers", [])  # files written before modifiers have none
        if (not isinstance(mods, list) or len(set(map(repr, mods))) != len(mods)
                or not all(isinstance(w, str) and w in lm.vocabulary_ for w in mods)):
            raise ValueError(f"modifiers: expected distinct vocabulary words, got {mods!r}")
        lm.modifiers_ = tuple(mods)
        lm._load_extra(arrays, meta)
        return lm

    def _load_extra(self, arrays, meta):
        pass

    def word_log_prob(self) -> np.ndarray:
        """``log P(w | lambda)``, shape (n_symbols, V)."""
        self._check_fitted()
        return self.log_pw_

    def score_tokens(self, tokens: Sequence[str]) -> np.ndarray:
        """``log P(lambda) + sum_k log P(w_k | lambda)`` over known tokens, per symbol."""
        self._check_fitted()
        idx = [self.vocabulary_.index[t] for t in tokens if t in self.vocabulary_]
        return self.log_prior_ + self.log_pw_[:, idx].sum(1)

    def recognize(self, sentence) -> Recognition:
        """Rank the motion symbols for a sentence."""
        self._check_fitted()
        tokens = tokenize(sentence)
        unknown = [t for t in tokens if t not in self.vocabulary_]
        if len(unknown) == len(tokens):
            raise ValueError(f"no known word in {sentence!r} (unknown: {unknown}); the "
                             f"vocabulary is {list(self.vocabulary_.words)}")
        scores = self.score_tokens(tokens)
        post = np.exp(scores - logsumexp(scores))
        order = np.argsort(-post, kind="stable")
        return Recognition(tuple(self.symbols_[i] for i in order), post[order], tuple(tokens),
                           tuple(unknown))


class NaiveBayesLanguageModel(_LanguageModelBase):
    """``P(w | lambda)`` with add-alpha smoothing, no latent layer (the ablation).

    Parameters
    ----------
    alpha : float
        Pseudo-count per (symbol, word); with modifiers, per (symbol, ordinary word) and per
        modifier in the pooled ``q``.
    modifier_level : float or None
        Level of the test that finds modifier words (module docstring); ``None``: none.
    """

    kind = "naive"

    def __init__(self, alpha: float = 0.1, modifier_level: float | None = MODIFIER_LEVEL):
        if not alpha > 0:
            raise ValueError(f"alpha must be > 0, got {alpha!r}")
        self.alpha = alpha
        self.modifier_level = _check_level(modifier_level)

    def hyperparameters(self) -> dict:
        return {"alpha": float(self.alpha), "modifier_level": self.modifier_level}

    def fit(self, symbols, sentences):
        """``P(w | lambda) = (n + alpha) / (N + alpha V)`` over ordinary words, times
        ``1 - M``; ``M q(w)`` with ``q`` add-alpha pooled frequencies over modifiers."""
        counts = self._check_pairs(symbols, sentences)
        mask, share, _ = self._modifier_part(counts)
        num = (counts + self.alpha) * ~mask
        pw = (1 - share) * num / num.sum(1, keepdims=True)
        if mask.any():
            pooled = (counts.sum(0) + self.alpha) * mask
            pw = pw + share * pooled / pooled.sum()
        self.log_pw_ = np.log(pw)
        return self


class MotionLanguageModel(_LanguageModelBase):
    """Motion symbols -> latent states -> words, by EM with restarts (Takano & Nakamura).

    The number of latent states follows the number of symbols by default: with a fixed small
    number, symbols must share states, and beyond a handful of primitives shared states merge
    symbols whose sentences differ (8 states recognise 37 % of LASA's 30 shape names). EM
    runs once from an informed start (each symbol's own word frequencies on its own state,
    the naive model's solution, which is the maximum-likelihood fit when there are at least
    as many states as symbols) and from ``n_restarts - 1`` seeded random starts; among the
    runs that recognise every training sentence as its own symbol, the one with the highest
    log-likelihood is kept (docs/design.md section 7).

    Parameters
    ----------
    n_latent : int or None
        Number of latent states s; ``None`` (default): one per symbol.
    n_restarts : int
        EM runs (the informed start plus seeded random starts).
    max_iter, tol : EM stopping (relative log-likelihood gain).
    smoothing : float
        Floor mixed into ``P(w | s)`` after training (``(1 - e) P + e / V``), so that a word
        never seen with a symbol is improbable rather than impossible.
    seed : int
    modifier_level : float or None
        Level of the test that finds modifier words (module docstring); ``None``: none.
        With modifiers, one more latent state, the *modifier state*, holds them: ``P(w |
        s_mod) = q(w)`` and ``P(s_mod | lambda) = M`` for every symbol; the other states
        are fitted by EM on the ordinary words alone (the maximum-likelihood fit under that
        structure, since the likelihood then factorises).

    Attributes
    ----------
    p_word_given_latent_ : (n_latent, V)
    p_latent_given_symbol_ : (n_symbols, n_latent)
    n_latent_ : int
        The number of latent states of the ordinary words (the modifier state, when there
        are modifiers, is one more: the tables have ``n_latent_ + 1`` states then).
    modifiers_ : tuple of str
        The modifier words found in the training pairs.
    history_ : list of float
        EM's log-likelihood of the training tokens per iteration of the kept restart
        (non-decreasing), at EM's own tables, *before* ``smoothing``: the fitted (smoothed)
        tables score the tokens lower; :meth:`log_likelihood` gives that value.
    log_likelihoods_ : list of float
        Final log-likelihood of every restart.
    training_recognition_ : float
        Fraction of the distinct training (symbol, sentence) pairs recognised by the kept run.
    """

    kind = "latent"
    FITTED = _LanguageModelBase.FITTED + (
        "n_latent_", "history_", "log_likelihoods_", "training_recognition_",
        "p_word_given_latent_", "p_latent_given_symbol_")

    def __init__(self, n_latent: int | None = None, n_restarts: int = 5, max_iter: int = 500,
                 tol: float = 1e-10, smoothing: float = 1e-3, seed: int = 0,
                 modifier_level: float | None = MODIFIER_LEVEL):
        if (n_latent is not None and n_latent < 1) or n_restarts < 1:
            raise ValueError("n_latent (or None) and n_restarts must be >= 1")
        self.n_latent = n_latent
        self.n_restarts = n_restarts
        self.max_iter = max_iter
        self.tol = tol
        self.smoothing = smoothing
        self.seed = seed
        self.modifier_level = _check_level(modifier_level)

    def hyperparameters(self) -> dict:
        return {"n_latent": None if self.n_latent is None else int(self.n_latent),
                "n_restarts": int(self.n_restarts), "max_iter": int(self.max_iter),
                "tol": float(self.tol), "smoothing": float(self.smoothing),
                "seed": int(self.seed), "modifier_level": self.modifier_level}

    def _store_extra(self, arrays, meta):
        arrays["p_word_given_latent"] = np.asarray(self.p_word_given_latent_, dtype=np.float64)
        arrays["p_latent_given_symbol"] = np.asarray(self.p_latent_given_symbol_,
                                                     dtype=np.float64)
        meta.update({"n_latent": int(self.n_latent_),
                     "history": [float(h) for h in self.history_],
                     "log_likelihoods": [float(h) for h in self.log_likelihoods_],
                     "training_recognition": float(self.training_recognition_)})

    def _load_extra(self, arrays, meta):
        L = meta.get("n_latent")
        if isinstance(L, bool) or not isinstance(L, int) or L < 1:
            raise ValueError(f"n_latent: expected an int >= 1, got {L!r}")
        S, V = len(self.symbols_), len(self.vocabulary_)
        self.n_latent_ = L
        L += bool(self.modifiers_)  # the modifier state
        self.p_word_given_latent_ = _array(arrays, "p_word_given_latent", (L, V))
        self.p_latent_given_symbol_ = _array(arrays, "p_latent_given_symbol", (S, L))
        self.history_ = _numbers(meta, "history")
        self.log_likelihoods_ = _numbers(meta, "log_likelihoods")
        rec = _numbers({"training_recognition": [meta.get("training_recognition")]},
                       "training_recognition")[0]
        if not 0 <= rec <= 1:
            raise ValueError(f"training_recognition: expected a fraction, got {rec}")
        self.training_recognition_ = rec

    @staticmethod
    def _informed_start(counts, n_latent):
        """Symbol i on state i mod S, each state the word frequencies of its symbols."""
        L, V = counts.shape
        psl = np.full((L, n_latent), 1e-3)
        psl[np.arange(L), np.arange(L) % n_latent] = 1.0
        psl /= psl.sum(1, keepdims=True)
        pws = np.full((n_latent, V), 1e-3)
        np.add.at(pws, np.arange(L) % n_latent, counts / np.maximum(counts.sum(1, keepdims=True),
                                                                    1.0))
        return pws / pws.sum(1, keepdims=True), psl

    @staticmethod
    def _em(counts, n_latent, rng, max_iter, tol, start=None):
        L, V = counts.shape
        if start is None:
            pws = rng.dirichlet(np.ones(V), size=n_latent)  # P(w | s)
            psl = rng.dirichlet(np.ones(n_latent), size=L)  # P(s | lambda)
        else:
            pws, psl = start
        history = []
        tiny = 1e-300
        for _ in range(max_iter):
            pwl = psl @ pws  # (L, V)
            ll = float((counts * np.log(np.maximum(pwl, tiny))).sum())
            history.append(ll)
            if len(history) > 1 and history[-1] - history[-2] <= tol * abs(history[-2]):
                break
            # E: q(s | lambda, w) = P(w|s) P(s|lambda) / P(w|lambda); M: expected counts.
            ratio = counts / np.maximum(pwl, tiny)  # (L, V)
            n_sw = pws * (psl.T @ ratio)  # (S, V): sum_lambda n q
            n_ls = psl * (ratio @ pws.T)  # (L, S): sum_w n q
            pws = n_sw / np.maximum(n_sw.sum(1, keepdims=True), tiny)
            psl = n_ls / np.maximum(n_ls.sum(1, keepdims=True), tiny)
        return pws, psl, history

    @staticmethod
    def _with_modifier_state(pws, psl, share, q):
        """Append the modifier state: row ``q`` to P(w | s), column ``share`` to P(s |
        lambda) (the other states scaled by ``1 - share``); unchanged when ``share = 0``."""
        if share == 0:
            return pws, psl
        return (np.vstack([pws, q[None]]),
                np.hstack([(1 - share) * psl, np.full((psl.shape[0], 1), share)]))

    def fit(self, symbols, sentences):
        symbols, sentences = list(symbols), list(sentences)
        counts = self._check_pairs(symbols, sentences)
        mask, share, q = self._modifier_part(counts)
        core = counts * ~mask  # the ordinary words' counts: what EM fits
        # The modifier tokens' part of the log-likelihood, the same at every iteration.
        const = (float(core.sum() * np.log1p(-share)
                       + (counts[:, mask].sum(0) * np.log(share * q[mask])).sum())
                 if share > 0 else 0.0)
        n_latent = len(self.symbols_) if self.n_latent is None else int(self.n_latent)
        pairs = sorted(set(zip(symbols, sentences, strict=True)))
        V = counts.shape[1]
        best, best_key = None, None
        self.log_likelihoods_ = []
        for r in range(self.n_restarts):
            rng = np.random.default_rng([self.seed, r])
            start = self._informed_start(core, n_latent) if r == 0 else None
            pws, psl, hist = self._em(core, n_latent, rng, self.max_iter, self.tol, start)
            pws, psl = self._with_modifier_state(pws, psl, share, q)
            hist = [h + const for h in hist]
            self.log_likelihoods_.append(hist[-1])
            self.log_pw_ = np.log(psl @ ((1 - self.smoothing) * pws + self.smoothing / V))
            recognised = np.mean([self.recognize(sen).best == sym for sym, sen in pairs])
            key = (recognised, hist[-1])
            if best_key is None or key > best_key:
                best, best_key = (pws, psl, hist), key
        pws, psl, self.history_ = best
        self.n_latent_ = n_latent
        self.training_recognition_ = float(best_key[0])
        pws = (1 - self.smoothing) * pws + self.smoothing / V
        self.p_word_given_latent_ = pws
        self.p_latent_given_symbol_ = psl
        self.log_pw_ = np.log(psl @ pws)
        return self


    def log_likelihood(self, symbols, sentences) -> float:
        """``sum_tokens log P(w | symbol)`` of (symbol, sentence) pairs at the fitted
        (smoothed) tables: the enumerated marginal of :meth:`pyro_model` (``history_``
        holds EM's values before smoothing)."""
        self._check_fitted()
        total = 0.0
        for sym, sen in zip(symbols, sentences, strict=True):
            if sym not in self.symbols_:
                raise ValueError(f"unknown symbol {sym!r}")
            tokens = tokenize(sen)
            unknown = [t for t in tokens if t not in self.vocabulary_]
            if unknown:
                raise ValueError(f"words unknown to the fitted model: {unknown}")
            idx = [self.vocabulary_.index[t] for t in tokens]
            total += float(self.log_pw_[self.symbols_.index(sym), idx].sum())
        return total

    def pyro_model(self, symbols, sentences=None, n_words: int = 5):
        """This model as a Pyro program of (symbol, sentence) pairs, the latent state of
        every word enumerated (``config_enumerate`` / ``TraceEnum_ELBO``); with
        ``sentences=None`` it samples ``n_words`` words per symbol (``Predictive``): see
        :func:`phmm_pyro.models.pyro_models.motion_language_model`."""
        from ..models.pyro_models import motion_language_pyro_model

        return motion_language_pyro_model(self, symbols, sentences, tokenize, n_words)


LANGUAGE_MODELS = {"latent": MotionLanguageModel, "naive": NaiveBayesLanguageModel}


def make_language_model(kind: str = "latent", **kwargs):
    """A motion-language model by name (``latent`` or ``naive``)."""
    if kind not in LANGUAGE_MODELS:
        raise ValueError(f"unknown language model {kind!r}; expected one of "
                         f"{sorted(LANGUAGE_MODELS)}")
    return LANGUAGE_MODELS[kind](**kwargs)
