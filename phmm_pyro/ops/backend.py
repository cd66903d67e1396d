"""The array namespace of a computation, and the log-space reductions written once for both.

Every function in :mod:`phmm_pyro.ops` that runs on the online recognizer's per-sample path
takes NumPy arrays or torch tensors and computes with the namespace of its input
(:func:`namespace`): NumPy on the CPU hot paths, where a call costs ~1 us instead of
torch's ~5-10 us on these tiny arrays; torch for autograd and any device. The few
operations used have the same name and keywords in both (``exp``, ``log``, ``fmax``,
``amax``, ``sum(axis=, keepdims=)``, ...). ``array-api-compat``'s namespaces were measured
and not used: 16 us to look up NumPy's namespace and ~20 us of wrapper per call (see
docs/design.md, "One core").
"""

from __future__ import annotations

import math

import numpy as np
import torch

__all__ = ["FLOOR", "exp_floor", "logaddexp", "logsumexp", "namespace", "scratch"]

# Terms more than e^-600 below the largest are dropped: they change nothing in double
# precision, and exp of -708..-745 gives subnormal numbers, which the CPU computes 10-100x
# slower (a stream whose primitives' likelihoods are hundreds of nats apart took 0.56
# instead of 0.33 ms per update).
FLOOR = -600.0
_FLOOR_T = torch.tensor(FLOOR, dtype=torch.float64)
# log1p(e^-40) = 4.2e-18 < ulp(1) / 2: a correction this small leaves any |m| >= 1 unchanged
_NEGLIGIBLE = -40.0
_SPARSE_MIN = 64
# 7 terms below e^-42 total less than 4e-18 of the largest: below the last bit of their sum
_NEGLIGIBLE8 = -40.0 - math.log(8.0)  # fewer elements: the mask and the gather cost more than they save


def namespace(x):
    """``numpy`` for NumPy arrays and Python / NumPy scalars, ``torch`` for tensors."""
    return torch if isinstance(x, torch.Tensor) else np


def exp_floor(d):
    """``exp(max(d, -600))``: below, e^-600 (~1e-261) stands for anything smaller, -inf and
    nan included (never subnormal)."""
    if isinstance(d, torch.Tensor):
        return torch.exp(torch.fmax(d, _FLOOR_T.to(d.device)))
    return np.exp(np.fmax(d, FLOOR))


def logsumexp(a, axis=-1, keepdims: bool = False, negligible: bool = False):
    """``log sum exp`` along ``axis``; a slice that is all ``-inf`` gives ``-inf``.

    Terms more than e^-600 below the slice's maximum are floored (see :func:`exp_floor`),
    which changes nothing in double precision.

    ``negligible`` (NumPy, a last axis of 8): the terms more than ``40 + log(8)`` nats below
    the maximum are left out instead of exponentiated. Their total is below 4e-18 times the
    largest term, so the result moves by at most its last bit (tests/test_online_fast.py);
    on the online forward variable most terms are that far below and the exponentials were
    most of the cost.
    """
    if isinstance(a, torch.Tensor):
        m = torch.amax(a, dim=axis, keepdim=True)
        finite = torch.isfinite(m)
        m = torch.where(finite, m, torch.zeros_like(m))
        out = m + torch.log(torch.sum(exp_floor(a - m), dim=axis, keepdim=True))
        out = torch.where(finite, out, torch.full_like(out, -np.inf))
        return out if keepdims else out.squeeze(axis)
    # NumPy: the ufuncs' own reduce (no Python wrappers: this runs on every online sample),
    # and the -inf handling only where a slice has no finite term.
    if a.shape[axis] == 8 and axis in (-1, a.ndim - 1) and a.dtype == np.float64:
        return _logsumexp8(a, keepdims, negligible)
    m = np.maximum.reduce(a, axis=axis, keepdims=True)
    finite = np.isfinite(m)
    if finite.all():
        out = m + np.log(np.add.reduce(exp_floor(a - m), axis=axis, keepdims=True))
    else:
        m = np.where(finite, m, 0.0)
        out = m + np.log(np.add.reduce(exp_floor(a - m), axis=axis, keepdims=True))
        out[~finite] = -np.inf
    return out if keepdims else np.squeeze(out, axis)


