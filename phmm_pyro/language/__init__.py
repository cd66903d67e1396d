"""Language: tokeniser and vocabulary, bigram model, motion-language models (docs/design.md s. 7).

Text only: nothing here knows about trajectories. Sentence -> primitive is
:meth:`MotionLanguageModel.recognize`; the word vector theta_l of a sentence is
:meth:`Vocabulary.encode`.
"""

from .bigram import BigramModel
from .motion_language import (
    LANGUAGE_MODELS,
    MotionLanguageModel,
    NaiveBayesLanguageModel,
    Recognition,
    make_language_model,
)
from .tokenize import UNKNOWN, Vocabulary, tokenize

__all__ = [
    "BigramModel", "LANGUAGE_MODELS", "MotionLanguageModel", "NaiveBayesLanguageModel",
    "Recognition", "UNKNOWN", "Vocabulary", "make_language_model", "tokenize",
]
