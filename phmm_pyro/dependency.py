"""Dependency models f(theta): how the words and the environment change a tHMM's parameters.

One interface (docs/design.md section 6)::

    model.fit(theta, f, groups=None)      # theta (S, P), f (S, M), groups: label per sample
    model.predict(theta, given=None)      # E[f | theta] (Q, M); ``given``: indices of the
                                          # components of theta that are known, the others
                                          # are marginalised (the paper's Fig. 8 queries)

- :class:`GMMDependency` (``gmm``, the paper): a Gaussian mixture over the joint
  ``[f, theta]``, then Gaussian mixture regression on theta. Dimensions are standardised and
  every covariance is regularised (``reg`` times the identity in standardised units): f has
  ~80 dimensions, there are ~150 samples, and binary word features make blocks of the
  covariance singular.
- :class:`LinearDependency` (``linear``): ridge regression ``f = W theta + b`` (the linear PHMM
  of Wilson & Bobick). Marginal queries replace the unknown components by their conditional
  mean given the known ones (a Gaussian fit of the training theta), which is exact for a
  linear model.
- :class:`NoDependency` (``none``): ``f = 0``, the plain tHMM (the lower bound).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from .ops import gaussian_condition, gmr, mvn_log_prob

__all__ = ["DEPENDENCY_MODELS", "GMMDependency", "LinearDependency", "NoDependency",
           "make_dependency"]


def _as2d(x, what):
    x = np.asarray(x, dtype=np.float64)
    if x.ndim == 1:
        x = x[None]
    if x.ndim != 2:
        raise ValueError(f"expected {what} of shape (n, d), got {x.shape}")
    if not np.isfinite(x).all():
        raise ValueError(f"{what} contains NaN or inf")
    return x


class _Base:
    def _check_fit(self, theta, f):
        theta, f = _as2d(theta, "theta"), _as2d(f, "f")
        if theta.shape[0] != f.shape[0]:
            raise ValueError(f"theta has {theta.shape[0]} samples, f has {f.shape[0]}")
        self.n_theta_, self.n_f_ = theta.shape[1], f.shape[1]
        self.theta_min_, self.theta_max_ = theta.min(0), theta.max(0)
        return theta, f

    def _check_query(self, theta, given):
        if not hasattr(self, "n_theta_"):
            raise RuntimeError(f"this {type(self).__name__} is not fitted yet; call fit first")
        theta = _as2d(theta, "theta")
        if theta.shape[1] != self.n_theta_:
            raise ValueError(f"expected theta with {self.n_theta_} components, got "
                             f"{theta.shape[1]}")
        if given is None:
            given = list(range(self.n_theta_))
        given = sorted({int(i) for i in given})
        if given and (given[0] < 0 or given[-1] >= self.n_theta_):
            raise ValueError(f"given indices must lie in [0, {self.n_theta_}), got {given}")
        return theta, given

    def responsibilities(self, theta, given=None):
        """Mixture responsibilities of a query (only the GMM has them)."""
        return None

    # State ------------------------------------------------------------------------------
    #: Fitted attributes :meth:`state_dict` stores (subclasses extend it).
    FITTED = ("n_theta_", "n_f_", "theta_min_", "theta_max_")
    #: ``(attribute, array key)`` of the fitted arrays, beyond ``theta_min``/``theta_max``.
    ARRAYS = ()

    def hyperparameters(self) -> dict:
        """The ``__init__`` arguments, JSON-able."""
        return {}

    def state_dict(self) -> tuple[dict, dict]:
        """``(arrays, meta)``: the fitted arrays as float64 NumPy arrays and JSON-able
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
        arrays = {key: np.asarray(getattr(self, attr), dtype=np.float64)
                  for attr, key in (("theta_min_", "theta_min"), ("theta_max_", "theta_max"),
                                    *self.ARRAYS)}
        meta = {"kind": self.kind, "hyper": self.hyperparameters(),
                "n_theta": int(self.n_theta_), "n_f": int(self.n_f_)}
        meta.update(self._extra_meta())
        return arrays, meta

    def _extra_meta(self) -> dict:
        return {}

    @classmethod
    def from_state(cls, arrays, meta):
        """Rebuild a fitted model from :meth:`state_dict`'s output, checking every shape
        and that every value is finite (``ValueError`` naming the entry otherwise)."""
        if meta.get("kind") != cls.kind:
            raise ValueError(f"the state is of a {meta.get('kind')!r} dependency model, not "
                             f"{cls.kind!r}")
        try:
            dep = cls(**dict(meta.get("hyper", {})))
        except TypeError as e:
            raise ValueError(f"{cls.kind} dependency model settings: {e}") from e
        P, M = _count(meta, "n_theta"), _count(meta, "n_f")
        dep.n_theta_, dep.n_f_ = P, M
        dep.theta_min_ = _array(arrays, "theta_min", (P,))
        dep.theta_max_ = _array(arrays, "theta_max", (P,))
        dep._load_state(arrays, meta)
        return dep

    def _load_state(self, arrays, meta):
        pass


