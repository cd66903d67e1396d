"""Where the motion is: the position channels of online recognition.

:class:`PositionModel` (the displacement from the start as a function of phase, regressed
on the environment) and :class:`DemoPaths` (the motion against every stored demonstration at
the same time since the start). Both read the demonstrations stored with the model through
``system.demo_paths(primitive)`` / ``system.demo_statistics(primitive)``; their Gaussian
densities are :func:`~phmm_pyro.ops.gaussian.gaussian_weights` on the quadratic features.
"""

from __future__ import annotations

import numpy as np
import torch

from ..ops.backend import exp_floor
from ..ops.gaussian import gaussian_weights, quadratic_features
from ..ops.kinematics import path_length

__all__ = ["DemoPaths", "PositionModel", "mean_path_length"]

def mean_path_length(system, primitives, dim: int = 2) -> float:
    """Mean path length (of the first ``dim`` coordinates) of the demos stored with
    ``system`` (the scale of the position channels' spreads), in the model's units."""
    return max(float(np.mean([path_length(np.asarray(xy)[:, :dim]) for p in primitives
                              for _, xy in system.demo_paths(p, model_units=True)])), 1e-9)


def _model_dim(system) -> int:
    return int(getattr(system.library, "dim", 2))


def _pairs(D):
    """The products x_i x_j, i <= j, in the order of the planar tables ((0,0), (0,1), ...)."""
    return [(i, j) for i in range(D) for j in range(i, D)]


def _weights(mean, cov) -> np.ndarray:
    """(..., 1 + D + D^2) weights of ``log N(x | mean, cov)`` on ``quadratic_features(x)``."""
    # NumPy in, NumPy out: computed on the CPU (the recognizer's per-sample arrays live there)
    return gaussian_weights(torch.as_tensor(mean, dtype=torch.float64, device="cpu"),
                            torch.as_tensor(cov, dtype=torch.float64, device="cpu"),
                            what="position covariance").numpy()


