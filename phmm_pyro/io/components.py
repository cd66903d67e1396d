"""The model file's parts: each component's ``state_dict()`` under a key prefix, and back.

Every class owns its state (a ``state_dict()`` / ``from_state()`` pair, as torch and sklearn
do): ``state_dict`` returns ``(arrays, meta)``, NumPy arrays and JSON-able metadata, and
raises for a fitted attribute it does not know how to store, so that a new attribute cannot
be lost silently; ``from_state`` checks every shape and value and raises ``ValueError``
naming the entry. The functions here only put the arrays under a prefix (``primitive/0/``,
``dependency/0/``, ...), pick the class from the metadata's ``kind``, and turn the
classes' errors into :class:`ModelFileError`. The model file (:mod:`phmm_pyro.io.model_file`)
stores the tensors with safetensors and the metadata as JSON strings: nothing in a file is
ever executed or imported (no pickle, no ``_target_`` instantiation).
"""

from __future__ import annotations

from ..dependency import DEPENDENCY_MODELS
from ..invariants import InvariantEncoder, PositionEncoder
from ..language import LANGUAGE_MODELS, BigramModel
from ..models.thmm import TimeBasedHMM
from ..phmm import ParametricHMM
from .errors import ModelFileError

__all__ = ["ModelFileError", "bigram_from_state", "bigram_state", "dependency_from_state",
           "dependency_state", "encoder_from_state", "encoder_state", "language_from_state",
           "language_state", "phmm_from_state", "phmm_state", "thmm_from_state", "thmm_state"]


def _prefixed(state, prefix: str):
    arrays, meta = state
    return {f"{prefix}/{k}": v for k, v in arrays.items()}, meta


def _load(from_state, arrays, meta, prefix: str, **kwargs):
    """``from_state`` on the arrays under ``prefix/`` (the prefix stripped)."""
    sub = {k[len(prefix) + 1:]: v for k, v in arrays.items() if k.startswith(prefix + "/")}
    try:
        return from_state(sub, meta, **kwargs)
    except KeyError as e:
        raise ModelFileError(f"{prefix}: missing {e}") from e
    except (ValueError, TypeError) as e:
        raise ModelFileError(f"{prefix}: {e}") from e


def _kind(registry, meta, what: str, prefix: str):
    kind = meta.get("kind") if isinstance(meta, dict) else None
    if kind not in registry:
        raise ModelFileError(f"{prefix}: unknown {what} {kind!r}; expected one of "
                             f"{sorted(registry)}")
    return registry[kind]


def thmm_state(m: TimeBasedHMM, prefix: str):
    return _prefixed(m.state_dict(), prefix)


def thmm_from_state(arrays, meta, prefix: str, device=None) -> TimeBasedHMM:
    return _load(TimeBasedHMM.from_state, arrays, meta, prefix, device=device)


def dependency_state(dep, prefix: str):
    return _prefixed(dep.state_dict(), prefix)


def dependency_from_state(arrays, meta, prefix: str):
    cls = _kind(DEPENDENCY_MODELS, meta, "dependency model", prefix)
    return _load(cls.from_state, arrays, meta, prefix)


def phmm_state(p: ParametricHMM, prefix: str):
    return _prefixed(p.state_dict(), prefix)


def phmm_from_state(arrays, meta, prefix: str, device=None) -> ParametricHMM:
    """The PHMM under ``prefix``; with ``device`` (not None) its tensors go there
    (``ParametricHMM.from_state(..., device=)``; None: where the class puts them, the CPU)."""
    kwargs = {} if device is None else {"device": device}
    return _load(ParametricHMM.from_state, arrays, meta, prefix, **kwargs)


def language_state(lm, prefix: str):
    return _prefixed(lm.state_dict(), prefix)


def language_from_state(arrays, meta, prefix: str):
    cls = _kind(LANGUAGE_MODELS, meta, "language model", prefix)
    return _load(cls.from_state, arrays, meta, prefix)


def bigram_state(b: BigramModel, prefix: str):
    return _prefixed(b.state_dict(), prefix)


def bigram_from_state(arrays, meta, prefix: str) -> BigramModel:
    return _load(BigramModel.from_state, arrays, meta, prefix)


def encoder_state(enc, prefix: str):
    return _prefixed(enc.state_dict(), prefix)


def encoder_from_state(arrays, meta, prefix: str):
    features = meta.get("features") if isinstance(meta, dict) else None
    cls = PositionEncoder if features == "position" else InvariantEncoder
    return _load(cls.from_state, arrays, meta, prefix)
