"""Word bigram natural-language model with sentence boundaries and add-alpha smoothing."""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from .tokenize import UNKNOWN, Vocabulary, tokenize

__all__ = ["BigramModel", "BOS", "EOS"]

BOS, EOS = "<s>", "</s>"


class BigramModel:
    """``P(w_1..w_n) = prod_k P(w_k | w_{k-1})`` with ``w_0 = <s>`` and ``w_{n+1} = </s>``.

    ``P(b | a) = (count(a, b) + alpha) / (count(a) + alpha |V'|)`` where V' holds the
    vocabulary, ``</s>`` and ``<unk>`` (unknown words share one token), so every sequence has
    non-zero probability and the distribution over next tokens sums to one.

    Parameters
    ----------
    alpha : float
        Add-alpha smoothing (> 0).
    """

    def __init__(self, alpha: float = 0.1):
        if not alpha > 0:
            raise ValueError(f"alpha must be > 0, got {alpha!r}")
        self.alpha = alpha

    def fit(self, sentences: Iterable[str], vocabulary: Vocabulary | None = None):
        sentences = list(sentences)
        if not sentences:
            raise ValueError("BigramModel.fit needs at least one sentence")
        self.vocabulary_ = vocabulary or Vocabulary.from_sentences(sentences)
        self.tokens_ = (BOS, *self.vocabulary_.words, UNKNOWN, EOS)
        idx = {t: i for i, t in enumerate(self.tokens_)}
        counts = np.zeros((len(self.tokens_), len(self.tokens_)))
        for s in sentences:
            seq = [BOS, *self._map(tokenize(s)), EOS]
            for a, b in zip(seq, seq[1:], strict=False):
                counts[idx[a], idx[b]] += 1
        self._idx = idx
        self._set_counts(counts)
        return self

    def _set_counts(self, counts):
        self.counts_ = counts
        # <s> is never a successor; every other token can be.
        succ = np.ones(len(self.tokens_), dtype=bool)
        succ[self._idx[BOS]] = False
        num = (counts + self.alpha) * succ
        with np.errstate(divide="ignore"):  # log P(<s> | .) = -inf by construction
            self.log_prob_ = np.log(num / num.sum(1, keepdims=True))

    def _map(self, tokens):
        return [t if t in self.vocabulary_ else UNKNOWN for t in tokens]

    def _check(self):
        if not hasattr(self, "log_prob_"):
            raise RuntimeError("this BigramModel is not fitted yet; call fit first")

    def log_prob_tokens(self, tokens: list[str]) -> float:
        """Log-probability of a token sequence (boundaries added)."""
        self._check()
        seq = [BOS, *self._map(tokens), EOS]
        return float(sum(self.log_prob_[self._idx[a], self._idx[b]]
                         for a, b in zip(seq, seq[1:], strict=False)))

    def log_prob(self, sentence: str) -> float:
        """Log-probability of a sentence (tokenised as everywhere in the library)."""
        return self.log_prob_tokens(tokenize(sentence))

    def transition(self, a: str, b: str) -> float:
        """``log P(b | a)`` for tokens (``<s>``/``</s>`` allowed)."""
        self._check()
        return float(self.log_prob_[self._idx[a], self._idx[b]])

    # State ------------------------------------------------------------------------------
    #: Fitted attributes: :meth:`state_dict` stores the first two, :meth:`from_state`
    #: derives the others from them.
    FITTED = ("vocabulary_", "counts_")
    DERIVED = ("tokens_", "log_prob_")

    def state_dict(self) -> tuple[dict, dict]:
        """``(arrays, meta)``: ``counts`` (V + 3, V + 3) over ``<s>``, the vocabulary,
        ``<unk>``, ``</s>``; metadata ``alpha`` and ``vocabulary``. Raises ``RuntimeError``
        if the model is not fitted or has a fitted attribute (trailing underscore) it does
        not know how to store, so that a new attribute cannot be lost silently."""
        self._check()
        unknown = sorted(k for k in vars(self) if k.endswith("_") and not k.startswith("_")
                         and k not in self.FITTED + self.DERIVED)
        if unknown:
            raise RuntimeError(f"BigramModel.state_dict does not store {unknown}; add them "
                               "to FITTED and to state_dict / from_state")
        return ({"counts": np.asarray(self.counts_, dtype=np.float64)},
                {"alpha": float(self.alpha), "vocabulary": list(self.vocabulary_.words)})

    @classmethod
    def from_state(cls, arrays, meta) -> BigramModel:
        """Rebuild a fitted model from :meth:`state_dict`'s output, checking the counts'
        shape and finiteness (``ValueError`` naming them otherwise)."""
        alpha = meta.get("alpha")
        if isinstance(alpha, bool) or not isinstance(alpha, int | float):
            raise ValueError(f"alpha: expected a number, got {alpha!r}")
        model = cls(alpha=float(alpha))
        model.vocabulary_ = Vocabulary(meta.get("vocabulary") or ())
        model.tokens_ = (BOS, *model.vocabulary_.words, UNKNOWN, EOS)
        model._idx = {t: i for i, t in enumerate(model.tokens_)}
        if "counts" not in arrays:
            raise ValueError("missing tensor 'counts'")
        counts = np.asarray(arrays["counts"], dtype=np.float64)
        if counts.shape != (len(model.tokens_),) * 2:
            raise ValueError(f"bigram counts have shape {counts.shape}, expected "
                             f"{(len(model.tokens_),) * 2}")
        if not np.isfinite(counts).all():
            raise ValueError("bigram counts contain NaN or inf")
        model._set_counts(counts)
        return model

    def to_dict(self) -> dict:
        self._check()
        return {"alpha": self.alpha, "vocabulary": self.vocabulary_.to_dict(),
                "counts": self.counts_.tolist()}

    @classmethod
    def from_dict(cls, d: dict) -> BigramModel:
        return cls.from_state({"counts": d["counts"]},
                              {"alpha": d["alpha"], "vocabulary": d["vocabulary"]["words"]})
