"""The dependency models' shared interface, input checks and state (torch tensors).

One interface (docs/design.md section 6)::

    model.fit(theta, f, groups=None)      # theta (S, P), f (S, M), groups: label per sample
    model.predict(theta, given=None)      # E[f | theta] (Q, M); ``given``: indices of the
                                          # components of theta that are known, the others
                                          # are marginalised (the paper's Fig. 8 queries)

Fitting may use NumPy or scikit-learn; the fitted parameters are float64 torch tensors
(``to(device)`` moves them), and :meth:`DependencyModel.predict` on a tensor is torch end
to end, so autograd flows from theta to f. A NumPy theta gives a NumPy f, computed in
NumPy on a CPU model (the same code, :mod:`phmm_pyro.parametrisation.arrays`: generation's
queries need no gradient and pay ~1 us per operation instead of torch's ~5-10 us).
"""

from __future__ import annotations

import numpy as np
import torch

from ...ops.thmm import DTYPE
from ..arrays import numpy_view

__all__ = ["DependencyModel", "as_2d", "check_count", "state_array"]


def as_2d(x, what: str) -> np.ndarray:
    """``x`` as a finite float64 (n, d) array (a vector is one row), or ``ValueError``."""
    x = np.asarray(x, dtype=np.float64)
    if x.ndim == 1:
        x = x[None]
    if x.ndim != 2:
        raise ValueError(f"expected {what} of shape (n, d), got {x.shape}")
    if not np.isfinite(x).all():
        raise ValueError(f"{what} contains NaN or inf")
    return x


def check_count(meta, key) -> int:
    v = meta.get(key)
    if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < 0:
        raise ValueError(f"{key}: expected a count (int >= 0), got {v!r}")
    return int(v)


