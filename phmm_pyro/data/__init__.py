"""Demonstration data: the file format, the navigation scenario and LASA."""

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
from .navigation import (
    ADVERBS,
    BOX_SIZES,
    PRIMITIVES,
    ScenarioConfig,
    box_obstacles,
    box_rectangle,
    ground_truth,
    ground_truth_path,
    make_navigation_dataset,
    nominal_duration,
    sentence_for,
)

__all__ = [
    "ENV_PREFIX", "POSITION_COLUMNS", "REQUIRED_COLUMNS", "Demonstration", "DemonstrationFormatError",
    "DemonstrationSet", "load_demonstrations", "save_demonstrations", "LASA_SHAPES",
    "load_lasa", "ADVERBS", "BOX_SIZES", "PRIMITIVES", "ScenarioConfig", "box_obstacles", "box_rectangle",
    "ground_truth", "ground_truth_path", "make_navigation_dataset", "nominal_duration",
    "sentence_for",
]