class PositionModel:
    """The displacement from the start as a function of phase, per primitive, for one
    environment: a linear-Gaussian regression on the environment of the demonstrations'
    paths, on a common phase grid.

    For primitive p and phase tau, ``x - x_0 ~ N(a_p(tau), S_p(tau))``: ``a_p`` the
    least-squares (ridge on the slopes) prediction at the environment of the demos'
    displacements from their start at phase tau (their sample index over their length), and
    ``S_p`` the residual covariance of that regression plus an isotropic floor (``floor``
    times the mean path length of all demos, the same for every primitive). This is what nearest-demonstration matching
    knows (where a motion of this primitive is at this point of it), as a density: the
    time warps and lateral deviations of the demos are its spread; the environment moves its
    mean (a wider box, a wider detour). The invariant tHMM features (speed, heading) discard
    it. D = 2 or 3 coordinates (the model's).

    ``log_prob(tau (J,), dx, dy[, dz])`` gives the log-density (P, J) for phases ``min(tau, 1)``
    on a grid of ``n_grid`` phases (nearest grid point for the covariance, linear
    interpolation for the mean). ``start_log_prob(x, y[, z])`` (P,) is the density of where the
    motion starts, in absolute coordinates (the demos' start mean and covariance plus the
    floor), taken once, at the first sample: nothing in navigation (every demo starts at
    the origin), much on LASA (each shape starts in its own region).
    """

    def __init__(self, mean, cov, start_mean=None, start_cov=None):
        mean = np.asarray(mean, dtype=np.float64)  # (P, G, D)
        cov = np.asarray(cov, dtype=np.float64)  # (P, G, D, D)
        D = mean.shape[-1] if mean.ndim == 3 else 0
        if D not in (2, 3) or cov.shape != mean.shape + (D,):
            raise ValueError(f"expected mean (P, G, D) and cov (P, G, D, D), D = 2 or 3, "
                             f"got {mean.shape} and {cov.shape}")
        self.D = D
        finite = np.isfinite(mean).all() and np.isfinite(cov).all()
        if not (finite and (np.linalg.eigvalsh(cov)[..., 0] > 0).all()):
            raise ValueError("position model: non-finite mean or singular covariance")
        self.mean = mean
        self.cov = cov
        self.start_mean = self.start_cov = None
        if start_mean is not None:
            sm = np.asarray(start_mean, dtype=np.float64)
            sc = np.asarray(start_cov, dtype=np.float64)
            if sm.shape != (mean.shape[0], D) or sc.shape != (mean.shape[0], D, D) or not (
                    np.isfinite(sm).all() and np.isfinite(sc).all() and
                    (np.linalg.det(sc) > 0).all()):
                raise ValueError("position model: bad start mean or covariance")
            self.start_mean, self.start_cov = sm, sc
        self._G = mean.shape[1]
        # Primitive-major tables, one gather along the grid each per sample: (2 D, P, G) the
        # mean at g and its increment to g + 1 (linear interpolation), per coordinate, and
        # (D (D + 1) / 2 + 1, P, G) the precision entries and log-normaliser at g (nearest
        # grid point); every slice of a gather is a contiguous (P, J) array.
        m = mean.transpose(2, 0, 1)  # (D, P, G)
        dm = np.concatenate([np.diff(m, axis=-1), np.zeros_like(m[..., :1])], -1)
        self._lin = np.ascontiguousarray(np.stack(
            [a for d in range(D) for a in (m[d], dm[d])], 0))
        # log N(r | 0, S) = W . [1, r, vec(r r^T)]: the quadratic terms (r_i r_j, i <= j,
        # the symmetric pair folded) and the constant.
        W = _weights(np.zeros(D), cov)  # (P, G, 1 + D + D^2)
        self._pairs = _pairs(D)
        quad = [W[..., 1 + D + i * D + j] + W[..., 1 + D + j * D + i] if i != j else
                W[..., 1 + D + i * D + i] for i, j in self._pairs]
        self._near = np.ascontiguousarray(np.stack(quad + [W[..., 0]], 0))
        self._start_w = None if self.start_mean is None else \
            _weights(self.start_mean, self.start_cov)  # (P, 7)

    @classmethod
    def from_system(cls, system, primitives, env, floor: float = 0.005, n_grid: int = 101,
                    ridge: float = 1.0):
        """From the demonstrations stored with ``system`` (``system.demo_paths``), or ``None``
        when some primitive has none."""
        names = tuple(system.library.env_names)
        q = np.array([float(env[e]) for e in names], dtype=np.float64)
        grid = np.linspace(0.0, 1.0, n_grid)
        if not all(system.demo_paths(p, model_units=True) for p in primitives):
            return None
        D = _model_dim(system)
        # One floor for every primitive: a floor that grew with each primitive's own path
        # length would favour the short ones wherever all primitives agree (the start).
        var_floor = (floor * mean_path_length(system, primitives, D)) ** 2
        means, covs, starts = [], [], []
        for p in primitives:
            paths = system.demo_paths(p, model_units=True)
            E = np.stack([np.asarray(e, dtype=np.float64).reshape(-1) for e, _ in paths])
            Y = np.stack([cls._on_grid(np.asarray(xy, dtype=np.float64)[:, :D], grid)
                          for _, xy in paths])  # (n, G, D)
            n = len(paths)
            # Standardised environment, centred on the query: the intercept is the
            # prediction. Ridge on the slopes (none on the intercept).
            scale = E.std(0)
            scale = np.where(scale > 1e-12, scale, 1.0)
            X = np.column_stack([np.ones(n), (E - q) / scale]) if E.shape[1] else np.ones((n, 1))
            reg = np.diag([0.0] + [ridge] * (X.shape[1] - 1))
            coef = np.linalg.solve(X.T @ X + reg, X.T @ Y.reshape(n, -1))  # (k, G*2)
            res = (Y.reshape(n, -1) - X @ coef).reshape(n, len(grid), D)
            dof = max(n - np.linalg.matrix_rank(X), 1)
            cov = np.einsum("ngi,ngj->gij", res, res) / dof
            cov = cov + var_floor * np.eye(D)
            means.append(coef[0].reshape(len(grid), D))
            covs.append(cov)
            # Where this primitive's demos start (absolute: the frame the environment is
            # described in); a single demo gets the floor.
            x0 = np.stack([np.asarray(xy, dtype=np.float64)[0, :D] for _, xy in paths])
            starts.append((x0.mean(0), np.cov(x0.T, bias=True).reshape(D, D) +
                           var_floor * np.eye(D)))
        return cls(np.stack(means), np.stack(covs), np.stack([m for m, _ in starts]),
                   np.stack([c for _, c in starts]))

    @staticmethod
    def _on_grid(xy, grid):
        """A path's displacement from its start at phases ``grid`` (its index over its
        length: the stored paths are thinned uniformly in time)."""
        if len(xy) == 1:
            return np.zeros((len(grid), xy.shape[1]))
        u = np.linspace(0.0, 1.0, len(xy))
        d = xy - xy[0]
        return np.column_stack([np.interp(grid, u, d[:, i]) for i in range(xy.shape[1])])

    def start_log_prob(self, *coords):
        """log N((x, y[, z]); start mean_p, start cov_p), shape (P,) (0 without a start
        model)."""
        if self.start_mean is None:
            return np.zeros(self.mean.shape[0])
        return self._start_w @ quadratic_features(np.array(coords, dtype=np.float64))

    def log_prob(self, tau, *disp):
        """log N((dx, dy[, dz]); a_p(tau_j), S_p(tau_j)), shape (P, J)."""
        if len(disp) != self.D:
            raise ValueError(f"expected {self.D} displacement coordinates, got {len(disp)}")
        u = np.minimum(np.asarray(tau, dtype=np.float64), 1.0) * (self._G - 1)
        lo = u.astype(np.int64)  # u >= 0
        w = u - lo  # (J,), broadcast over the primitives
        # take, not fancy indexing: the same entries, ~1 us instead of ~8 per gather
        lin = self._lin.take(lo, -1)  # (2 D, P, J)
        near = self._near.take(np.rint(u).astype(np.int64), -1)
        r = [disp[i] - (lin[2 * i] + w * lin[2 * i + 1]) for i in range(self.D)]
        out = near[-1]
        for k, (i, j) in enumerate(self._pairs):
            out = out + near[k] * r[i] * r[j]
        return out


