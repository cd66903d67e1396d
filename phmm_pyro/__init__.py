"""phmm-pyro: language-parameterised motion primitives with parametric time-based HMMs.

Implements and extends Medina, Shelley, Lee, Takano & Hirche, "Towards Interactive Physical
Robotic Assistance: Parameterizing Motion Primitives Through Natural Language".
"""

__version__ = "0.1.0"

from .models import THMMParams, TimeBasedHMM, TimeBasedHMMDistribution, fit_thmms  # noqa: E402
from .phmm import ParametricHMM  # noqa: E402
from .system import GenerationResult, ModelFileError, MotionLanguageSystem  # noqa: E402

__all__ = ["GenerationResult", "ModelFileError", "MotionLanguageSystem", "ParametricHMM",
           "TimeBasedHMM", "TimeBasedHMMDistribution", "THMMParams", "fit_thmms"]
