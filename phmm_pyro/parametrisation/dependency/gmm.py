"""``gmm``: a Gaussian mixture over ``[f, theta]`` and GMR conditioning on theta (the paper).

Dimensions are standardised and every covariance is regularised (``reg`` times the identity
in standardised units): f has ~80 dimensions, there are ~150 samples, and binary word
features make blocks of the covariance singular. The mixture is scikit-learn's
``GaussianMixture`` (k-means initialisation, EM, ``reg_covar``); the conditioning is
:func:`phmm_pyro.ops.gmr` on the fitted tensors.
"""

from __future__ import annotations

import numpy as np
import torch

from ...ops import gmr, mvn_log_prob
from ...ops.gaussian import ConditionTables, condition_tables
from ..arrays import expand
from .base import DependencyModel, state_array

__all__ = ["GMMDependency"]


def _json_labels(groups):
    return [g if isinstance(g, str | int | float) else str(g) for g in groups.tolist()]


class GMMDependency(DependencyModel):
    """A Gaussian mixture over ``[f, theta]`` with GMR conditioning on theta (the paper).

    Parameters
    ----------
    n_components : int
        Mixture components (paper: 8); capped at the number of samples.
    reg : float
        Added to every covariance's diagonal, in standardised units.
    max_iter, tol : EM stopping (relative gain of the log-likelihood below ``tol``).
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
    weights_ (K,), means_ (K, M + P), covs_ (K, M + P, M + P) in standardised units
    (tensors); history_ : log-likelihood per EM iteration; train_resp_ (S, K) responsibilities of the training samples; groups_ their
    labels (for :meth:`group_weights`).
    """

    kind = "gmm"
    numpy_mean = True
    FITTED = DependencyModel.FITTED + ("mean_", "std_", "weights_", "means_", "covs_",
                                       "history_", "train_resp_", "groups_")
    ARRAYS = (("mean_", "mean"), ("std_", "std"), ("weights_", "weights"),
              ("means_", "means"), ("covs_", "covs"), ("train_resp_", "train_resp"))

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

    def _fit(self, theta, f, groups):
        x = np.concatenate([f, theta], axis=1)
        mean, std = x.mean(0), x.std(0)
        std[std < 1e-12] = 1.0
        z = (x - mean) / std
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
            resp = _kmeans_resp(z, min(self.n_components, S), np.random.default_rng(self.seed))
        eye = np.eye(D)
        # The EM runs on the CPU (NumPy, float64); the fitted tensors go to the device.
        cpu = torch.device("cpu")
        zt = torch.as_tensor(z, device=cpu)[:, None]  # (S, 1, D)

        def m_step(resp):
            nk = resp.sum(0) + 1e-12
            mu = (resp.T @ z) / nk[:, None]
            diff = z[None] - mu[:, None]  # (K, S, D)
            cov = np.einsum("sk,ksd,kse->kde", resp, diff, diff) / nk[:, None, None]
            return nk / S, mu, cov + self.reg * eye

        w, mu, cov = m_step(resp)
        history = []
        for _ in range(self.max_iter):
            logp = mvn_log_prob(zt, torch.as_tensor(mu, device=cpu),
                                torch.as_tensor(cov, device=cpu)).numpy() + \
                np.log(w)  # (S, K)
            ll = np.logaddexp.reduce(logp, axis=1)
            history.append(float(ll.sum()))
            resp = np.exp(logp - ll[:, None])
            if len(history) > 1 and abs(history[-1] - history[-2]) <= self.tol * abs(history[-2]):
                break
            w, mu, cov = m_step(resp)
        self.mean_, self.std_ = self._tensor(mean), self._tensor(std)
        self.weights_, self.means_, self.covs_ = (self._tensor(a) for a in (w, mu, cov))
        self.history_ = history
        self.train_resp_ = self._tensor(resp)
        self.groups_ = None if groups is None else np.asarray(groups)

    def hyperparameters(self) -> dict:
        return {"n_components": int(self.n_components), "reg": float(self.reg),
                "max_iter": int(self.max_iter), "tol": float(self.tol), "seed": int(self.seed),
                "init": self.init}

    def _extra_meta(self) -> dict:
        return {"history": [float(h) for h in self.history_],
                "groups": None if self.groups_ is None else _json_labels(self.groups_)}

    def _load_state(self, arrays, meta):
        P, M = self.n_theta_, self.n_f_
        w = state_array(arrays, "weights", (None,))
        K = w.shape[0]
        if K < 1:
            raise ValueError("weights: a mixture needs at least one component")
        groups = meta.get("groups")
        if groups is not None and not isinstance(groups, list):
            raise ValueError(f"groups: expected a list of labels or null, got {groups!r}")
        n = None if groups is None else len(groups)
        for attr, key, shape in (("weights_", "weights", (K,)), ("mean_", "mean", (M + P,)),
                                 ("std_", "std", (M + P,)), ("means_", "means", (K, M + P)),
                                 ("covs_", "covs", (K, M + P, M + P)),
                                 ("train_resp_", "train_resp", (n, K))):
            setattr(self, attr, self._tensor(state_array(arrays, key, shape)))
        self.groups_ = None if groups is None else np.asarray(groups)
        history = meta.get("history")
        if not isinstance(history, list) or not all(
                isinstance(h, int | float) and np.isfinite(h) for h in history):
            raise ValueError("history: expected a list of finite numbers")
        self.history_ = [float(h) for h in history]

    def _gmr(self, theta, given):
        """GMR of the standardised outputs on the standardised known inputs (torch, or
        NumPy for a NumPy theta: the same tables as NumPy views)."""
        if isinstance(theta, np.ndarray):
            def make_numpy():
                pick, centre, scale, ins, outs, tables = self._gmr_tables(given)
                arr = ConditionTables(*(None if a is None else a.cpu().numpy()
                                        for a in tables[:5]))
                inv = np.linalg.inv(arr.chol) if arr.chol.shape[-1] > 1 else None
                return (None if pick is None else pick.cpu().numpy(), centre.cpu().numpy(),
                        scale.cpu().numpy(), ins, outs, arr._replace(chol_inv=inv))

            pick, centre, scale, ins, outs, tables = self._cached(
                ("gmr numpy", tuple(given)), make_numpy)
            zin = ((theta if pick is None else theta[:, pick]) - centre) / scale
            return gmr(self._fitted("weights_", True), None, None, ins, outs, zin,
                       with_cov=False, tables=tables)
        pick, centre, scale, ins, outs, tables = self._gmr_tables(given)
        zin = ((theta if pick is None else theta[:, pick]) - centre) / scale
        return gmr(self.weights_, self.means_, self.covs_, ins, outs, zin, with_cov=False,
                   tables=tables)

    def _gmr_tables(self, given):
        """The conditioning's input-independent parts, once per fit and set of inputs."""
        M = self.n_f_

        def make():
            cols = torch.as_tensor([M + i for i in given], dtype=torch.long,
                                   device=self.device)
            every = given == list(range(self.n_theta_))
            ins, outs = [M + i for i in given], list(range(M))
            # the conditioning's input-independent parts, once per fit and set of inputs
            tables = condition_tables(self.means_, self.covs_, ins, outs, with_cov=False)
            return (None if every else torch.as_tensor(given, dtype=torch.long,
                                                      device=self.device),
                    self.mean_[cols], self.std_[cols], ins, outs, tables)

        return self._cached(("gmr", tuple(given)), make)

    def _mean(self, theta, given):
        M = self.n_f_
        a = {k: self._fitted(k, isinstance(theta, np.ndarray))
             for k in ("mean_", "std_", "weights_", "means_")}
        if not given:
            out = a["mean_"][:M] + a["std_"][:M] * (a["weights_"] @ a["means_"][:, :M])
            return expand(out, theta.shape[0], M)
        return a["mean_"][:M] + a["std_"][:M] * self._gmr(theta, given).mean

    def responsibilities(self, theta, given=None):
        """GMR responsibilities h_k(theta), shape (Q, K) (NumPy for NumPy input)."""
        theta, given, numpy_in = self._query(theta, given)
        h = self.weights_.expand(theta.shape[0], -1) if not given else \
            self._gmr(theta, given).responsibilities
        return h.detach().cpu().numpy() if numpy_in else h

    def group_weights(self, theta, given=None) -> list[dict]:
        """Which training groups (primitives) a query leans on.

        ``sum_k h_k(theta) share_k(g)``, where ``share_k(g)`` is group g's fraction of
        component k's training responsibility. Returns one dict per query, groups sorted by
        weight.
        """
        if self.groups_ is None:
            raise RuntimeError("fit was called without groups")
        h = np.asarray(self.responsibilities(np.asarray(theta, dtype=np.float64) if not
                                             isinstance(theta, torch.Tensor) else
                                             theta.detach().cpu().numpy(), given))
        resp = self.train_resp_.detach().cpu().numpy()
        labels = list(dict.fromkeys(self.groups_.tolist()))
        share = np.stack([resp[self.groups_ == g].sum(0) for g in labels])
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