def _logsumexp8(a, keepdims, negligible=False):
    """:func:`logsumexp` over a last axis of 8 (the online forward variable's states), bit
    for bit: NumPy reduces a short last axis at ~3 us per row block, so the rows are
    transposed into 8 contiguous slabs and the maximum and the sum are taken as three
    halvings each, elementwise over the slabs; the sum's pairs are NumPy's own pairwise
    order for 8 terms, ((0+1)+(2+3))+((4+5)+(6+7)), so the result is unchanged
    (tests/test_ops.py checks it against the reduce)."""
    s = np.ascontiguousarray(a.reshape(-1, 8).T)  # (8, rows)
    m = np.maximum(s[0::2], s[1::2])
    m = np.maximum(m[0::2], m[1::2])
    m = np.maximum(m[0], m[1])
    finite = np.isfinite(m)
    ok = finite.all()
    if not ok:
        m = np.where(finite, m, 0.0)
    d = s - m
    if negligible and ok:  # the maximum's own term (1) is always kept: no log(0)
        e = np.exp(d, out=np.zeros_like(d), where=d > _NEGLIGIBLE8)
    else:
        e = exp_floor(d)
    q = e[0::2] + e[1::2]
    q = q[0::2] + q[1::2]
    out = m + np.log(q[0] + q[1])
    if not ok:
        out[~finite] = -np.inf
    out = out.reshape(a.shape[:-1])
    return out[..., None] if keepdims else out


def logaddexp(x, y):
    """``log(exp(x) + exp(y))`` elementwise without subnormal intermediates.

    NumPy: ``m + log1p(exp(d))`` (``m = max(x, y)``, ``d = min(x, y) - m``) is evaluated only
    where it can differ from ``m``: a correction below ``log1p(e^-40)`` (4e-18) rounds away
    when added to any ``|m| >= 1``, so there ``m`` is the result bit for bit. On the online
    forward step most pairs are hundreds of nats apart (a fifth within 40), and the
    transcendental functions were the step's cost.
    """
    xp = namespace(x)
    if isinstance(x, np.ndarray) and not x.flags.c_contiguous:
        # a strided slice (the forward step's x[..., 1:]) read twice costs more than a copy
        x = np.ascontiguousarray(x)
    m = xp.maximum(x, y)
    if xp is np:
        with np.errstate(invalid="ignore"):  # -inf - -inf: nan, floored (m stays -inf)
            d = np.minimum(x, y) - m
        if np.ndim(m) == 0 or m.size < _SPARSE_MIN:
            return m + np.log1p(exp_floor(d))
        near = d > _NEGLIGIBLE
        near |= np.abs(m) < 1.0  # a small m keeps bits that a tiny correction changes
        idx = np.flatnonzero(near)
        flat = m.reshape(-1)  # m is a new contiguous array: a view, written in place
        flat[idx] += np.log1p(exp_floor(d.reshape(-1).take(idx)))
        return m
    d = torch.minimum(x, y) - m
    return m + xp.log1p(exp_floor(d))


def scratch(work, key, shape, like):
    """An uninitialised array of ``shape`` in ``like``'s namespace, dtype and device, kept in
    the dict ``work`` under ``key`` and its shape, and handed out again on the next call
    with the same key (``work=None``: a new array every call).

    EM's E-step allocates the same large temporaries every iteration; fresh memory costs a
    page fault per 4 kB (on navigation, a third of the iteration), reused memory none.
    Whoever passes ``work`` must be done with a buffer before asking for its key again.
    """
    shape = tuple(shape)
    if work is not None:
        buf = work.get((key, shape, like.dtype))
        if buf is not None:
            return buf
    if isinstance(like, np.ndarray):
        buf = np.empty(shape, dtype=like.dtype)
    else:
        buf = torch.empty(shape, dtype=like.dtype, device=like.device)
    if work is not None:
        work[(key, shape, like.dtype)] = buf
    return buf
