"""Word bigram natural-language model with sentence boundaries and add-alpha smoothing.

The counts are stored sparse (one entry per distinct bigram of the training sentences), so
memory, time and the model file grow with the training text, not with the square of the
vocabulary: a 10,000-word vocabulary costs what its sentences cost.
"""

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

    Attributes
    ----------
    vocabulary_ : Vocabulary
    pairs_ : ndarray (nnz, 2) int64
        Token indices ``(a, b)`` of every distinct bigram seen, sorted, over the tokens
        ``<s>``, the vocabulary, ``<unk>``, ``</s>`` (:attr:`tokens_`).
    pair_counts_ : ndarray (nnz,) float64
        Their counts (> 0).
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
        self._set_tokens()
        idx = self._idx
        codes = []
        n = len(self.tokens_)
        for s in sentences:
            seq = [idx[t] for t in (BOS, *self._map(tokenize(s)), EOS)]
            codes.extend(a * n + b for a, b in zip(seq, seq[1:], strict=False))
        code, count = np.unique(np.asarray(codes, dtype=np.int64), return_counts=True)
        self._set_counts(np.column_stack([code // n, code % n]), count.astype(np.float64))
        return self

    def _set_tokens(self):
        self.tokens_ = (BOS, *self.vocabulary_.words, UNKNOWN, EOS)
        self._idx = {t: i for i, t in enumerate(self.tokens_)}

    def _set_counts(self, pairs, counts):
        """Store the sparse counts and derive the row totals and the lookup table."""
        self.pairs_ = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
        self.pair_counts_ = np.asarray(counts, dtype=np.float64)
        n = len(self.tokens_)
        # <s> is never a successor: a count into it (an edited file) does not count.
        keep = self.pairs_[:, 1] != self._idx[BOS]
        self._row_total = np.bincount(self.pairs_[keep, 0], self.pair_counts_[keep],
                                      minlength=n)
        self._lookup = {int(a) * n + int(b): float(c)
                        for (a, b), c in zip(self.pairs_[keep], self.pair_counts_[keep],
                                             strict=True)}
        self._log_norm = np.log(self._row_total + self.alpha * (n - 1))

    def _map(self, tokens):
        return [t if t in self.vocabulary_ else UNKNOWN for t in tokens]

    def _check(self):
        if not hasattr(self, "pair_counts_"):
            raise RuntimeError("this BigramModel is not fitted yet; call fit first")

    def _log_p(self, a: int, b: int) -> float:
        if b == 0:  # <s>
            return -np.inf
        n = len(self.tokens_)
        return float(np.log(self._lookup.get(a * n + b, 0.0) + self.alpha) - self._log_norm[a])

    def log_prob_tokens(self, tokens: list[str]) -> float:
        """Log-probability of a token sequence (boundaries added)."""
        self._check()
        seq = [self._idx[t] for t in (BOS, *self._map(tokens), EOS)]
        return float(sum(self._log_p(a, b) for a, b in zip(seq, seq[1:], strict=False)))

    def log_prob(self, sentence: str) -> float:
        """Log-probability of a sentence (tokenised as everywhere in the library)."""
        return self.log_prob_tokens(tokenize(sentence))

    def transition(self, a: str, b: str) -> float:
        """``log P(b | a)`` for tokens (``<s>``/``</s>`` allowed)."""
        self._check()
        return self._log_p(self._idx[a], self._idx[b])

    @property
    def counts_(self) -> np.ndarray:
        """The counts as a dense (V + 3, V + 3) table over :attr:`tokens_`, built on demand:
        quadratic in the vocabulary, for inspection only (the model uses the sparse
        :attr:`pairs_` / :attr:`pair_counts_`)."""
        self._check()
        n = len(self.tokens_)
        out = np.zeros((n, n))
        np.add.at(out, (self.pairs_[:, 0], self.pairs_[:, 1]), self.pair_counts_)
        return out

    @property
    def log_prob_(self) -> np.ndarray:
        """``log P(b | a)`` as a dense (V + 3, V + 3) table, built on demand (quadratic in
        the vocabulary, for inspection only); ``-inf`` in the ``<s>`` column."""
        self._check()
        num = (self.counts_ + self.alpha)
        num[:, self._idx[BOS]] = 0.0
        with np.errstate(divide="ignore"):
            return np.log(num) - self._log_norm[:, None]

    # State ------------------------------------------------------------------------------
    #: Fitted attributes: :meth:`state_dict` stores the first three, :meth:`from_state`
    #: derives the others from them.
    FITTED = ("vocabulary_", "pairs_", "pair_counts_")
    DERIVED = ("tokens_",)

    def state_dict(self) -> tuple[dict, dict]:
        """``(arrays, meta)``: ``pairs`` (nnz, 2) int64 token indices over ``<s>``, the
        vocabulary, ``<unk>``, ``</s>`` and ``counts`` (nnz,) float64; metadata ``alpha``
        and ``vocabulary``. Raises ``RuntimeError`` if the model is not fitted or has a
        fitted attribute (trailing underscore) it does not know how to store, so that a new
        attribute cannot be lost silently."""
        self._check()
        unknown = sorted(k for k in vars(self) if k.endswith("_") and not k.startswith("_")
                         and k not in self.FITTED + self.DERIVED)
        if unknown:
            raise RuntimeError(f"BigramModel.state_dict does not store {unknown}; add them "
                               "to FITTED and to state_dict / from_state")
        return ({"pairs": np.asarray(self.pairs_, dtype=np.int64),
                 "counts": np.asarray(self.pair_counts_, dtype=np.float64)},
                {"alpha": float(self.alpha), "vocabulary": list(self.vocabulary_.words)})

    @classmethod
    def from_state(cls, arrays, meta) -> BigramModel:
        """Rebuild a fitted model from :meth:`state_dict`'s output, checking the counts
        (``ValueError`` naming them otherwise). A dense ``counts`` table (V + 3, V + 3), as
        files written before the sparse counts have, is read too."""
        alpha = meta.get("alpha")
        if isinstance(alpha, bool) or not isinstance(alpha, int | float) or not alpha > 0 \
                or not np.isfinite(alpha):
            raise ValueError(f"alpha: expected a positive number, got {alpha!r}")
        model = cls(alpha=float(alpha))
        model.vocabulary_ = Vocabulary(meta.get("vocabulary") or ())
        model._set_tokens()
        n = len(model.tokens_)
        if "counts" not in arrays:
            raise ValueError("missing tensor 'counts'")
        if "pairs" in arrays:
            pairs, counts = cls._sparse_arrays(arrays, n)
        else:  # a dense table (files written before the sparse counts)
            dense = np.asarray(arrays["counts"])
            if not np.issubdtype(dense.dtype, np.floating):
                raise ValueError(f"bigram counts: expected float64, got {dense.dtype}")
            dense = dense.astype(np.float64)
            if not np.isfinite(dense).all():
                raise ValueError("bigram counts contain NaN or inf")
            if dense.shape != (n, n):
                raise ValueError(f"bigram counts have shape {dense.shape}, expected "
                                 f"{(n, n)} (dense) or pairs (nnz, 2) with counts (nnz,)")
            if (dense < 0).any():
                raise ValueError("bigram counts: negative counts")
            nz = np.argwhere(dense > 0)
            pairs, counts = nz, dense[nz[:, 0], nz[:, 1]]
        model._set_counts(pairs, counts)
        return model

    @staticmethod
    def _sparse_arrays(arrays, n):
        pairs, counts = np.asarray(arrays["pairs"]), np.asarray(arrays["counts"])
        if not np.issubdtype(pairs.dtype, np.integer):
            raise ValueError(f"bigram pairs: expected int64 token indices, got {pairs.dtype}")
        if not np.issubdtype(counts.dtype, np.floating):
            raise ValueError(f"bigram counts: expected float64, got {counts.dtype}")
        counts = counts.astype(np.float64)
        if not np.isfinite(counts).all():
            raise ValueError("bigram counts contain NaN or inf")
        if pairs.ndim != 2 or pairs.shape[1] != 2 or counts.shape != (pairs.shape[0],):
            raise ValueError(f"bigram counts have shape {counts.shape} with pairs "
                             f"{pairs.shape}, expected (nnz,) with (nnz, 2)")
        if ((pairs < 0) | (pairs >= n)).any():
            raise ValueError(f"bigram pairs: token indices outside [0, {n})")
        if len(np.unique(pairs[:, 0].astype(np.int64) * n + pairs[:, 1])) != len(pairs):
            raise ValueError("bigram pairs: a pair appears twice")
        if (counts <= 0).any():
            raise ValueError("bigram counts: counts must be > 0")
        return pairs.astype(np.int64), counts

    def to_dict(self) -> dict:
        """JSON-able: ``alpha``, ``vocabulary`` and ``pairs`` as ``[a, b, count]`` rows."""
        self._check()
        return {"alpha": self.alpha, "vocabulary": self.vocabulary_.to_dict(),
                "pairs": [[int(a), int(b), float(c)] for (a, b), c in
                          zip(self.pairs_, self.pair_counts_, strict=True)]}

    @classmethod
    def from_dict(cls, d: dict) -> BigramModel:
        rows = np.asarray(d["pairs"], dtype=np.float64).reshape(-1, 3)
        return cls.from_state({"pairs": rows[:, :2].astype(np.int64), "counts": rows[:, 2]},
                              {"alpha": d["alpha"], "vocabulary": d["vocabulary"]["words"]})
