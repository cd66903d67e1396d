"""An encoder's state (``state_dict`` / ``from_state``): no arrays, its settings (the
dataclass fields) as JSON-able metadata, checked on load (moved out of
:mod:`phmm_pyro.invariants` to keep that module under 500 lines)."""

from __future__ import annotations

from dataclasses import fields

import numpy as np


def _settings_state(enc) -> tuple[dict, dict]:
    """An encoder's state: no arrays, its settings (the dataclass fields) as metadata."""
    names = {f.name for f in fields(enc)}
    unknown = sorted(k for k in vars(enc) if k not in names and not k.startswith("_"))
    if unknown:
        raise RuntimeError(f"{type(enc).__name__}.state_dict does not store {unknown}; make "
                           "them dataclass fields")
    return {}, {f.name: getattr(enc, f.name) for f in fields(enc)}


def _settings_from_state(cls, arrays, meta):
    if arrays:
        raise ValueError(f"{cls.__name__} has no tensors, got {sorted(arrays)}")
    names = {f.name for f in fields(cls)}
    unknown = sorted(set(meta) - names)
    if unknown:
        raise ValueError(f"unknown {cls.__name__} settings {unknown}")
    for k, v in meta.items():
        if k in ("features", "reference"):
            if not isinstance(v, str):
                raise ValueError(f"{k}: expected a name, got {v!r}")
        elif v is not None and (isinstance(v, bool) or not isinstance(v, int | float)
                                or not np.isfinite(v)):
            raise ValueError(f"{k}: expected a finite number, got {v!r}")
    return cls(**meta)
