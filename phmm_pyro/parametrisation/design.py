"""What a dependency model sees of theta (:class:`ThetaDesign`)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import torch

__all__ = ["THETA_WORDS", "ThetaDesign"]

THETA_WORDS = ("all", "modifiers", "interactions")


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

    ``mode="all"`` is the identity map. :meth:`transform` takes NumPy arrays or torch
    tensors (then differentiable, on their device).
    """

    def __init__(self, mode: str = "all", modifiers: Sequence[int] = (),
                 naming: Sequence[int] = (), n_theta: int | None = None):
        if mode not in THETA_WORDS:
            raise ValueError(f"theta_words must be one of {list(THETA_WORDS)}, got {mode!r}")
        self.mode = mode
        self.modifiers = [int(i) for i in modifiers]
        self.naming = [int(i) for i in naming]
        self.n_theta = n_theta

    @classmethod
    def from_groups(cls, mode: str, thetas: Sequence[np.ndarray]) -> ThetaDesign:
        """Split theta's components given the theta (S_g, P) of each primitive."""
        P = thetas[0].shape[1]
        varies = np.zeros(P, dtype=bool)
        used = np.zeros(P, dtype=bool)
        for th in thetas:
            varies |= th.std(0) > 1e-12
            used |= np.abs(th).max(0) > 0
        modifiers = np.flatnonzero(varies).tolist()
        naming = np.flatnonzero(used & ~varies).tolist()
        return cls(mode, modifiers, naming, P)

    def transform(self, theta):
        """(Q, P) theta -> (Q, P') design features (same array type as ``theta``)."""
        if self.mode == "all":
            return theta
        m = theta[:, self.modifiers]
        if self.mode == "modifiers":
            return m
        inter = (m[:, :, None] * theta[:, None, self.naming]).reshape(len(theta), -1)
        if isinstance(theta, torch.Tensor):
            return torch.cat([m, inter], 1)
        return np.concatenate([m, inter], 1)

    def given(self, given):
        """Indices of the known design features, given the known theta components."""
        if given is None or self.mode == "all":
            return given
        known = set(int(i) for i in given)
        out = [j for j, i in enumerate(self.modifiers) if i in known]
        if self.mode == "interactions":
            nm = len(self.modifiers)
            for j, i in enumerate(self.modifiers):
                for k, w in enumerate(self.naming):
                    if i in known and w in known:
                        out.append(nm + j * len(self.naming) + k)
        return out

    def state_dict(self) -> dict:
        return {"mode": self.mode, "modifiers": self.modifiers, "naming": self.naming,
                "n_theta": self.n_theta}

    @classmethod
    def from_state(cls, state: Mapping) -> ThetaDesign:
        return cls(state["mode"], state["modifiers"], state["naming"], state["n_theta"])
