"""Demonstration data: the file format, LASA and the embedded navigation scenario.

The navigation generator's names (``make_navigation_dataset``, ``ground_truth``, ...) are
imported on first use, so code that only reads files never loads the scenario.
"""

from __future__ import annotations

import importlib

from .format import (
    ENV_PREFIX,
    POSITION_COLUMNS,
    REQUIRED_COLUMNS,
    Demonstration,
    DemonstrationFormatError,
    DemonstrationSet,
    load_demonstrations,
    save_demonstrations,
)
from .lasa import LASA_SHAPES, load_lasa
from .text import MAX_SENTENCE_CHARS, MAX_SENTENCE_WORDS
from .trainable import TeachingGap, check_trainable, teaching_gaps

_NAVIGATION = ("ADVERBS", "BOX_SIZES", "PRIMITIVES", "ScenarioConfig", "box_obstacles",
               "box_rectangle", "ground_truth", "ground_truth_path", "make_navigation_dataset",
               "nominal_duration", "sentence_for")

__all__ = [
    "ENV_PREFIX", "POSITION_COLUMNS", "REQUIRED_COLUMNS", "Demonstration",
    "DemonstrationFormatError", "DemonstrationSet", "load_demonstrations",
    "save_demonstrations", "LASA_SHAPES", "load_lasa", "MAX_SENTENCE_CHARS",
    "MAX_SENTENCE_WORDS", "TeachingGap", "check_trainable", "teaching_gaps", *_NAVIGATION,
]


def __getattr__(name: str):
    if name in _NAVIGATION:
        return getattr(importlib.import_module(".navigation", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