def _count(meta, key):
    v = meta.get(key)
    if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < 0:
        raise ValueError(f"{key}: expected a count (int >= 0), got {v!r}")
    return int(v)


def _array(arrays, key, shape):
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


def _json_labels(groups):
    return [g if isinstance(g, str | int | float) else str(g) for g in groups.tolist()]


class NoDependency(_Base):
    """``f(theta) = 0``: the parameterised model is the trained tHMM."""

    kind = "none"

    def fit(self, theta, f, groups=None):
        self._check_fit(theta, f)
        return self

    def predict(self, theta, given=None):
        theta, _ = self._check_query(theta, given)
        return np.zeros((theta.shape[0], self.n_f_))


class LinearDependency(_Base):
    """Ridge regression on standardised theta.

    Parameters
    ----------
    alpha : float
        Ridge penalty (on standardised inputs).
    """

    kind = "linear"

    def __init__(self, alpha: float = 1e-3):
        if alpha < 0:
            raise ValueError(f"alpha must be >= 0, got {alpha}")
        self.alpha = alpha

    def fit(self, theta, f, groups=None):
        theta, f = self._check_fit(theta, f)
        self.mean_, self.std_ = theta.mean(0), theta.std(0)
        self.std_[self.std_ < 1e-12] = 1.0
        z = (theta - self.mean_) / self.std_
        self.f_mean_ = f.mean(0)
        P = z.shape[1]
        gram = z.T @ z + self.alpha * np.eye(P)
        self.coef_ = np.linalg.solve(gram, z.T @ (f - self.f_mean_))  # (P, M)
        # A Gaussian over theta for marginal queries.
        self.theta_cov_ = np.cov(theta.T, bias=True).reshape(P, P) + 1e-6 * np.diag(
            self.std_ ** 2)
        return self

    FITTED = _Base.FITTED + ("mean_", "std_", "f_mean_", "coef_", "theta_cov_")
    ARRAYS = (("mean_", "mean"), ("std_", "std"), ("f_mean_", "f_mean"), ("coef_", "coef"),
              ("theta_cov_", "theta_cov"))

    def hyperparameters(self) -> dict:
        return {"alpha": float(self.alpha)}

    def _load_state(self, arrays, meta):
        P, M = self.n_theta_, self.n_f_
        self.mean_ = _array(arrays, "mean", (P,))
        self.std_ = _array(arrays, "std", (P,))
        self.f_mean_ = _array(arrays, "f_mean", (M,))
        self.coef_ = _array(arrays, "coef", (P, M))
        self.theta_cov_ = _array(arrays, "theta_cov", (P, P))

    def predict(self, theta, given=None):
        theta, given = self._check_query(theta, given)
        if len(given) < self.n_theta_:
            theta = self._fill_unknown(theta, given)
        z = (theta - self.mean_) / self.std_
        return self.f_mean_ + z @ self.coef_

    def _fill_unknown(self, theta, given):
        rest = [i for i in range(self.n_theta_) if i not in given]
        out = theta.copy()
        if not given:
            out[:, rest] = self.mean_[rest]
            return out
        cm, _, _ = gaussian_condition(
            torch.as_tensor(self.mean_)[None], torch.as_tensor(self.theta_cov_)[None],
            given, rest, torch.as_tensor(theta[:, given]))
        out[:, rest] = cm[:, 0].numpy()
        return out


