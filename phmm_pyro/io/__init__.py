"""Files: the model file (save / load, digests, semantic checks) and atomic writes.

- :mod:`~phmm_pyro.io.files`: :func:`atomic_write`, which every writer in the library uses,
  :func:`check_writable` (outputs checked before any work), :func:`write_together` (a CSV
  and its plot, or neither) and :func:`lock_run_dir` (one training per run directory); the
  bottom layer: it imports nothing of the library but its error types;
- :mod:`~phmm_pyro.io.components`: each component's ``state_dict()`` under a key prefix,
  and back;
- :mod:`~phmm_pyro.io.model_file`: the safetensors model file of a trained system, its
  checksums and the checks on what it holds (:mod:`~phmm_pyro.io.semantics`).

The model file stores a system's parts and knows nothing of the facade
(:class:`~phmm_pyro.system.MotionLanguageSystem` calls it; docs/design.md, "Layers").
The names are imported on first use, so ``phmm_pyro.io.files`` loads nothing heavy.
"""

from __future__ import annotations

import importlib

__all__ = ["FORMAT", "FORMAT_VERSION", "ModelFileError", "OutputPathError", "SystemState",
           "atomic_write", "check_semantics", "check_writable", "load_system", "lock_run_dir",
           "save_system", "tensor_digests", "verify_digests", "write_together"]

_LAZY = {**{k: ".files" for k in ("atomic_write", "check_writable", "lock_run_dir",
                                  "write_together", "OutputPathError")},
         "ModelFileError": ".errors", "check_semantics": ".semantics",
         **{k: ".model_file" for k in ("FORMAT", "FORMAT_VERSION", "SystemState",
                                       "load_system", "save_system", "tensor_digests",
                                       "verify_digests")}}


def __getattr__(name: str):
    if name in _LAZY:
        value = getattr(importlib.import_module(_LAZY[name], __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(__all__))
