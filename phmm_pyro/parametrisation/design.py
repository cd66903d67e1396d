"""What a dependency model sees of theta (:class:`ThetaDesign`)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import torch

__all__ = ["MIN_WORD_DEMOS", "THETA_WORDS", "ThetaDesign", "informative_components",
           "pack_theta", "unpack_theta"]

THETA_WORDS = ("all", "modifiers", "interactions")

#: A word the dependency's training demonstrations contain fewer times than this carries
#: nothing it can learn: its effect cannot be told apart from the one demonstration's own
#: variation (and a one-off word in a query would pull the mixture onto that demonstration).
MIN_WORD_DEMOS = 2


def informative_components(thetas: Sequence[np.ndarray], names: Sequence[str] | None,
                           min_word_demos: int = MIN_WORD_DEMOS) -> list[int] | None:
    """Indices of the theta components a dependency model sees: every environment feature,
    and the words (components named ``word:...`` in ``names``) that at least
    ``min_word_demos`` of the training rows ``thetas`` (one array (S_g, P) per primitive)
    contain. None when that is every component (theta is used as it is).

    This keeps the dependency's size independent of words seen once: a vocabulary of
    10,000 words, most of them in one sentence each, gives the mixture the few words that
    recur instead of 10,000 columns (its covariances grow with the square of the columns).
    """
    if names is None:
        return None
    P = thetas[0].shape[1]
    if len(names) != P:
        raise ValueError(f"theta_names has {len(names)} names for {P} components")
    support = sum((np.asarray(th) != 0).sum(0) for th in thetas)
    keep = [i for i, n in enumerate(names)
            if not str(n).startswith("word:") or support[i] >= min_word_demos]
    return None if len(keep) == P else keep


class ThetaDesign:
    """What a shared dependency model sees of theta.

    The words that name a primitive are constant within it; the words that modify it
    (``fast``, ``slow``) and the environment vary within primitives. The split is read off
    the training theta: a component is a modifier when it varies within some primitive.

    - ``all``: theta as it is (the paper);
    - ``modifiers``: the modifiers only (every primitive shares one effect of them);
    - ``interactions``: the modifiers, and each modifier times each naming word (the effect
      of a modifier may depend on the words that name the primitive: a box matters to the
      primitives whose name mentions it).

    ``keep`` (:func:`informative_components`): the components any mode draws on (None:
    all); words outside it (seen in fewer than :data:`MIN_WORD_DEMOS` training
    demonstrations) are not seen by the dependency. ``mode="all"`` with ``keep=None`` is the
    identity map. :meth:`transform` takes NumPy arrays or torch tensors (then
    differentiable, on their device).
    """

    def __init__(self, mode: str = "all", modifiers: Sequence[int] = (),
                 naming: Sequence[int] = (), n_theta: int | None = None,
                 keep: Sequence[int] | None = None):
        if mode not in THETA_WORDS:
            raise ValueError(f"theta_words must be one of {list(THETA_WORDS)}, got {mode!r}")
        self.mode = mode
        self.modifiers = [int(i) for i in modifiers]
        self.naming = [int(i) for i in naming]
        self.n_theta = n_theta
        self.keep = None if keep is None else [int(i) for i in keep]
        if self.keep is not None and (sorted(set(self.keep)) != self.keep or (
                self.keep and (self.keep[0] < 0 or (n_theta is not None
                                                    and self.keep[-1] >= n_theta)))):
            raise ValueError(f"keep: expected increasing theta indices, got {self.keep!r}")

    @classmethod
    def from_groups(cls, mode: str, thetas: Sequence[np.ndarray],
                    names: Sequence[str] | None = None,
                    min_word_demos: int = MIN_WORD_DEMOS) -> ThetaDesign:
        """Split theta's components given the theta (S_g, P) of each primitive; with
        ``names`` (theta's component names), leave out the words fewer than
        ``min_word_demos`` rows contain (:func:`informative_components`)."""
        P = thetas[0].shape[1]
        keep = informative_components(thetas, names, min_word_demos)
        kept = np.ones(P, dtype=bool) if keep is None else np.isin(np.arange(P), keep)
        varies = np.zeros(P, dtype=bool)
        used = np.zeros(P, dtype=bool)
        for th in thetas:
            varies |= th.std(0) > 1e-12
            used |= np.abs(th).max(0) > 0
        modifiers = np.flatnonzero(varies & kept).tolist()
        naming = np.flatnonzero(used & ~varies & kept).tolist()
        return cls(mode, modifiers, naming, P, keep)

    def transform(self, theta):
        """(Q, P) theta -> (Q, P') design features (same array type as ``theta``)."""
        if self.mode == "all":
            return theta if self.keep is None else theta[:, self.keep]
        m = theta[:, self.modifiers]
        if self.mode == "modifiers":
            return m
        inter = (m[:, :, None] * theta[:, None, self.naming]).reshape(len(theta), -1)
        if isinstance(theta, torch.Tensor):
            return torch.cat([m, inter], 1)
        return np.concatenate([m, inter], 1)

    def width(self, n_theta: int) -> int:
        """How many design features a theta of ``n_theta`` components gives."""
        return int(self.transform(np.zeros((1, n_theta))).shape[1])

    def given(self, given):
        """Indices of the known design features, given the known theta components."""
        if given is None or (self.mode == "all" and self.keep is None):
            return given
        known = set(int(i) for i in given)
        if self.mode == "all":
            return [j for j, i in enumerate(self.keep) if i in known]
        out = [j for j, i in enumerate(self.modifiers) if i in known]
        if self.mode == "interactions":
            nm = len(self.modifiers)
            for j, i in enumerate(self.modifiers):
                for k, w in enumerate(self.naming):
                    if i in known and w in known:
                        out.append(nm + j * len(self.naming) + k)
        return out

    def state_dict(self) -> dict:
        state = {"mode": self.mode, "modifiers": self.modifiers, "naming": self.naming,
                 "n_theta": self.n_theta}
        if self.keep is not None:  # files of designs that keep every component have none
            state["keep"] = self.keep
        return state

    @classmethod
    def from_state(cls, state: Mapping) -> ThetaDesign:
        return cls(state["mode"], state["modifiers"], state["naming"], state["n_theta"],
                   state.get("keep"))


def pack_theta(theta: np.ndarray) -> dict:
    """The training theta (S, P) as a model file stores it: ``{"theta": theta}``, or, when
    most of it is zero (word indicators over a large vocabulary), its non-zero entries
    ``{"theta_entries": (K, 3) [row, column, value], "theta_shape": (2,)}`` (float64, exact
    for any index below 2^53), so the file grows with the words used, not S x V."""
    theta = np.asarray(theta, dtype=np.float64)
    rows, cols = np.nonzero(theta)
    if theta.ndim != 2 or 3 * len(rows) >= theta.size:
        return {"theta": theta}
    return {"theta_entries": np.column_stack([rows, cols, theta[rows, cols]]).astype(np.float64),
            "theta_shape": np.array(theta.shape, dtype=np.float64)}


def unpack_theta(arrays: Mapping) -> dict:
    """``arrays`` with ``theta`` dense again (the inverse of :func:`pack_theta`; arrays
    holding ``theta`` are returned as they are). ``ValueError`` naming the entry for
    entries outside the shape, non-integer indices or a bad shape."""
    if "theta_entries" not in arrays:
        return arrays
    out = {k: v for k, v in arrays.items() if k not in ("theta_entries", "theta_shape")}
    shape = np.asarray(arrays.get("theta_shape", ()), dtype=np.float64)
    if shape.shape != (2,) or not np.isfinite(shape).all() or (shape < 0).any() or (
            shape != np.round(shape)).any() or shape.prod() > 2**40:
        raise ValueError(f"theta_shape: expected two counts, got {shape.tolist()}")
    entries = np.asarray(arrays["theta_entries"], dtype=np.float64)
    if entries.ndim != 2 or entries.shape[1] != 3 or not np.isfinite(entries).all():
        raise ValueError(f"theta_entries: expected finite (K, 3) entries, got shape "
                         f"{entries.shape}")
    idx = entries[:, :2]
    if (idx != np.round(idx)).any() or (idx < 0).any() or (idx >= shape).any():
        raise ValueError("theta_entries: row and column indices must be integers within "
                         f"theta_shape {shape.astype(int).tolist()}")
    theta = np.zeros(shape.astype(int))
    theta[idx[:, 0].astype(int), idx[:, 1].astype(int)] = entries[:, 2]
    out["theta"] = theta
    return out