class GMMDependency(_Base):
    """A Gaussian mixture over ``[f, theta]`` with GMR conditioning on theta (the paper).

    Parameters
    ----------
    n_components : int
        Mixture components (paper: 8); capped at the number of samples.
    reg : float
        Added to every covariance's diagonal, in standardised units.
    max_iter, tol : EM stopping.
    seed : int
        Seeds the k-means++ initialisation.
    init : {"kmeans", "groups"}
        ``kmeans``: seeded k-means++ (the paper's mixture; its components need not follow
        primitives). ``groups``: one component per group label passed to :meth:`fit` (one per
        training primitive), fitted on its own samples and then refined by EM (``max_iter``
        iterations; 0 keeps the per-group fit). Then a query's responsibilities follow how
        close its theta is to each primitive's, the words naming the primitive included, so
        an unseen primitive borrows the effects of its closest-named ones, the same on every
        seed.

    Attributes
    ----------
    weights_ (K,), means_ (K, M + P), covs_ (K, M + P, M + P) in standardised units;
    history_ : log-likelihood per EM iteration; train_resp_ (S, K) responsibilities of the
    training samples; groups_ their labels (for :meth:`group_weights`).
    """

    kind = "gmm"

    def __init__(self, n_components: int = 8, reg: float = 0.1, max_iter: int = 200,
                 tol: float = 1e-8, seed: int = 0, init: str = "kmeans"):
        if n_components < 1:
            raise ValueError("n_components must be >= 1")
        if init not in ("kmeans", "groups"):
            raise ValueError(f"init must be 'kmeans' or 'groups', got {init!r}")
        self.init = init
        self.n_components = n_components
        self.reg = reg
        self.max_iter = max_iter
        self.tol = tol
        self.seed = seed

    def fit(self, theta, f, groups=None):
        theta, f = self._check_fit(theta, f)
        x = np.concatenate([f, theta], axis=1)
        self.mean_, self.std_ = x.mean(0), x.std(0)
        self.std_[self.std_ < 1e-12] = 1.0
        z = (x - self.mean_) / self.std_
        S, D = z.shape
        if self.init == "groups":
            if groups is None:
                raise ValueError("init='groups' needs the group label of every sample")
            labels = np.asarray(groups)
            if labels.shape != (S,):
                raise ValueError(f"expected {S} group labels, got shape {labels.shape}")
            uniq = list(dict.fromkeys(labels.tolist()))
            resp = (labels[:, None] == np.array(uniq, dtype=labels.dtype)[None]).astype(float)
        else:
            K = min(self.n_components, S)
            resp = _kmeans_resp(z, K, np.random.default_rng(self.seed))
        eye = np.eye(D)
        history = []

        def m_step(resp):
            nk = resp.sum(0) + 1e-12
            mu = (resp.T @ z) / nk[:, None]
            diff = z[None] - mu[:, None]  # (K, S, D)
            cov = np.einsum("sk,ksd,kse->kde", resp, diff, diff) / nk[:, None, None]
            return nk / S, mu, cov + self.reg * eye

        w, mu, cov = m_step(resp)
        for _ in range(self.max_iter):
            logp = mvn_log_prob(torch.from_numpy(z)[:, None], torch.from_numpy(mu),
                                torch.from_numpy(cov)).numpy() + np.log(w)  # (S, K)
            ll = np.logaddexp.reduce(logp, axis=1)
            history.append(float(ll.sum()))
            resp = np.exp(logp - ll[:, None])
            if len(history) > 1 and abs(history[-1] - history[-2]) <= self.tol * abs(history[-2]):
                break
            w, mu, cov = m_step(resp)
        self.weights_, self.means_, self.covs_ = w, mu, cov
        self.history_ = history
        self.train_resp_ = resp
        self.groups_ = None if groups is None else np.asarray(groups)
        return self

    FITTED = _Base.FITTED + ("mean_", "std_", "weights_", "means_", "covs_", "history_",
                             "train_resp_", "groups_")
    ARRAYS = (("mean_", "mean"), ("std_", "std"), ("weights_", "weights"),
              ("means_", "means"), ("covs_", "covs"), ("train_resp_", "train_resp"))

    def hyperparameters(self) -> dict:
        return {"n_components": int(self.n_components), "reg": float(self.reg),
                "max_iter": int(self.max_iter), "tol": float(self.tol), "seed": int(self.seed),
                "init": self.init}

    def _extra_meta(self) -> dict:
        return {"history": [float(h) for h in self.history_],
                "groups": None if self.groups_ is None else _json_labels(self.groups_)}

    def _load_state(self, arrays, meta):
        P, M = self.n_theta_, self.n_f_
        self.weights_ = _array(arrays, "weights", (None,))
        K = self.weights_.shape[0]
        if K < 1:
            raise ValueError("weights: a mixture needs at least one component")
        self.mean_ = _array(arrays, "mean", (M + P,))
        self.std_ = _array(arrays, "std", (M + P,))
        self.means_ = _array(arrays, "means", (K, M + P))
        self.covs_ = _array(arrays, "covs", (K, M + P, M + P))
        groups = meta.get("groups")
        if groups is not None and not isinstance(groups, list):
            raise ValueError(f"groups: expected a list of labels or null, got {groups!r}")
        self.groups_ = None if groups is None else np.asarray(groups)
        n = None if groups is None else len(groups)
        self.train_resp_ = _array(arrays, "train_resp", (n, K))
        history = meta.get("history")
        if not isinstance(history, list) or not all(
                isinstance(h, int | float) and np.isfinite(h) for h in history):
            raise ValueError("history: expected a list of finite numbers")
        self.history_ = [float(h) for h in history]

    def _gmr(self, theta, given, with_cov=False):
        M = self.n_f_
        zin = (theta[:, given] - self.mean_[M + np.array(given, dtype=int)]) / \
            self.std_[M + np.array(given, dtype=int)]
        return gmr(torch.as_tensor(self.weights_), torch.as_tensor(self.means_),
                   torch.as_tensor(self.covs_), [M + i for i in given], list(range(M)),
                   torch.as_tensor(zin), with_cov=with_cov)

    def predict(self, theta, given=None):
        theta, given = self._check_query(theta, given)
        if not given:
            return np.tile(self.mean_[: self.n_f_] + self.std_[: self.n_f_] * (
                self.weights_ @ self.means_[:, : self.n_f_]), (theta.shape[0], 1))
        M = self.n_f_
        return self.mean_[:M] + self.std_[:M] * self._gmr(theta, given, False).mean.numpy()

    def responsibilities(self, theta, given=None):
        """GMR responsibilities h_k(theta), shape (Q, K)."""
        theta, given = self._check_query(theta, given)
        if not given:
            return np.tile(self.weights_, (theta.shape[0], 1))
        return self._gmr(theta, given).responsibilities.numpy()

    def group_weights(self, theta, given=None) -> dict:
        """Which training groups (primitives) a query leans on.

        ``sum_k h_k(theta) share_k(g)``, where ``share_k(g)`` is group g's fraction of
        component k's training responsibility. Returns one dict per query, groups sorted by
        weight.
        """
        if self.groups_ is None:
            raise RuntimeError("fit was called without groups")
        h = self.responsibilities(theta, given)
        labels = list(dict.fromkeys(self.groups_.tolist()))
        share = np.stack([self.train_resp_[self.groups_ == g].sum(0) for g in labels])
        share = share / np.maximum(share.sum(0, keepdims=True), 1e-300)  # (G, K)
        out = []
        for row in h:
            wts = share @ row
            order = np.argsort(-wts)
            out.append({labels[i]: float(wts[i]) for i in order})
        return out

