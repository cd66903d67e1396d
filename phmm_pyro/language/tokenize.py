"""Tokeniser and vocabulary."""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from ..data.text import words as _words

__all__ = ["UNKNOWN", "Vocabulary", "tokenize"]

UNKNOWN = "<unk>"


def tokenize(sentence) -> list[str]:
    """Lower-case, strip punctuation, split on whitespace.

    Raises
    ------
    TypeError
        If ``sentence`` is not a string.
    ValueError
        If it has no word left (empty, whitespace or punctuation only).
    """
    if not isinstance(sentence, str):
        raise TypeError(f"a sentence must be text (str), got {type(sentence).__name__}: "
                        f"{sentence!r}")
    words = _words(sentence)
    if not words:
        raise ValueError(f"empty sentence: {sentence!r} has no words")
    return words


class Vocabulary:
    """The words of the training sentences, in a fixed order (sorted).

    ``encode`` gives the binary word vector theta_l of a sentence (docs/design.md section 7).
    """

    def __init__(self, words: Iterable[str]):
        words = sorted(set(words))
        if not words:
            raise ValueError("a vocabulary needs at least one word")
        for w in words:
            if not isinstance(w, str) or not w or w != w.lower() or w.split() != [w]:
                raise ValueError(f"invalid vocabulary word {w!r} (expected one lower-case token)")
        self.words = tuple(words)
        self.index = {w: i for i, w in enumerate(self.words)}

    @classmethod
    def from_sentences(cls, sentences: Iterable[str]) -> Vocabulary:
        return cls(w for s in sentences for w in tokenize(s))

    def __len__(self) -> int:
        return len(self.words)

    def __contains__(self, word) -> bool:
        return word in self.index

    def __eq__(self, other) -> bool:
        return isinstance(other, Vocabulary) and self.words == other.words

    def __repr__(self) -> str:
        return f"Vocabulary({list(self.words)})"

    def split_known(self, sentence) -> tuple[list[str], list[str]]:
        """(known tokens in order, unknown tokens in order)."""
        tokens = tokenize(sentence)
        return [t for t in tokens if t in self.index], [t for t in tokens if t not in self.index]

    def encode(self, sentence) -> tuple[np.ndarray, list[str]]:
        """Binary vector (V,) of the known words of ``sentence``, and its unknown words."""
        known, unknown = self.split_known(sentence)
        v = np.zeros(len(self), dtype=np.float64)
        for t in known:
            v[self.index[t]] = 1.0
        return v, unknown

    def decode(self, vector) -> list[str]:
        """Words whose entry is above 0.5, in vocabulary order."""
        return [w for w, x in zip(self.words, np.asarray(vector), strict=True) if x > 0.5]

    def to_dict(self) -> dict:
        return {"words": list(self.words)}

    @classmethod
    def from_dict(cls, d: dict) -> Vocabulary:
        return cls(d["words"])
