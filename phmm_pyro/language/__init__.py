"""Language: tokeniser and vocabulary, bigram model, motion-language models (docs/design.md s. 7).

Text only: nothing here knows about trajectories. Sentence -> primitive is
:meth:`MotionLanguageModel.recognize`; the word vector theta_l of a sentence is
:meth:`Vocabulary.encode`. Modifier words (the adverbs: :func:`find_modifiers`, learnt
from the data) are uninformative about the symbol and keep their place in theta_l.
"""

from .bigram import BigramModel
from .modifiers import MODIFIER_LEVEL, find_modifiers
from .motion_language import (
    LANGUAGE_MODELS,
    MotionLanguageModel,
    NaiveBayesLanguageModel,
    Recognition,
    make_language_model,
)
from .tokenize import UNKNOWN, Vocabulary, tokenize

__all__ = [
    "BigramModel", "LANGUAGE_MODELS", "MODIFIER_LEVEL", "find_modifiers", "MotionLanguageModel", "NaiveBayesLanguageModel",
    "Recognition", "UNKNOWN", "Vocabulary", "make_language_model", "tokenize",
]