def state_array(arrays, key, shape) -> np.ndarray:
    """``arrays[key]`` as float64, of exactly ``shape`` (``None``: any size on that axis)
    and finite, or ``ValueError`` naming it."""
    if key not in arrays:
        raise ValueError(f"missing tensor {key!r}")
    a = np.asarray(arrays[key], dtype=np.float64)
    if a.ndim != len(shape) or any(s is not None and n != s
                                   for n, s in zip(a.shape, shape, strict=True)):
        want = tuple("n" if s is None else s for s in shape)
        raise ValueError(f"{key}: expected shape {want}, got {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError(f"{key}: contains NaN or inf")
    return a


class DependencyModel:
    """Base of the dependency models: checks, ``predict`` dispatch, state, device.

    Subclasses set ``kind``, implement ``_fit(theta, f, groups)`` (NumPy in, fitted tensors
    stored) and ``_mean(theta, given) -> (Q, M)`` on a float64 tensor, and list their fitted
    tensors in ``ARRAYS`` as ``(attribute, key)``.
    """

    kind = "base"
    #: ``_mean`` takes a NumPy theta too (then reads :meth:`_fitted` as NumPy).
    numpy_mean = False
    #: Fitted attributes :meth:`state_dict` stores (subclasses extend it).
    FITTED = ("n_theta_", "n_f_", "theta_min_", "theta_max_")
    #: ``(attribute, array key)`` of the fitted tensors.
    ARRAYS = ()

    def fit(self, theta, f, groups=None):
        """Fit on theta (S, P) and f (S, M); ``groups``: a label per sample."""
        theta, f = as_2d(theta, "theta"), as_2d(f, "f")
        if theta.shape[0] != f.shape[0]:
            raise ValueError(f"theta has {theta.shape[0]} samples, f has {f.shape[0]}")
        self.n_theta_, self.n_f_ = theta.shape[1], f.shape[1]
        self.theta_min_, self.theta_max_ = theta.min(0), theta.max(0)
        self.__dict__.pop("_cache", None)  # what was precomputed belongs to the last fit
        self._fit(theta, f, groups)
        return self

    def _fit(self, theta, f, groups):
        pass

    def _tensor(self, a) -> torch.Tensor:
        return torch.as_tensor(np.asarray(a, dtype=np.float64), dtype=DTYPE,
                               device=self.device)

    @property
    def device(self) -> torch.device:
        return getattr(self, "_device", torch.device("cpu"))

    def to(self, device) -> DependencyModel:
        """Move the fitted tensors to ``device`` (in place, as ``nn.Module.to``)."""
        self._device = torch.device(device)
        for attr, _ in self.ARRAYS:
            if hasattr(self, attr):
                setattr(self, attr, getattr(self, attr).to(self._device))
        self.__dict__.pop("_cache", None)
        return self

    def _check_given(self, given) -> list:
        if not hasattr(self, "n_theta_"):
            raise RuntimeError(f"this {type(self).__name__} is not fitted yet; call fit first")
        if given is None:
            return list(range(self.n_theta_))
        given = sorted({int(i) for i in given})
        if given and (given[0] < 0 or given[-1] >= self.n_theta_):
            raise ValueError(f"given indices must lie in [0, {self.n_theta_}), got {given}")
        return given

    def _query(self, theta, given):
        """(theta as a (Q, P) float64 tensor on the model's device, given, was_numpy)."""
        given = self._check_given(given)
        numpy_in = not isinstance(theta, torch.Tensor)
        if numpy_in:
            theta = self._tensor(as_2d(theta, "theta"))
        else:
            theta = theta.to(dtype=DTYPE, device=self.device)
            theta = theta[None] if theta.dim() == 1 else theta
        if theta.dim() != 2 or theta.shape[1] != self.n_theta_:
            raise ValueError(f"expected theta with {self.n_theta_} components, got shape "
                             f"{tuple(theta.shape)}")
        return theta, given, numpy_in

    def predict(self, theta, given=None):
        """E[f | theta] (Q, M) for theta (Q, P): a tensor for a tensor (differentiable), a
        NumPy array for anything else."""
        if (self.numpy_mean and not isinstance(theta, torch.Tensor)
                and self.device.type == "cpu"):
            given = self._check_given(given)
            theta = as_2d(theta, "theta")
            if theta.shape[1] != self.n_theta_:
                raise ValueError(f"expected theta with {self.n_theta_} components, got "
                                 f"shape {theta.shape}")
            return self._mean(theta, given)
        theta, given, numpy_in = self._query(theta, given)
        f = self._mean(theta, given)
        return f.detach().cpu().numpy() if numpy_in else f

    def responsibilities(self, theta, given=None):
        """Mixture responsibilities of a query (only the GMM has them)."""
        return None

    def _fitted(self, attr: str, numpy: bool):
        """The fitted tensor ``attr``, or its NumPy view (CPU models, cached)."""
        value = getattr(self, attr)
        return numpy_view(self, attr, value) if numpy else value

    def _cached(self, key, make):
        """Input-independent pieces (index tensors) built once per key on the device."""
        cache = self.__dict__.setdefault("_cache", {})
        if key not in cache:
            cache[key] = make()
        return cache[key]

    # State ------------------------------------------------------------------------------
    def hyperparameters(self) -> dict:
        """The ``__init__`` arguments, JSON-able."""
        return {}

    def state_dict(self) -> tuple[dict, dict]:
        """``(arrays, meta)``: the fitted tensors as float64 NumPy arrays and JSON-able
        metadata (``kind``, hyper-parameters, ``n_theta``, ``n_f``). Raises
        ``RuntimeError`` if the model is not fitted, or has a fitted attribute (trailing
        underscore) it does not know how to store, so that a new attribute cannot be lost
        silently."""
        if not hasattr(self, "n_theta_"):
            raise RuntimeError(f"this {type(self).__name__} is not fitted yet; call fit first")
        unknown = sorted(k for k in vars(self) if k.endswith("_") and not k.startswith("_")
                         and k not in self.FITTED)
        if unknown:
            raise RuntimeError(f"{type(self).__name__}.state_dict does not store {unknown}; "
                               "add them to FITTED and to state_dict / from_state")
        arrays = {"theta_min": np.asarray(self.theta_min_, dtype=np.float64),
                  "theta_max": np.asarray(self.theta_max_, dtype=np.float64)}
        arrays.update({key: getattr(self, attr).detach().cpu().numpy()
                       for attr, key in self.ARRAYS})
        meta = {"kind": self.kind, "hyper": self.hyperparameters(),
                "n_theta": int(self.n_theta_), "n_f": int(self.n_f_)}
        meta.update(self._extra_meta())
        return arrays, meta

    def _extra_meta(self) -> dict:
        return {}

    @classmethod
    def from_state(cls, arrays, meta, device=None):
        """Rebuild a fitted model from :meth:`state_dict`'s output, checking every shape
        and that every value is finite (``ValueError`` naming the entry otherwise);
        tensors on ``device`` (default CPU)."""
        if meta.get("kind") != cls.kind:
            raise ValueError(f"the state is of a {meta.get('kind')!r} dependency model, not "
                             f"{cls.kind!r}")
        try:
            dep = cls(**dict(meta.get("hyper", {})))
        except TypeError as e:
            raise ValueError(f"{cls.kind} dependency model settings: {e}") from e
        if device is not None:
            dep._device = torch.device(device)
        P, M = check_count(meta, "n_theta"), check_count(meta, "n_f")
        dep.n_theta_, dep.n_f_ = P, M
        dep.theta_min_ = state_array(arrays, "theta_min", (P,))
        dep.theta_max_ = state_array(arrays, "theta_max", (P,))
        dep._load_state(arrays, meta)
        return dep

    def _load_state(self, arrays, meta):
        pass
