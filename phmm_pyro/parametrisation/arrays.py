"""theta -> lambda(theta) in the namespace of its input: NumPy or torch, one code path.

Generation asks for the parameters of one query at a time, with no gradient: there the
~30 small torch operations of a query cost ~5-10 us each against ~1 us in NumPy (float64
on the CPU, the same values to round-off). A theta given as a NumPy array (or a list) on a
CPU model takes the NumPy path; a theta tensor, or a model on another device, keeps the
torch path (autograd, Pyro's provenance tracing, any device). Each function of the path is
written once, with the few operations that differ in name between the two spelled here
(:func:`expand`, :func:`cat`, :func:`clamp_min`), and reads the model's fitted tensors as
NumPy views through :func:`numpy_view` (cached per tensor object: no conversion per query).
"""

from __future__ import annotations

import numpy as np
import torch

from ..ops.backend import namespace

__all__ = ["cat", "clamp_min", "expand", "namespace", "numpy_view", "use_numpy"]


def use_numpy(theta, device) -> bool:
    """Whether a query takes the NumPy path: a CPU model and a theta that is not a tensor
    (a tensor asks for the torch path: autograd, and Pyro's tracing of what depends on it)."""
    return not isinstance(theta, torch.Tensor) and torch.device(device).type == "cpu"


def numpy_view(owner, key: str, value):
    """``value`` (a tensor, a tuple of tensors or None) as NumPy, cached on ``owner`` while
    ``value`` is the same object (a refit or a move replaces the tensor, and the view)."""
    cache = owner.__dict__.setdefault("_numpy_views", {})
    hit = cache.get(key)
    if hit is not None and hit[0] is value:
        return hit[1]
    if value is None:
        out = None
    elif isinstance(value, tuple):
        out = tuple(v.detach().cpu().numpy() for v in value)
    else:
        out = value.detach().cpu().numpy()
    cache[key] = (value, out)
    return out


def expand(x, *shape):
    """``x`` broadcast to ``shape`` (torch's ``expand``: a view; NumPy: a copy, so that the
    result is writable and converts to a tensor)."""
    if isinstance(x, torch.Tensor):
        return x.expand(*shape)
    return np.array(np.broadcast_to(x, shape))


def cat(parts, axis: int = -1):
    """Concatenate along ``axis`` (``torch.cat`` / ``np.concatenate``)."""
    if isinstance(parts[0], torch.Tensor):
        return torch.cat(parts, axis)
    return np.concatenate(parts, axis)


def clamp_min(x, low: float):
    """``max(x, low)`` elementwise, ``low`` a number."""
    if isinstance(x, torch.Tensor):
        return x.clamp_min(low)
    return np.maximum(x, low)
