"""Words of a sentence: the one tokeniser of the library, and the limits on sentences.

Lower-case, punctuation (ASCII) replaced by spaces, split on whitespace
(docs/design.md section 7). :func:`phmm_pyro.language.tokenize` is this function with its
errors; the loader uses it to refuse, at load, a sentence that no model could use.
"""

from __future__ import annotations

import re
import string
import unicodedata

__all__ = ["MAX_SENTENCE_CHARS", "MAX_SENTENCE_WORDS", "sentence_problem", "text_problem",
           "words"]

#: A sentence has at most this many words (a description of one motion, not a text:
#: the vocabulary, and what the models store, grow with the words of all sentences).
MAX_SENTENCE_WORDS = 100
#: ... and at most this many characters.
MAX_SENTENCE_CHARS = 1000

_PUNCT = re.compile(f"[{re.escape(string.punctuation)}]")


def words(sentence: str) -> list[str]:
    """The words of ``sentence`` (possibly none); ``sentence`` must be a ``str``."""
    return _PUNCT.sub(" ", sentence.lower()).split()


def text_problem(value) -> str | None:
    """Why a text field (sentence, primitive, demo_id) cannot be stored and read back
    exactly, or ``None``: a control character (line breaks, tabs, NUL) or a lone surrogate
    (not encodable). Non-text values give ``None`` (the caller checks types)."""
    if not isinstance(value, str):
        return None
    for ch in value:
        cat = unicodedata.category(ch)
        if cat == "Cc":
            return f"contains the control character {ch!r}"
        if cat == "Cs":
            return "contains a lone surrogate (not encodable text)"
    return None


def sentence_problem(sentence) -> str | None:
    """Why ``sentence`` cannot be a demonstration's description, or ``None``: not text,
    no word, more than :data:`MAX_SENTENCE_WORDS` words or :data:`MAX_SENTENCE_CHARS`
    characters."""
    if not isinstance(sentence, str):
        return f"expected text, got {type(sentence).__name__} {sentence!r}"
    if len(sentence) > MAX_SENTENCE_CHARS:
        return (f"{len(sentence)} characters, more than the {MAX_SENTENCE_CHARS} a sentence "
                "may have")
    w = words(sentence)
    if not w:
        return f"{sentence!r} has no word (only spaces or punctuation)"
    if len(w) > MAX_SENTENCE_WORDS:
        return f"{len(w)} words, more than the {MAX_SENTENCE_WORDS} a sentence may have"
    return None