def _kmeans_resp(z, K, rng, n_iter=25):
    """Hard responsibilities from seeded k-means++ / Lloyd iterations."""
    S = z.shape[0]
    centres = [z[rng.integers(S)]]
    for _ in range(1, K):
        d2 = np.min(((z[:, None] - np.array(centres)[None]) ** 2).sum(-1), axis=1)
        p = d2 / d2.sum() if d2.sum() > 0 else np.full(S, 1 / S)
        centres.append(z[rng.choice(S, p=p)])
    c = np.array(centres)
    for _ in range(n_iter):
        lab = np.argmin(((z[:, None] - c[None]) ** 2).sum(-1), axis=1)
        for k in range(K):
            if (lab == k).any():
                c[k] = z[lab == k].mean(0)
    lab = np.argmin(((z[:, None] - c[None]) ** 2).sum(-1), axis=1)
    resp = np.zeros((S, K))
    resp[np.arange(S), lab] = 1.0
    return resp


DEPENDENCY_MODELS = {"gmm": GMMDependency, "linear": LinearDependency, "none": NoDependency}


def make_dependency(kind: str = "gmm", **kwargs):
    """A dependency model by name: ``gmm``, ``linear``, ``none``, or ``gmm_groups`` (the GMM
    with one component per training primitive, ``init="groups", max_iter=0``)."""
    if kind == "gmm_groups":
        return GMMDependency(**{"init": "groups", "max_iter": 0, **kwargs})
    if kind not in DEPENDENCY_MODELS:
        raise ValueError(f"unknown dependency model {kind!r}; expected one of "
                         f"{sorted([*DEPENDENCY_MODELS, 'gmm_groups'])}")
    return DEPENDENCY_MODELS[kind](**kwargs)


def theta_names(vocabulary_words: Sequence[str], env_names: Sequence[str]) -> list[str]:
    """Names of theta's components: ``word:<w>`` then ``env:<name>``."""
    return [f"word:{w}" for w in vocabulary_words] + [f"env:{e}" for e in env_names]
