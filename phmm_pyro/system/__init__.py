"""The trained system: sentence + environment -> trajectory, trajectory -> sentence.

- :mod:`~phmm_pyro.system.library`: the primitive library (:func:`fit_library`,
  :class:`PrimitiveLibrary`: a primitive and theta -> a task-space motion);
- :mod:`~phmm_pyro.system.query`: the one environment check, theta, ambiguity;
- :mod:`~phmm_pyro.system.policy`: what generation refuses, bounds and flags, obstacle
  geometry, the kinematic columns of generated motions;
- :mod:`~phmm_pyro.system.facade`: :class:`MotionLanguageSystem`, which delegates to them,
  to :mod:`phmm_pyro.describe` and to the model file (:mod:`phmm_pyro.io.model_file`).
"""

from __future__ import annotations

from ..io.errors import ModelFileError
from ..io.model_file import FORMAT, FORMAT_VERSION, tensor_digests, verify_digests
from ..io.semantics import check_semantics
from .errors import AmbiguousQueryError, GenerationError
from .facade import GenerationResult, MotionLanguageSystem
from .library import GeneratedMotion, PrimitiveLibrary, check_fit_inputs, fit_library
from .policy import (
    GenerationPolicy,
    clear_obstacles,
    demonstration_summary,
    invariant_columns,
    path_invariants,
)
from .query import STOP_WORDS, QueryParser, check_env_values

__all__ = ["FORMAT", "FORMAT_VERSION", "AmbiguousQueryError", "GeneratedMotion",
           "GenerationError", "GenerationPolicy", "GenerationResult", "ModelFileError",
           "MotionLanguageSystem", "PrimitiveLibrary", "QueryParser", "STOP_WORDS",
           "check_env_values", "check_fit_inputs", "check_semantics", "clear_obstacles",
           "demonstration_summary", "fit_library", "invariant_columns", "path_invariants",
           "tensor_digests", "verify_digests"]
