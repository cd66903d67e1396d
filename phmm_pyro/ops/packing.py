"""Padded, length-sorted batches of ragged sequences (the layout every E-step works on)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch

from .thmm import DTYPE

__all__ = ["Packed", "chunks", "pack", "time_major"]


class Packed(NamedTuple):
    x: torch.Tensor  # (B, T, D) sorted longest first, padded with zeros
    lengths: torch.Tensor  # (B,)
    group: torch.Tensor  # (B,) model index of each sequence
    order: np.ndarray  # position in the input of each packed sequence


def pack(arrays, groups, device) -> Packed:
    """Pad ``arrays`` (each (T_i, D)) into one (B, T_max, D) tensor, longest first.

    ``groups[i]`` is the model index of sequence i; ``Packed.order[j]`` is the input index
    of packed row j.
    """
    lengths = np.array([a.shape[0] for a in arrays])
    order = np.argsort(-lengths, kind="stable")
    T = int(lengths.max())
    D = arrays[0].shape[1]
    x = np.zeros((len(arrays), T, D))
    for j, i in enumerate(order):
        x[j, : lengths[i]] = arrays[i]
    return Packed(
        torch.as_tensor(x, dtype=DTYPE, device=device),
        torch.as_tensor(lengths[order], device=device),
        torch.as_tensor(np.asarray(groups)[order], device=device),
        order,
    )


def chunks(lengths: torch.Tensor, max_elements: int):
    """Split a length-sorted batch into contiguous chunks of at most ``max_elements``
    padded samples (bucketing by length bounds both memory and padding waste)."""
    lens = lengths.tolist()
    start = 0
    while start < len(lens):
        T = lens[start]
        n = max(1, max_elements // max(T, 1))
        yield start, min(len(lens), start + n)
        start += n



def time_major(lens: torch.Tensor, T: int, work=None):
    """The time-major layout of sequences of lengths ``lens`` (B,) (longest first), padded
    to ``T`` steps: the rows of step t are the ``n_active[t]`` sequences still running.

    Returns ``n_active`` (a list, up to the longest), ``b_idx`` and ``rows`` (R,): row r is
    step t of sequence ``b_idx[r]``, row ``rows[r] = b_idx[r] * T + t`` of the padded
    (B * T) ones, and ``last_row`` (B,), each sequence's last row. With ``work`` (a dict)
    the layout is kept under the lengths and reused (EM's lengths never change); callers
    must not modify it.
    """
    key = ("time_major", T, lens.cpu().numpy().tobytes())
    if work is not None and key in work:
        return work[key]
    B, device = len(lens), lens.device
    active = torch.arange(T, device=device)[None, :] < lens[:, None]  # (B, T)
    n_active = [n for n in active.sum(0).tolist() if n]
    t_idx, b_idx = torch.nonzero(active.T, as_tuple=True)
    first = torch.cumsum(torch.tensor([0] + n_active[:-1], device=device), 0)  # step's row
    out = (n_active, b_idx, b_idx * T + t_idx, first[lens - 1] + torch.arange(B, device=device))
    if work is not None:
        work[key] = out
    return out
