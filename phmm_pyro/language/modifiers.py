"""Modifier words: words that say how, not which (the adverbs of the navigation data).

A word is a *modifier* when the training pairs show it carries no evidence about the motion
symbol: it is optional within at least two symbols (present in some of their sentences and
absent from others), and the fraction of sentences that contain it is the same for every
symbol, up to sampling noise. "The same" is a homogeneity test of those fractions: the
likelihood-ratio (G) statistic of one shared Bernoulli rate against one rate per symbol, with
``S - 1`` degrees of freedom; a word whose test does not reject at ``level`` is a modifier.
Nothing is listed by hand: ``fast`` is a modifier in the navigation data because it occurs
in about a third of every primitive's sentences; ``left`` is not, because it occurs in every
sentence of three primitives and in none of the others.

The motion-language models give a modifier the same probability under every symbol, so it
cancels in the posterior P(symbol | words): an unseen combination of a symbol's own words with
a known modifier (``go behind the box left fast`` for a primitive taught only from plain
sentences) names that symbol as surely as its plain sentence does. The vocabulary, and hence
the word vector theta_l a modifier sets, is unchanged.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.stats import chi2

from .tokenize import Vocabulary, tokenize

__all__ = ["MODIFIER_LEVEL", "find_modifiers", "sentence_presence"]

#: Default significance level of the homogeneity test (a word is a modifier unless its
#: per-symbol rates differ at this level).
MODIFIER_LEVEL = 0.05


def sentence_presence(symbols: Sequence[str], sentences: Sequence[str], symbol_names,
                      vocabulary: Vocabulary) -> tuple[np.ndarray, np.ndarray]:
    """Per symbol, its number of sentences and how many of them contain each word.

    Returns
    -------
    n : ndarray (S,)
        Sentences (training pairs, repeats counted) of each symbol of ``symbol_names``.
    k : ndarray (S, V)
        Of those, how many contain word ``v`` at least once.
    """
    sym_idx = {s: i for i, s in enumerate(symbol_names)}
    n = np.zeros(len(symbol_names))
    k = np.zeros((len(symbol_names), len(vocabulary)))
    for sym, sen in zip(symbols, sentences, strict=True):
        i = sym_idx[sym]
        n[i] += 1
        for w in set(tokenize(sen)):
            k[i, vocabulary.index[w]] += 1
    return n, k


def _homogeneity_pvalue(n: np.ndarray, k: np.ndarray) -> np.ndarray:
    """p-value per word (columns of ``k``) of the G test "one rate for every symbol"."""
    p = k.sum(0) / n.sum()  # (V,) pooled rate
    with np.errstate(divide="ignore", invalid="ignore"):
        e1, e0 = n[:, None] * p, n[:, None] * (1 - p)
        g = 2 * (np.where(k > 0, k * np.log(k / e1), 0.0)
                 + np.where(n[:, None] - k > 0, (n[:, None] - k) * np.log((n[:, None] - k) / e0),
                            0.0)).sum(0)
    return chi2.sf(np.maximum(g, 0.0), df=max(len(n) - 1, 1))


def find_modifiers(symbols: Sequence[str], sentences: Sequence[str], symbol_names,
                   vocabulary: Vocabulary, level: float = MODIFIER_LEVEL) -> tuple[str, ...]:
    """The modifier words of training pairs (module docstring), in vocabulary order.

    Parameters
    ----------
    symbols, sentences : sequences of equal length
        The training pairs.
    symbol_names : sequence of str
        The distinct symbols (the models' order).
    vocabulary : Vocabulary
        The words of ``sentences``.
    level : float in (0, 1)
        Significance level of the homogeneity test; smaller keeps more words modifiers.

    Notes
    -----
    A word cannot be a modifier of a symbol whose every word would then be a modifier (that
    symbol would have nothing left to name it): such words stay ordinary words.
    """
    if not 0 < level < 1:
        raise ValueError(f"modifier level must be in (0, 1), got {level!r}")
    n, k = sentence_presence(symbols, sentences, symbol_names, vocabulary)
    optional = ((k > 0) & (k < n[:, None])).sum(0) >= 2
    mod = optional & (_homogeneity_pvalue(n, k) > level)
    # Symbols left without an ordinary word keep all their words ordinary.
    stranded = ((k > 0) & ~mod).sum(1) == 0
    if stranded.any():
        mod &= ~(k[stranded] > 0).any(0)
    return tuple(w for w, m in zip(vocabulary.words, mod, strict=True) if m)