class DemoPaths:
    """Where the motion is, against every stored demonstration at the same time since the
    start: a mixture over each primitive's demos of Gaussian paths.

    For primitive p, ``p(x_1..t | p) = sum_d w_d prod_k N(x_k - x_0; r_d(t_k), sigma^2 I)``
    with ``r_d`` the displacement of demo d from its start, at the same time since the
    start (held at its end after it), and ``w_d`` a kernel in the environment (``bandwidth``
    times the environment's spread over the demos). What nearest-demonstration matching
    does, as a likelihood. Per sample: one interpolation per demo and a running sum;
    ``log_prob()`` gives the per-primitive log-likelihood so far (P,).
    """

    def __init__(self, disp, lengths, durations, owner, log_w, sigma, n_primitives):
        self.disp = np.asarray(disp, dtype=np.float64)  # (n_demos, L, dim), end-padded
        n = np.asarray(lengths, dtype=np.int64)  # (D,) points of each demo
        self.durations = np.asarray(durations, dtype=np.float64)  # (D,) s
        self.owner = np.asarray(owner, dtype=np.int64)  # (D,) sorted
        self.log_w = np.asarray(log_w, dtype=np.float64)
        self.sigma2 = float(sigma) ** 2
        self.P = int(n_primitives)
        self._starts = np.searchsorted(self.owner, np.arange(self.P))
        self._L = self.disp.shape[1]
        # Points are equally spaced in time over each demo's duration.
        step = self.durations / np.maximum(n - 1, 1)
        self._inv_step = 1.0 / np.where(step > 0, step, 1.0)
        # One flat table, one gather per sample: (2 dim, n_demos L), each coordinate's
        # point and its increment to the next point (interpolation; 0 after the last).
        dim = self.disp.shape[-1]
        nxt = np.concatenate([self.disp[:, 1:], self.disp[:, -1:]], 1)
        self._table = np.ascontiguousarray(np.stack(
            [a for i in range(dim) for a in (self.disp[..., i], nxt[..., i] - self.disp[..., i])],
            0).reshape(2 * dim, -1))
        self._base = np.arange(len(self.owner)) * self._L
        self._top = n - 1.0
        dim = self.disp.shape[-1]
        W = _weights(np.zeros(dim), self.sigma2 * np.eye(dim))  # isotropic: c + h |r|^2
        self._c, self._h = float(W[0]), float(W[1 + dim])
        self.reset()

    def reset(self):
        self.acc = np.zeros(len(self.owner))
        self._weight_of = self._owner_weight = None

    @classmethod
    def from_system(cls, system, primitives, env, sigma: float = 0.02,
                    bandwidth: float = 0.5):
        """From the demos and their durations stored with ``system``, or ``None`` without."""
        names = tuple(system.library.env_names)
        q = np.array([float(env[e]) for e in names], dtype=np.float64)
        disp, owner, envs, durs = [], [], [], []
        dim = _model_dim(system)
        for i, p in enumerate(primitives):
            paths = system.demo_paths(p, model_units=True)
            d = system.demo_statistics(p, model_units=True).get("durations")
            if not paths or d is None or len(d) != len(paths):
                return None
            for (e, xy), T in zip(paths, d, strict=True):
                xy = np.asarray(xy, dtype=np.float64)[:, :dim]
                disp.append(xy - xy[0])
                owner.append(i)
                envs.append(np.asarray(e, dtype=np.float64).reshape(-1))
                durs.append(float(T))
        L = max(len(x) for x in disp)
        pad = np.stack([np.vstack([x, np.repeat(x[-1:], L - len(x), 0)]) for x in disp])
        E = np.stack(envs)
        owner = np.array(owner)
        log_w = np.zeros(len(owner))
        if E.shape[1]:
            h = bandwidth * np.where(E.std(0) > 1e-12, E.std(0), 1.0)
            log_w = -0.5 * (((E - q) / h) ** 2).sum(1)
        for i in range(len(primitives)):  # normalised within each primitive
            m = owner == i
            log_w[m] -= np.logaddexp.reduce(log_w[m])
        return cls(pad, [len(x) for x in disp], durs, owner, log_w,
                   sigma * mean_path_length(system, primitives, dim), len(primitives))

    def update(self, t, disp, weight=None):
        """Take the displacement ``disp`` (dx, dy[, dz]) at time ``t`` since the start."""
        u = np.minimum(t * self._inv_step, self._top)
        lo = np.minimum(u.astype(np.int64), self._L - 2)
        f = u - lo
        rows = self._table.take(self._base + lo, -1)  # (2 dim, n_demos)
        sq = None
        for k, c in enumerate(disp):
            e = c - (rows[2 * k] + f * rows[2 * k + 1])
            sq = e * e if sq is None else sq + e * e
        ll = self._h * sq + self._c
        if weight is not None:
            if weight is not self._weight_of:  # a new sample period: gather once
                self._weight_of, self._owner_weight = weight, weight[self.owner]
            ll = ll * self._owner_weight
        self.acc += ll

    def log_prob(self, weight=1.0):
        """log sum_d w_d exp(weight * acc_d) per primitive, (P,); for a sequence of W
        weights (the posterior's and the rule's at once), (W, P)."""
        if np.ndim(weight) == 0:
            z = self.log_w + weight * self.acc
            m = np.maximum.reduceat(z, self._starts)
            return m + np.log(np.add.reduceat(exp_floor(z - m.take(self.owner)), self._starts))
        z = self.log_w + np.asarray(weight, dtype=np.float64)[:, None] * self.acc
        m = np.maximum.reduceat(z, self._starts, axis=1)
        return m + np.log(np.add.reduceat(exp_floor(z - m.take(self.owner, 1)), self._starts,
                                          axis=1))

