"""Online recognition for physical interaction: one sample in, an estimate out.

A robot coupled to a person needs, at every control step, which primitive the partner is
performing, how far along it is, the predicted rest of the path, and whether the felt motion
contradicts the spoken command. :class:`OnlineRecognizer` gives all four from a trained
:class:`~phmm_pyro.system.MotionLanguageSystem`, in constant time and memory per sample.

Pipeline per sample ``(t, x, y)``:

1. **Causal invariants** (:class:`OnlineInvariantEncoder`). Positions are smoothed by a
   one-sided local polynomial fit (a causal Savitzky-Golay filter: the fit over the last
   ``window`` seconds, evaluated at the newest sample), whose derivative gives the speed and
   the tangent. No look-ahead and no whole-sequence smoothing. As offline, the tangent is
   defined only while moving (speed above ``moving_speed``) and held elsewhere, and the
   relative heading is measured from a reference direction: the displacement over the first
   ``ref_distance`` of travel (before that, the relative heading is 0).
2. **The unknown phase.** A phase time axis divides by the motion's duration T, unknown
   until the motion ends. We marginalise over it: a grid of J duration hypotheses
   ``T_j`` (log-spaced over the training durations of all primitives, widened by
   ``duration_margin``), each filtered with ``tau = t / T_j``, with a prior per primitive
   from a kernel density of its training durations. The posterior over hypotheses also
   estimates the duration, hence the phase. A model with the absolute time axis needs one
   hypothesis. Whether each sample's time coordinate carries the Jacobian ``1 / T_j``
   (which makes the hypotheses densities of the same observation, t) is an option: with
   it, the ``-n log T_j`` term biased the duration short (mean phase error at 50 %
   observed 0.094 with it, 0.067 without, navigation held-out demos), so it is off by
   default. **Duration-aware states** (``duration_aware``): a state's speed averages fast
   and slow demos, but within one motion the speed scales like 1 / T, so under hypothesis
   T_j each state's speed mean is moved by a regression on 1 / T of the PHMM's per-demo
   adaptations (phase error at 50 % 0.061 vs 0.067; recognition at 30-50 % observed
   5-17 points higher). (Measured in ``benchmarks/online.py``; see the README's "Online
   recognition".)
3. **Forward filtering** over every primitive's tHMM (lambda_bar, f = 0, as the offline
   recognition of :mod:`phmm_pyro.describe`; each state's feature covariance widened by
   the causal features' estimation noise, ``feature_noise``) and every duration
   hypothesis at once: one
   left-to-right log-space recursion over an array (P, J, N). The prefix likelihood is
   ``log p(o_1..t | primitive) = log sum_j p(T_j) sum_i alpha_t(j, i)``; the likelihood of
   the motion having ended at the current sample adds the last state's exit and requires
   it, exactly as :meth:`~phmm_pyro.models.TimeBasedHMM.score` (with ``feature_noise=0``
   and ``duration_aware=False`` the model is the offline one: tested to 1e-8, and the
   filtered state against ``TimeBasedHMM.distribution().filter``).
4. **Where the motion is** (:class:`PositionModel`, ``position``). The invariant features
   discard position, which is what nearest-demonstration matching uses directly. The
   displacement from the first sample is one more emission, given the primitive and the
   duration hypothesis (phase ``t / T_j``): a Gaussian whose mean is a regression on the
   environment of the stored demos' displacements at that phase and whose covariance is
   the residual spread (time warps, lateral deviations) plus a floor common to all
   primitives. Being the same for every state of a hypothesis it is kept apart, (P, J),
   and weighted when the estimate is formed: by ``position_weight`` in the posterior, by
   the rule's own ``position_weight`` in the disagreement flag (positions stay correlated
   over most of a motion; counted like the features, a demo slightly off its primitive's
   mean path flagged a false disagreement on 14 % of matching pairs).
5. **Estimate**: the posterior over primitives (uniform prior), the best, its phase
   (posterior mean of ``min(t / T, 1)``; with the absolute axis ``t / (t + E[remaining])``
   from the filtered state), the elapsed fraction of its expected duration, and the
   disagreement flag of a :class:`DisagreementRule` when a sentence was given.
6. On request, :meth:`OnlineRecognizer.predict_remainder`: GMR over the future phase
   weighted by the filtered state propagated through the transitions, with the PHMM
   parameterised for the sentence (or, without one, the primitive's training sentence with
   the largest evidence) and the environment, over the rest of that PHMM's own duration;
   decoded from the current smoothed pose.

Sample rates: when the stream's sample period dt differs from the training one dt_0, the
per-sample transitions are taken to the power ``r = dt / dt_0`` (stay probabilities of a
continuous-time chain) and each sample's emission log-likelihood is weighted by ``r``
(evidence per second, not per sample), when ``rate_adapt`` is on. At the training rate
``r = 1`` and the recursion is the offline model's exactly.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import pandas as pd

from .data import DemonstrationFormatError
from .evaluation import path_length
from .invariants import decode

__all__ = ["DisagreementRule", "OnlineEstimate", "OnlineInvariantEncoder", "OnlineRecognizer",
           "PositionModel", "STREAM", "plot_recognition", "recognize_trajectory"]

STREAM = "online stream"  # the ``source`` named in errors about streamed samples


# Terms more than e^-600 below the largest are dropped: they change nothing in double
# precision, and exp of -708..-745 gives subnormal numbers, which the CPU computes 10-100x
# slower (a stream whose primitives' likelihoods are hundreds of nats apart took 0.56
# instead of 0.33 ms per update).
_FLOOR = -600.0


def _exp_floor(d):
    """exp(max(d, -600)): below, e^-600 (~1e-261) stands for anything smaller, -inf and
    nan included (never subnormal)."""
    return np.exp(np.fmax(d, _FLOOR))


def _logsumexp(a, axis):
    m = np.max(a, axis=axis, keepdims=True)
    finite = np.isfinite(m)
    m = np.where(finite, m, 0.0)
    out = np.squeeze(m, axis) + np.log(np.sum(_exp_floor(a - m), axis=axis))
    # all -inf (a state not reachable yet): -inf
    return np.where(np.squeeze(finite, axis), out, -np.inf)


def _logsumexp_finite(a):
    """logsumexp over the last axis where every row has a finite maximum."""
    m = a.max(-1)
    return m + np.log(_exp_floor(a - m[..., None]).sum(-1))


def _logaddexp(x, y):
    """np.logaddexp without subnormal intermediates (see ``_FLOOR``)."""
    m = np.maximum(x, y)
    with np.errstate(invalid="ignore"):  # -inf - -inf: nan, floored (m stays -inf)
        d = np.minimum(x, y) - m
    return m + np.log1p(_exp_floor(d))


# Causal invariants ---------------------------------------------------------------------------


class OnlineInvariantEncoder:
    """Causal invariant encoding of a position stream, one sample at a time.

    Parameters
    ----------
    features : {"heading", "curvature", "angular_rate"}
    window : float
        Seconds of past samples in the one-sided polynomial fit.
    polyorder : int
        Degree of the fit (2: position, velocity, acceleration).
    moving_speed : float
        m/s above which the tangent is defined (below it the previous one is held).
    ref_distance : float
        Travel (m) over which the reference heading is measured.
    max_samples : int
        At most this many past samples in the fit (bounds the work at high rates).

    ``update(t, x, y)`` returns ``(speed, feature)``; ``position`` is the smoothed current
    position, ``heading`` the current absolute heading, ``reference`` the reference heading
    (``None`` until established).
    """

    def __init__(self, features: str = "heading", window: float = 0.25, polyorder: int = 2,
                 moving_speed: float = 0.02, ref_distance: float = 0.03,
                 max_samples: int = 64):
        if features not in ("heading", "curvature", "angular_rate"):
            raise ValueError(f"unknown invariant feature {features!r}")
        if not window > 0 or polyorder < 1 or max_samples < 2:
            raise ValueError("window must be > 0, polyorder >= 1, max_samples >= 2")
        self.features = features
        self.window = float(window)
        self.polyorder = int(polyorder)
        self.moving_speed = float(moving_speed)
        self.ref_distance = float(ref_distance)
        self.max_samples = int(max_samples)
        self.reset()

    def reset(self):
        self._buf = deque(maxlen=self.max_samples)
        self.position = None
        self.start = None
        self.reference = None
        self.heading = None  # absolute heading of the held tangent
        self._psi = 0.0
        self._prev_pos = None
        self.speed = 0.0
        self.feature = 0.0

    def update(self, t: float, x: float, y: float):
        buf = self._buf
        buf.append((t, x, y))
        while len(buf) > 2 and buf[0][0] < t - self.window:
            buf.popleft()
        a = np.asarray(buf)
        n = a.shape[0]
        if n == 1:
            pos, vel = a[0, 1:], np.zeros(2)
        else:
            # A full-degree fit through a handful of samples amplifies noise at the end
            # point: at least three samples per coefficient beyond the line.
            deg = min(self.polyorder, max(1, (n - 1) // 3))
            u = (a[:, 0] - t) / self.window
            V = u[:, None] ** np.arange(deg + 1)
            coef = np.linalg.solve(V.T @ V, V.T @ a[:, 1:])
            pos, vel = coef[0], coef[1] / self.window
        if self.start is None:
            self.start = pos.copy()
        speed = float(np.hypot(vel[0], vel[1]))
        moving = speed > self.moving_speed
        dphi = 0.0
        if self.reference is None:
            # Until the reference direction is known the tangent is the reference (as
            # offline, where the tangent before moving is the reference): psi = 0.
            disp = pos - self.start
            if math.hypot(disp[0], disp[1]) >= self.ref_distance:
                self.reference = math.atan2(disp[1], disp[0])
                self.heading = math.atan2(vel[1], vel[0]) if moving else self.reference
                self._psi = math.remainder(self.heading - self.reference, 2 * math.pi)
        elif moving:
            dphi = math.remainder(math.atan2(vel[1], vel[0]) - self.heading, 2 * math.pi)
            self.heading += dphi
            self._psi += dphi
        if self.features == "heading":
            feat = self._psi if self.reference is not None else 0.0
        elif self.features == "curvature":
            step = 0.0 if self._prev_pos is None else float(np.hypot(*(pos - self._prev_pos)))
            feat = dphi / step if step > 0 else 0.0
        else:
            dt = t - buf[-2][0] if n > 1 else 0.0
            feat = dphi / dt if dt > 0 else 0.0
        self._prev_pos = pos
        self.position = pos
        self.speed, self.feature = speed, float(feat)
        return self.speed, self.feature


# Disagreement --------------------------------------------------------------------------------


@dataclass(frozen=True)
class DisagreementRule:
    """When the motion's evidence has turned against the named primitive.

    The flag is raised once the *tempered* posterior of the primitive the sentence names
    has stayed below ``threshold`` for at least ``hold`` seconds without interruption;
    with ``latch`` it then stays raised until :meth:`OnlineRecognizer.reset`.

    Tempered: the HMM treats successive samples as independent given the state, but
    smoothed features are correlated over a fraction of a second, so its posterior is
    overconfident (on the navigation data the true primitive's posterior fell below 1e-20
    on most demos before their paths parted from the others). The rule uses
    ``softmax(beta * log p(samples so far | primitive))`` with ``beta = dt_0 /
    correlation_time`` (dt_0 the training sample period): roughly one independent
    observation per ``correlation_time`` seconds, whatever the sample rate.

    In that log-likelihood the recognizer's position channel is weighted by
    ``position_weight`` (0.1): positions stay correlated over most of a motion, so counted
    like the features (weight 1) a motion slightly off its primitive's mean path raised
    false alarms on 14 % of matching pairs (navigation, held-out demos).
    """

    threshold: float = 0.005
    hold: float = 0.1
    correlation_time: float = 0.4
    latch: bool = True
    position_weight: float = 0.1

    def __post_init__(self):
        if not 0 < self.threshold < 1:
            raise ValueError(f"threshold must be in (0, 1), got {self.threshold}")
        if self.hold < 0:
            raise ValueError(f"hold must be >= 0 seconds, got {self.hold}")
        if not self.correlation_time > 0:
            raise ValueError(f"correlation_time must be > 0 s, got {self.correlation_time}")
        if not (math.isfinite(self.position_weight) and self.position_weight >= 0):
            raise ValueError(f"position_weight must be >= 0, got {self.position_weight}")

    def tempered(self, log_likelihood, dt0: float) -> np.ndarray:
        """Tempered posteriors (..., P) from log-likelihoods (..., P) of the primitives."""
        z = np.asarray(log_likelihood, dtype=np.float64) * (dt0 / self.correlation_time)
        z = _exp_floor(z - z.max(-1, keepdims=True))
        return z / z.sum(-1, keepdims=True)

    def first_alarm(self, t, probability) -> float | None:
        """Time at which the rule first fires over a recorded series of the named
        primitive's tempered posterior (``t`` and ``probability`` of shape (T,); see
        :meth:`tempered`), or ``None``. The same rule as the streaming flag, for
        evaluating many sentences on one run."""
        t = np.asarray(t, dtype=np.float64)
        below = np.asarray(probability, dtype=np.float64) < self.threshold
        since = None
        for tk, b in zip(t, below, strict=True):
            if b:
                since = tk if since is None else since
                if tk - since >= self.hold:
                    return float(tk)
            else:
                since = None
        return None


# Where the motion is ------------------------------------------------------------------------


def _mean_path_length(system, primitives) -> float:
    """Mean planar path length of the demos stored with ``system`` (the scale of the
    position channels' spreads)."""
    return max(float(np.mean([path_length(np.asarray(xy)[:, :2]) for p in primitives
                              for _, xy in system.demos[p]])), 1e-9)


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
    it. Planar: the first two coordinates.

    ``log_prob(tau (J,), dx, dy)`` gives the log-density (P, J) for phases ``min(tau, 1)``
    on a grid of ``n_grid`` phases (nearest grid point for the covariance, linear
    interpolation for the mean). ``start_log_prob(x, y)`` (P,) is the density of where the
    motion starts, in absolute coordinates (the demos' start mean and covariance plus the
    floor), taken once, at the first sample: nothing in navigation (every demo starts at
    the origin), much on LASA (each shape starts in its own region).
    """

    def __init__(self, mean, cov, start_mean=None, start_cov=None):
        mean = np.asarray(mean, dtype=np.float64)  # (P, G, 2)
        cov = np.asarray(cov, dtype=np.float64)  # (P, G, 2, 2)
        if mean.ndim != 3 or mean.shape[-1] != 2 or cov.shape != mean.shape + (2,):
            raise ValueError(f"expected mean (P, G, 2) and cov (P, G, 2, 2), got "
                             f"{mean.shape} and {cov.shape}")
        det = cov[..., 0, 0] * cov[..., 1, 1] - cov[..., 0, 1] * cov[..., 1, 0]
        if not (np.isfinite(mean).all() and np.isfinite(cov).all() and (det > 0).all()):
            raise ValueError("position model: non-finite mean or singular covariance")
        self.mean = mean
        self.cov = cov
        self.start_mean = self.start_cov = None
        if start_mean is not None:
            sm = np.asarray(start_mean, dtype=np.float64)
            sc = np.asarray(start_cov, dtype=np.float64)
            if sm.shape != (mean.shape[0], 2) or sc.shape != (mean.shape[0], 2, 2) or not (
                    np.isfinite(sm).all() and np.isfinite(sc).all() and
                    (np.linalg.det(sc) > 0).all()):
                raise ValueError("position model: bad start mean or covariance")
            self.start_mean, self.start_cov = sm, sc
        self._G = mean.shape[1]
        # Grid-major tables, one row gather each per hypothesis and sample: (G, 4, P) the
        # mean at g and its increment to g + 1 (linear interpolation), and (G, 4, P) the
        # precision entries and log-normaliser at g (nearest grid point).
        m = mean.transpose(1, 0, 2)  # (G, P, 2)
        dm = np.concatenate([np.diff(m, axis=0), np.zeros_like(m[:1])], 0)
        self._lin = np.ascontiguousarray(np.stack([m[..., 0], dm[..., 0], m[..., 1],
                                                   dm[..., 1]], 1))
        self._near = np.ascontiguousarray(np.stack([
            cov[..., 1, 1] / det, -2 * cov[..., 0, 1] / det, cov[..., 0, 0] / det,
            -0.5 * np.log(det) - math.log(2 * math.pi)], 1).transpose(2, 1, 0))

    @classmethod
    def from_system(cls, system, primitives, env, floor: float = 0.005, n_grid: int = 101,
                    ridge: float = 1.0):
        """From the demonstrations stored with ``system`` (``system.demos``), or ``None``
        when some primitive has none."""
        names = tuple(system.library.env_names)
        q = np.array([float(env[e]) for e in names], dtype=np.float64)
        grid = np.linspace(0.0, 1.0, n_grid)
        if not all(system.demos.get(p) for p in primitives):
            return None
        # One floor for every primitive: a floor that grew with each primitive's own path
        # length would favour the short ones wherever all primitives agree (the start).
        var_floor = (floor * _mean_path_length(system, primitives)) ** 2
        means, covs, starts = [], [], []
        for p in primitives:
            paths = system.demos[p]
            E = np.stack([np.asarray(e, dtype=np.float64).reshape(-1) for e, _ in paths])
            Y = np.stack([cls._on_grid(np.asarray(xy, dtype=np.float64)[:, :2], grid)
                          for _, xy in paths])  # (n, G, 2)
            n = len(paths)
            # Standardised environment, centred on the query: the intercept is the
            # prediction. Ridge on the slopes (none on the intercept).
            scale = E.std(0)
            scale = np.where(scale > 1e-12, scale, 1.0)
            X = np.column_stack([np.ones(n), (E - q) / scale]) if E.shape[1] else np.ones((n, 1))
            reg = np.diag([0.0] + [ridge] * (X.shape[1] - 1))
            coef = np.linalg.solve(X.T @ X + reg, X.T @ Y.reshape(n, -1))  # (k, G*2)
            res = (Y.reshape(n, -1) - X @ coef).reshape(n, len(grid), 2)
            dof = max(n - np.linalg.matrix_rank(X), 1)
            cov = np.einsum("ngi,ngj->gij", res, res) / dof
            cov = cov + var_floor * np.eye(2)
            means.append(coef[0].reshape(len(grid), 2))
            covs.append(cov)
            # Where this primitive's demos start (absolute: the frame the environment is
            # described in); a single demo gets the floor.
            x0 = np.stack([np.asarray(xy, dtype=np.float64)[0, :2] for _, xy in paths])
            starts.append((x0.mean(0), np.cov(x0.T, bias=True).reshape(2, 2) +
                           var_floor * np.eye(2)))
        return cls(np.stack(means), np.stack(covs), np.stack([m for m, _ in starts]),
                   np.stack([c for _, c in starts]))

    @staticmethod
    def _on_grid(xy, grid):
        """A path's displacement from its start at phases ``grid`` (its index over its
        length: the stored paths are thinned uniformly in time)."""
        if len(xy) == 1:
            return np.zeros((len(grid), 2))
        u = np.linspace(0.0, 1.0, len(xy))
        d = xy - xy[0]
        return np.column_stack([np.interp(grid, u, d[:, 0]), np.interp(grid, u, d[:, 1])])

    def start_log_prob(self, x, y):
        """log N((x, y); start mean_p, start cov_p), shape (P,) (0 without a start model)."""
        if self.start_mean is None:
            return np.zeros(self.mean.shape[0])
        r = np.array([x, y]) - self.start_mean
        sol = np.linalg.solve(self.start_cov, r[..., None])[..., 0]
        return -0.5 * (r * sol).sum(-1) - 0.5 * np.log(np.linalg.det(self.start_cov)) - \
            math.log(2 * math.pi)

    def log_prob(self, tau, dx, dy):
        """log N((dx, dy); a_p(tau_j), S_p(tau_j)), shape (P, J)."""
        u = np.minimum(np.asarray(tau, dtype=np.float64), 1.0) * (self._G - 1)
        lo = u.astype(np.int64)  # u >= 0
        w = (u - lo)[:, None]
        lin = self._lin[lo]  # (J, 4, P)
        near = self._near[np.rint(u).astype(np.int64)]
        a = dx - (lin[:, 0] + w * lin[:, 1])  # (J, P)
        b = dy - (lin[:, 2] + w * lin[:, 3])
        q = near[:, 0] * a * a + near[:, 1] * a * b + near[:, 2] * b * b
        return (near[:, 3] - 0.5 * q).T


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
        self.disp = np.asarray(disp, dtype=np.float64)  # (D, L, 2), padded with the end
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
        # Flat tables: one 1-d gather per coordinate and sample.
        self._x = np.ascontiguousarray(self.disp[..., 0]).ravel()
        self._y = np.ascontiguousarray(self.disp[..., 1]).ravel()
        self._base = np.arange(len(self.owner)) * self._L
        self._top = n - 1.0
        self._c = -math.log(2 * math.pi * self.sigma2)
        self._h = -0.5 / self.sigma2
        self.reset()

    def reset(self):
        self.acc = np.zeros(len(self.owner))

    @classmethod
    def from_system(cls, system, primitives, env, sigma: float = 0.02,
                    bandwidth: float = 0.5):
        """From the demos and their durations stored with ``system``, or ``None`` without."""
        names = tuple(system.library.env_names)
        q = np.array([float(env[e]) for e in names], dtype=np.float64)
        disp, owner, envs, durs = [], [], [], []
        for i, p in enumerate(primitives):
            paths = system.demos.get(p) or []
            d = (system.demo_stats.get(p) or {}).get("durations")
            if not paths or d is None or len(d) != len(paths):
                return None
            for (e, xy), T in zip(paths, d, strict=True):
                xy = np.asarray(xy, dtype=np.float64)[:, :2]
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
                   sigma * _mean_path_length(system, primitives), len(primitives))

    def update(self, t, dx, dy, weight=None):
        """Take the displacement (dx, dy) at time ``t`` since the start."""
        u = np.minimum(t * self._inv_step, self._top)
        lo = np.minimum(u.astype(np.int64), self._L - 2)
        f = u - lo
        i = self._base + lo
        x0, y0 = self._x.take(i), self._y.take(i)
        ex = dx - (x0 + f * (self._x.take(i + 1) - x0))
        ey = dy - (y0 + f * (self._y.take(i + 1) - y0))
        ll = self._h * (ex * ex + ey * ey) + self._c
        if weight is not None:
            ll = ll * weight[self.owner]
        self.acc += ll

    def log_prob(self, weight: float = 1.0):
        """log sum_d w_d exp(weight * acc_d) per primitive, (P,)."""
        z = self.log_w + weight * self.acc
        m = np.maximum.reduceat(z, self._starts)
        return m + np.log(np.add.reduceat(_exp_floor(z - m[self.owner]), self._starts))


# The recognizer ------------------------------------------------------------------------------


@dataclass(frozen=True)
class OnlineEstimate:
    """What :meth:`OnlineRecognizer.update` returns after each sample.

    Attributes
    ----------
    t : float
        Time of the sample.
    probabilities : dict primitive -> posterior probability given the motion so far
    best : str
        The most probable primitive.
    phase : float
        Its phase in [0, 1] (the filter's estimate).
    elapsed : float
        Time since the start over the best primitive's expected duration (may exceed 1).
    duration : float
        The best primitive's estimated total duration (s) given the motion so far.
    disagreement : bool
        The :class:`DisagreementRule` fired (always ``False`` without a sentence).
    named : str or None
        The primitive the sentence names.
    log_likelihood : dict primitive -> log p(samples so far | primitive) (prefix)
    log_likelihood_ended : dict primitive -> log-likelihood if the motion ended here
    named_probability : float or None
        The named primitive's tempered posterior, what the rule thresholds.
    rule_log_likelihood : dict primitive -> the log-likelihood the rule tempers (the
        position evidence weighted by the rule's ``position_weight``)
    """

    t: float
    probabilities: dict
    best: str
    phase: float
    elapsed: float
    duration: float
    disagreement: bool
    named: str | None
    log_likelihood: dict
    log_likelihood_ended: dict
    named_probability: float | None = None
    rule_log_likelihood: dict | None = None


class OnlineRecognizer:
    """Sample-by-sample recognition over all primitives of a trained system.

    Parameters
    ----------
    system : MotionLanguageSystem
    env : mapping, optional
        The current environment features (as for ``generate``); used for the remainder.
    sentence : str, optional
        The spoken command; enables the disagreement flag against the primitive it names.
    rule : DisagreementRule, optional
    durations : int or sequence of float
        Number of log-spaced duration hypotheses (phase time axis; 64), or the hypotheses
        themselves in seconds (one value: the duration is known).
    duration_margin : float
        The grid spans the training durations divided / multiplied by this.
    duration_bandwidth : float
        Kernel width (in log duration) of each primitive's duration prior.
    encoder : OnlineInvariantEncoder, optional
        Default: the system's features with its reference distance.
    rate_adapt : bool
        Adapt transitions and evidence to a stream period that differs from the training one.
    reference : {"measured", "start"}
        Relative heading from the measured reference direction (as offline) or from each
        primitive's mean start heading (a known task frame; measured no better here).
    feature_noise : float or sequence of F floats
        Standard deviation of the causal features' estimation error added to every state's
        feature variances: a fraction of the typical state spread (float) or absolute
        values. 0 keeps the offline model exactly.
    jacobian : bool
        Include the per-sample 1 / T_j of the phase coordinate (off: measured better).
    duration_aware : bool
        Move each state's speed mean with the duration hypothesis (phase axis only).
    position : bool
        Add the position channel (:class:`PositionModel`): where the motion is, from the
        demonstrations stored in the model file, as one more emission conditioned on the
        primitive and the duration hypothesis (phase axis only; off, or without stored
        demonstrations, the recursion is the tHMMs' alone).
    position_floor : float
        Standard deviation floor of the position channel, as a fraction of the demos'
        mean path length (one value for all primitives).
    position_weight : float
        Weight of each sample's position evidence relative to its tHMM evidence in the
        posterior (> 0; the disagreement rule has its own, ``DisagreementRule.
        position_weight``).
    paths : bool
        With ``position``, also weigh the motion against every stored demonstration at the
        same time since the start (:class:`DemoPaths`; needs the demos' durations, which
        model files written before them lack).
    paths_sigma : float
        Its standard deviation, as a fraction of the demos' mean path length.
    template : bool
        With ``position``, the phase template of :class:`PositionModel` (off: only where
        the motion starts, and the demo paths).
    model : {"thmm", "phmm"}
        The states each primitive is filtered with: the tHMM's lambda_bar (f = 0, the
        offline recognition of :mod:`phmm_pyro.describe`; the default) or its PHMM
        parameterised for the environment and the primitive's name without modifiers
        (``lib.theta(primitive, env)``: a wider box, a wider detour; measured no better).
        Never the spoken sentence: the recognition does not assume what it checks.

    Notes
    -----
    Work per sample is O(P J N K D^2) array arithmetic plus the encoder's fit over at most
    ``max_samples`` past samples; memory is constant. Nothing is skipped on any sample.
    """

    def __init__(self, system, env: Mapping[str, float] | None = None,
                 sentence: str | None = None, rule: DisagreementRule | None = None,
                 durations=64, duration_margin: float = 1.5,
                 duration_bandwidth: float = 0.1, encoder: OnlineInvariantEncoder | None = None,
                 rate_adapt: bool = True, reference: str = "measured",
                 feature_noise=0.25, jacobian: bool = False, duration_aware: bool = True,
                 position: bool = True, position_floor: float = 0.005,
                 position_weight: float = 1.0, model: str = "thmm", paths: bool = True,
                 paths_sigma: float = 0.02, template: bool = True):
        lib = system.library
        self.system = system
        self.library = lib
        self.env = dict(env or {})
        self.sentence = sentence
        self.rule = rule or DisagreementRule()
        self.rate_adapt = bool(rate_adapt)
        self.primitives = tuple(lib.primitives)
        # Validates env (missing / unknown / non-finite) the way generate does.
        lib.theta(self.primitives[0] if sentence is None else sentence, self.env)
        self.named = self._named_index = None
        if sentence is not None:
            self.named = system.language_model.recognize(sentence).best
            if self.named not in self.primitives:
                raise ValueError(f"the sentence names {self.named!r}, which has no model")
            self._named_index = self.primitives.index(self.named)
        thmms = [lib.phmms[p].thmm for p in self.primitives]
        self.time_axis = thmms[0].time_axis
        if any(m.time_axis != self.time_axis for m in thmms):
            raise ValueError("all primitives must share one time axis")
        self.end_state = thmms[0].end_state
        shapes = {tuple(m.params_.means.shape) for m in thmms}
        if len(shapes) != 1:
            raise ValueError(f"all primitives' tHMMs must have one shape, got {shapes}")
        self.duration_aware = bool(duration_aware) and self.time_axis == "phase"
        if model not in ("phmm", "thmm"):
            raise ValueError(f"model must be 'phmm' or 'thmm', got {model!r}")
        self.model = model
        if model == "phmm":
            self._params = [lib.phmms[p].parameters(lib.theta(p, self.env)[0]).params.index(0)
                            for p in self.primitives]
        else:
            self._params = [m.params_ for m in thmms]
        self._set_durations(thmms, durations, duration_margin, duration_bandwidth)
        self._set_model(thmms, feature_noise)
        if not jacobian:
            self._jac = np.zeros_like(self._jac)
        self.jacobian = bool(jacobian)
        base = lib.encoder
        self.encoder = encoder or OnlineInvariantEncoder(
            features=base.features, ref_distance=self._ref_distance(base),
            moving_speed=self._moving_speed(thmms))
        if self.encoder.features != base.features:
            raise ValueError(f"the encoder gives {self.encoder.features!r}, the models were "
                             f"trained on {base.features!r}")
        if reference not in ("measured", "start"):
            raise ValueError(f"reference must be 'measured' or 'start', got {reference!r}")
        self.reference = reference
        self._phi0 = None
        if reference == "start" and base.features == "heading":
            self._phi0 = np.array([lib.starts[p][2] for p in self.primitives])
        if not (math.isfinite(position_weight) and position_weight > 0):
            raise ValueError(f"position_weight must be > 0, got {position_weight}")
        self.position_weight = float(position_weight)
        self.position_model = None
        if position and self.time_axis == "phase":
            self.position_model = PositionModel.from_system(
                system, self.primitives, self.env, floor=position_floor)
        self.position = self.position_model is not None
        self.template = bool(template)
        self.paths_model = DemoPaths.from_system(system, self.primitives, self.env,
                                                 sigma=paths_sigma) \
            if paths and self.position_model is not None else None
        self._remainder_models = {}
        self.reset()

    # Set-up -------------------------------------------------------------------------------
    def _set_model(self, thmms, feature_noise):
        pars = self._params
        mu = np.stack([m.means.detach().cpu().numpy() for m in pars])  # P,N,K,D
        cov = np.stack([m.covs.detach().cpu().numpy() for m in pars])
        # The causal features are the offline ones plus estimation error: marginalising it
        # adds its variance to every state's feature covariance (a state whose offline
        # feature is exactly constant, e.g. the heading before moving, otherwise makes
        # single samples swing the posterior by hundreds of nats).
        F = cov.shape[-1] - 1
        if np.ndim(feature_noise) == 0:
            typical = np.sqrt(np.diagonal(cov, axis1=-2, axis2=-1)[..., 1:].reshape(-1, F)
                              .mean(0))
            noise = float(feature_noise) * typical
        else:
            noise = np.asarray(feature_noise, dtype=np.float64).ravel()
            if noise.shape != (F,):
                raise ValueError(f"feature_noise: expected {F} values, got {noise.shape}")
        if not (np.isfinite(noise).all() and (noise >= 0).all()):
            raise ValueError(f"feature_noise must be finite and >= 0, got {feature_noise}")
        self.feature_noise_ = noise
        cov = cov.copy()
        if self.duration_aware:
            cov = self._duration_aware_speed(mu, cov)
        cov[..., range(1, F + 1), range(1, F + 1)] += noise**2
        w = np.stack([m.weights.detach().cpu().numpy() for m in pars])
        trans = np.stack([m.trans.detach().cpu().numpy() for m in pars])
        P, N, K, D = mu.shape
        prec = np.linalg.inv(cov)
        _, logdet = np.linalg.slogdet(cov)
        self._mu_t, self._mu_f = mu[..., 0], mu[..., 1:]
        self._p_tt = prec[..., 0, 0]
        self._p_tf = prec[..., 0, 1:]
        self._p_ff = prec[..., 1:, 1:]
        self._const = np.log(w) - 0.5 * (logdet + D * math.log(2 * math.pi))
        # log N = -0.5 p_tt tau^2 + (p_tt mu_t - s1) tau + (const - 0.5 p_tt mu_t^2 + mu_t s1
        # - 0.5 s2), with s1 = p_tf . (f - mu_f), s2 = (f - mu_f)' P_ff (f - mu_f).
        self._qa = -0.5 * self._p_tt
        self._p_tt_mu = self._p_tt * self._mu_t
        self._c0 = self._const - 0.5 * self._p_tt * self._mu_t**2
        stay = np.diagonal(trans, axis1=-2, axis2=-1).copy()  # (P, N)
        self._log_stay0 = np.log(stay)
        self._dt0 = np.array([m.dt_ for m in thmms])
        self._stay = stay
        self._N, self._K = N, K
        self._expected = np.array([m.expected_duration(par)
                                   for m, par in zip(thmms, pars, strict=True)])
        if self.duration_aware:
            self._set_polynomial()
        self._r = None
        self._set_rate(1.0, force=True)

    def _set_polynomial(self):
        """Duration-aware emissions as a polynomial in the sample: ``log N = C @ basis``
        with ``basis = (1, t, t^2, v, v^2, f, f^2, t v, t f, v f)`` (t the time since the
        start, v the speed, f the feature) and C (10, P * J * N * K) from the states'
        precisions and means: under hypothesis j, tau = t / T_j and the speed mean is
        mu_v + shift_j. Sets ``_poly`` and ``_poly_shape`` (P, J, N, K)."""
        P, N, K = self._mu_t.shape
        J = len(self.durations_)
        two = self._mu_f.shape[-1] > 1
        i = self._inv_d[None, :, None, None]  # (1, J, 1, 1)
        e = (slice(None), None)  # (P, 1, N, K): the same for every hypothesis
        ptt, mt = self._p_tt[e], self._mu_t[e]
        ptv, pvv = self._p_tf[..., 0][e], self._p_ff[..., 0, 0][e]
        mv = self._mu_f[..., 0][e] + self._vshift  # (P, J, N, K)
        if two:
            ptf, pvf, pff = self._p_tf[..., 1][e], self._p_ff[..., 0, 1][e], \
                self._p_ff[..., 1, 1][e]
            mf = self._mu_f[..., 1][e]
        else:
            ptf = pvf = pff = mf = np.zeros_like(ptt)
        # q = ptt dtau^2 + 2 ptv dtau dv + 2 ptf dtau df + pvv dv^2 + 2 pvf dv df + pff df^2
        # with dtau = i t - mt, dv = v - mv, df = f - mf, expanded in the basis.
        c1 = (ptt * mt**2 + 2 * ptv * mt * mv + 2 * ptf * mt * mf + pvv * mv**2 +
              2 * pvf * mv * mf + pff * mf**2)
        ct = -2 * i * (ptt * mt + ptv * mv + ptf * mf)
        ctt = ptt * i**2
        cv = -2 * (ptv * mt + pvv * mv + pvf * mf)
        cvv = pvv
        cf = -2 * (ptf * mt + pvf * mv + pff * mf)
        cff = pff
        ctv = 2 * ptv * i
        ctf = 2 * ptf * i
        cvf = 2 * pvf
        shape = (P, J, N, K)
        q = [np.broadcast_to(c, shape) for c in (c1, ct, ctt, cv, cvv, cf, cff, ctv, ctf, cvf)]
        poly = -0.5 * np.stack(q).reshape(10, -1)
        poly[0] += np.broadcast_to(self._const[:, None], shape).ravel()
        self._poly = np.ascontiguousarray(poly)
        self._poly_shape = shape

    def _duration_aware_speed(self, mu, cov):
        """A duration-aware state: the speed mean of each state as a function of T.

        With a phase axis a state's speed averages demos of every duration (fast and slow
        adverbs), although within one motion the speed scales like 1 / T. The PHMM's
        per-demo adaptations (its samples of f) give each training demo's state speed
        means; a regression on 1 / T_d per state, ``mu_v(T) = mu_v + b (1 / T - mean)``,
        moves the speed mean with each duration hypothesis, and the variance it explains,
        ``b^2 Var[1 / T_d]``, leaves the state's speed variance (floored at 10 % of it).
        Sets ``_vshift`` (P, J, N, K); returns the adjusted covariances.
        """
        P, N, K, D = mu.shape
        self._vshift = np.zeros((P, len(self.durations_), N, K))
        cov = cov.copy()
        for i, prim in enumerate(self.primitives):
            phmm = self.library.phmms[prim]
            f = getattr(phmm, "f_", None)
            if f is None or "means" not in getattr(phmm.layout, "adapt", ("means",)):
                continue
            import torch

            # Each demo's adapted state means, in whatever parametrisation f is expressed
            # (the layout's decode is the inverse of its encode, offset included).
            bar = phmm.thmm.params_
            f = torch.as_tensor(f, device=phmm.f_offset_.device) + phmm.f_offset_
            _, means, _ = phmm.layout.decode(f, bar)
            v = means[..., 1].detach().cpu().numpy()  # (n_demos, N, K)
            x = 1.0 / np.asarray(phmm.thmm.durations_, dtype=np.float64)
            if v.shape[0] != x.shape[0] or v.shape[0] < 3 or np.var(x) <= 0:
                continue
            xc = x - x.mean()
            b = np.tensordot(xc, v - v.mean(0), axes=(0, 0)) / (xc @ xc)  # (N, K)
            explained = b**2 * np.var(x)
            cvv = cov[i, :, :, 1, 1]
            new = np.maximum(cvv - explained, 0.1 * cvv)
            trial = cov[i].copy()
            trial[:, :, 1, 1] = new
            if (np.linalg.eigvalsh(trial)[..., 0] > 0).all():
                cov[i] = trial
            # The regression is centred where the states' speeds belong: lambda_bar's at
            # the mean 1 / T of the demos, a parameterised model's at its own duration.
            centre = x.mean() if self.model == "thmm" else \
                1.0 / phmm.thmm.expected_duration(self._params[i])
            self._vshift[i] = b[None] * (1.0 / self.durations_ - centre)[:, None, None]
        return cov

    def _set_rate(self, r, force=False):
        """Per-sample log stay / advance for the period ratio ``r`` (P,) or scalar."""
        r = np.broadcast_to(np.asarray(r, dtype=np.float64), (len(self.primitives),))
        if not force and self._r is not None and np.array_equal(r, self._r):
            return
        self._r = r.copy()
        log_stay = self._log_stay0 * r[:, None]
        log_move = np.log(-np.expm1(log_stay))
        self._log_stay = log_stay.copy()
        if not self.end_state:
            self._log_stay[:, -1] = 0.0
        # The last state's exit is not an advance: it only enters the "ended" likelihood.
        self._log_exit = log_move[:, -1].copy()
        self._log_move = log_move[:, :-1][:, None, :]  # (P, 1, N-1)
        self._log_stay_b = self._log_stay[:, None, :]

    def _set_durations(self, thmms, durations, margin, bandwidth):
        if self.time_axis == "absolute":
            self.durations_ = np.array([np.nan])
            self._log_dprior = np.zeros((len(thmms), 1))
            self._inv_d = np.array([1.0])
            self._jac = np.zeros(1)
            self._bandwidth = float(bandwidth)
            return
        train = [np.asarray(m.durations_, dtype=np.float64) for m in thmms]
        if np.ndim(durations) == 0:
            J = int(durations)
            if J < 1:
                raise ValueError(f"durations must be >= 1 hypotheses, got {J}")
            lo = min(d.min() for d in train) / margin
            hi = max(d.max() for d in train) * margin
            grid = np.exp(np.linspace(np.log(lo), np.log(hi), J)) if J > 1 else \
                np.array([np.exp(np.mean(np.log(np.concatenate(train))))])
        else:
            grid = np.asarray(durations, dtype=np.float64).ravel()
            if grid.size == 0 or not (np.isfinite(grid).all() and (grid > 0).all()):
                raise ValueError(f"duration hypotheses must be positive and finite, got {grid}")
        lg = np.log(grid)
        prior = []
        for d in train:
            k = np.exp(-0.5 * ((lg[:, None] - np.log(d)[None, :]) / bandwidth) ** 2).sum(1)
            k = k / k.sum() if k.sum() > 0 else np.full(len(grid), 1.0 / len(grid))
            # A floor keeps durations never seen in training possible.
            k = 0.99 * k + 0.01 / len(grid)
            prior.append(np.log(k))
        self.durations_ = grid
        self._bandwidth = float(bandwidth)
        self._log_dprior = np.array(prior)  # (P, J)
        self._inv_d = 1.0 / grid
        self._jac = -lg

    def _ref_distance(self, base):
        # Offline: min(ref_distance, 10 % of the path length); online the length is not
        # known yet, so 10 % of the shortest primitive's mean path length stands in for it.
        lengths = []
        for p in self.primitives:
            thmm = self.library.phmms[p].thmm
            t, mean, _ = thmm.generate()
            xy = decode(t, mean[:, 0], mean[:, 1], base.features, self.library.starts[p])
            lengths.append(float(np.linalg.norm(np.diff(xy, axis=0), axis=1).sum()))
        return float(min(base.ref_distance, 0.1 * min(lengths)))

    def _moving_speed(self, thmms):
        # 20 % (the offline moving fraction) of the slowest primitive's peak state speed.
        peaks = [float(m.params_.means[..., 1].max()) for m in thmms]
        return max(self.library.encoder.moving_fraction * min(peaks), 1e-6)

    # Streaming ----------------------------------------------------------------------------
    def reset(self):
        """Forget the motion: the next sample starts a new one."""
        self.encoder.reset()
        self._alpha = None
        self._t0 = self._t_prev = None
        self._x0 = None
        self._pos = None
        if getattr(self, "paths_model", None) is not None:
            self.paths_model.reset()
        self._dt_last = -1.0
        self._weight = None
        self._n = 0
        self._below_since = None
        self._flag = False
        self._last = None
        self._set_rate(1.0, force=True)

    def _check_sample(self, t, x, y, z):
        vals = {"t": t, "x": x, "y": y} if z is None else {"t": t, "x": x, "y": y, "z": z}
        for k, v in vals.items():
            try:
                f = float(v)
            except (TypeError, ValueError):
                raise DemonstrationFormatError(
                    "bad_value", f"sample {self._n}: {k} is not a number ({v!r})",
                    source=STREAM) from None
            if not math.isfinite(f):
                raise DemonstrationFormatError(
                    "bad_value", f"sample {self._n}: {k} is {f!r}, expected a finite number",
                    source=STREAM)
        t = float(t)
        if self._t_prev is not None and not t > self._t_prev:
            raise DemonstrationFormatError(
                "time_not_increasing", f"sample {self._n}: t={t!r} does not increase "
                f"(previous t={self._t_prev!r})", source=STREAM)
        return t, float(x), float(y)

    def update(self, t, x, y, z=None) -> OnlineEstimate:
        """Take one sample (seconds, metres) and return the current estimate.

        ``z`` is validated and otherwise unused: the invariants are planar.
        Raises :class:`~phmm_pyro.data.DemonstrationFormatError` (``bad_value``,
        ``time_not_increasing``) for a bad sample, which is then not taken.
        """
        t, x, y = self._check_sample(t, x, y, z)
        speed, feat = self.encoder.update(t, x, y)
        if self._phi0 is not None:
            # Relative heading from each primitive's known start heading (reference="start").
            h = self.encoder.heading
            feat = (np.zeros(len(self.primitives)) if h is None else h - self._phi0)[
                :, None, None]
        weight = None
        if self._t0 is None:
            self._t0 = t
            self._x0 = (x, y)
        elif self.rate_adapt:
            dt = t - self._t_prev
            if abs(dt - self._dt_last) > 1e-9 * dt:  # a new sample period: new transitions
                self._set_rate(dt / self._dt0)
                self._dt_last = dt
                self._weight = self._r[:, None, None]
            weight = self._weight
        trel = t - self._t0
        tau = trel * self._inv_d  # (J,)
        # Emission log-densities for every primitive, hypothesis and state, (P, J, N).
        # Per (p, n, k) the log-density is a quadratic in tau whose coefficients depend on
        # the features only, so all J hypotheses are one matrix product.
        if self.duration_aware:
            # The speed mean moves with each hypothesis: the log-density of every (p, j, n,
            # k) is a quadratic polynomial in (t, speed, feature), one matrix product.
            f = feat if self._mu_f.shape[-1] > 1 else 0.0
            basis = np.array([1.0, trel, trel * trel, speed, speed * speed, f, f * f,
                              trel * speed, trel * f, speed * f])
            lb = (basis @ self._poly).reshape(self._poly_shape)
        else:
            df0 = speed - self._mu_f[..., 0]
            if self._mu_f.shape[-1] > 1:
                df1 = feat - self._mu_f[..., 1]
                s1 = self._p_tf[..., 0] * df0 + self._p_tf[..., 1] * df1
                s2 = (self._p_ff[..., 0, 0] * df0 * df0 + 2 * self._p_ff[..., 0, 1] * df0 *
                      df1 + self._p_ff[..., 1, 1] * df1 * df1)
            else:
                s1 = self._p_tf[..., 0] * df0
                s2 = self._p_ff[..., 0, 0] * df0 * df0
            coef = np.stack([self._qa, self._p_tt_mu - s1,
                             self._c0 + self._mu_t * s1 - 0.5 * s2]).reshape(3, -1)
            basis = np.stack([tau * tau, tau, np.ones_like(tau)], 1)  # (J, 3)
            lb = (basis @ coef).reshape(len(tau), *s1.shape).transpose(1, 0, 2, 3)
        lb = lb[..., 0] if self._K == 1 else _logsumexp(lb, -1)
        if self.jacobian:
            lb = lb + self._jac[None, :, None]
        if self.position_model is not None:
            # Where the motion is: one more emission, given the primitive and the duration
            # hypothesis. Every state of a hypothesis gets the same term, so it is kept
            # apart, (P, J), and weighted when the estimate is formed: the recognition and
            # the disagreement rule weigh it differently.
            pl = self.position_model.log_prob(tau, x - self._x0[0], y - self._x0[1]) \
                if self.template else np.zeros((len(self.primitives), len(tau)))
            if weight is not None:
                pl = pl * weight[..., 0]
            if self.paths_model is not None:
                self.paths_model.update(trel, x - self._x0[0], y - self._x0[1],
                                        None if weight is None else weight[:, 0, 0])
            if self._pos is None:  # the first sample: where the motion starts, too
                pl = pl + self.position_model.start_log_prob(x, y)[:, None]
            self._pos = pl if self._pos is None else self._pos + pl
        if weight is not None:
            lb = lb * weight
        if self._alpha is None:
            alpha = np.full_like(lb, -np.inf)
            alpha[..., 0] = lb[..., 0]
        else:
            a = self._alpha
            alpha = a + self._log_stay_b
            alpha[..., 1:] = _logaddexp(alpha[..., 1:], a[..., :-1] + self._log_move)
            alpha += lb
        self._alpha = alpha
        self._t_prev = t
        self._n += 1
        self._last = self._estimate(t, trel)
        return self._last

    def _position(self, weight):
        """The weighted position evidence per (primitive, hypothesis), (P, J) or 0."""
        return 0.0 if self._pos is None else weight * self._pos

    def _estimate(self, t, trel):
        alpha = self._alpha
        L = _logsumexp_finite(alpha)  # (P, J); the first state is always reachable
        base = self._log_dprior + L
        pos = self._position(self.position_weight)
        joint = base + pos
        # One log-sum-exp over the hypotheses for the posterior, the rule and the ended
        # likelihood at once (small arrays: the calls, not the arithmetic, cost).
        rows = [joint]
        separate_rule = self._pos is not None and \
            self.rule.position_weight != self.position_weight
        if separate_rule:
            rows.append(base + self._position(self.rule.position_weight))
        ended_ok = self._n >= self._N  # the last state needs N samples
        if ended_ok:
            ended = alpha[..., -1] + (self._log_exit[:, None] if self.end_state else 0.0)
            rows.append(self._log_dprior + ended + pos)
        out = _logsumexp(np.stack(rows), -1) if ended_ok else _logsumexp_finite(np.stack(rows))
        M_hyp = out[0]  # over the hypotheses only: what normalises their posterior
        if self.paths_model is not None:
            pr = self.paths_model.log_prob(self.position_weight)
            out = out + pr
            if separate_rule:
                out[1] += self.paths_model.log_prob(self.rule.position_weight) - pr
        M = out[0]  # (P,)
        M_rule = out[1] if separate_rule else M
        # the last state cannot be reached in fewer than N samples
        Me = out[-1] if ended_ok else np.full(len(self.primitives), -np.inf)
        post = _exp_floor(M - M.max())
        post /= post.sum()
        b = int(np.argmax(post))
        wj = _exp_floor(joint[b] - M_hyp[b])  # posterior over duration hypotheses
        if self.time_axis == "phase":
            duration = float(wj @ self.durations_)
            phase = min(float(wj @ np.minimum(trel * self._inv_d, 1.0)), 1.0)
        else:
            g = _exp_floor(alpha[b, 0] - L[b, 0])
            duration = trel + float(g @ self._remaining_samples(b)) * self._dt0[b]
            phase = trel / duration if duration > 0 else 0.0
        probs = dict(zip(self.primitives, post.tolist(), strict=True))
        flag, named_p = self._disagreement(t, M_rule)
        return OnlineEstimate(
            t=t, probabilities=probs, best=self.primitives[b], phase=phase,
            elapsed=trel / self._expected[b], duration=duration, disagreement=flag,
            named=self.named, log_likelihood=dict(zip(self.primitives, M.tolist(), strict=True)),
            log_likelihood_ended=dict(zip(self.primitives, Me.tolist(), strict=True)),
            named_probability=named_p,
            rule_log_likelihood=dict(zip(self.primitives, M_rule.tolist(), strict=True)))

    def _remaining_samples(self, p):
        """Expected samples left after the current one, from each state (N,)."""
        stay = self._stay[p]
        d = 1.0 / (1.0 - np.minimum(stay, 1 - 1e-12))
        after = np.concatenate([np.cumsum(d[::-1])[::-1][1:], [0.0]])
        return (d - 1.0) + after

    def _disagreement(self, t, log_lik):
        if self.named is None:
            return False, None
        named_p = float(self.rule.tempered(log_lik, self._dt0[self._named_index])[
            self._named_index])
        if self._flag and self.rule.latch:
            return True, named_p
        if named_p < self.rule.threshold:
            if self._below_since is None:
                self._below_since = t
            if t - self._below_since >= self.rule.hold:
                self._flag = True
        else:
            self._below_since = None
            if not self.rule.latch:
                self._flag = False
        return self._flag, named_p

    @property
    def estimate(self) -> OnlineEstimate | None:
        """The estimate after the latest sample (``None`` before the first)."""
        return self._last

    def state_posterior(self, primitive: str | None = None) -> np.ndarray:
        """Filtered posterior over (duration hypothesis, state) of a primitive, (J, N)."""
        if self._alpha is None:
            raise RuntimeError("no sample yet; call update first")
        p = self.primitives.index(primitive or self._last.best)
        joint = self._log_dprior[p][:, None] + self._alpha[p]
        if self._pos is not None:
            joint = joint + self.position_weight * self._pos[p][:, None]
        return np.exp(joint - _logsumexp(joint.ravel(), 0))

    # The rest of the motion ---------------------------------------------------------------
    def _remainder_models_for(self, prim, use_sentence=True):
        """(parameters, expected duration) of the PHMM for each candidate sentence."""
        phmm = self.library.phmms[prim]
        if use_sentence and self.sentence is not None and self.named == prim:
            sentences = [self.sentence]
        else:
            sentences = sorted(set(self.system.training_sentences.get(prim, [prim])))
        out = []
        for s in sentences:
            key = (prim, s)
            if key not in self._remainder_models:
                theta, _ = self.library.theta(s, self.env)
                par = phmm.parameters(theta).params.index(0)
                self._remainder_models[key] = (par, phmm.thmm.expected_duration(par))
            out.append(self._remainder_models[key])
        return out

    def predict_remainder(self, primitive: str | None = None,
                          weighting: str = "propagate", model: str = "phmm",
                          use_sentence: bool = True) -> pd.DataFrame:
        """The predicted rest of the motion from the current sample to its end.

        ``primitive`` defaults to the one the sentence names while the motion agrees with
        it (no disagreement flag), otherwise the most probable one. ``model="phmm"``: the
        PHMM parameterised for the sentence's words (``use_sentence`` and the sentence names
        this primitive) or else for the primitive's training sentence whose duration fits
        the motion best, and the environment; ``"thmm"``: lambda_bar. ``weighting``:
        ``"propagate"`` (the filtered state pushed through the transitions) or
        ``"reachable"`` (states not yet left).

        GMR over the future time axis, each step's state weights the filtered state
        distribution propagated through the transitions times the state's time density,
        with the PHMM parameterised for the sentence and environment; decoded from the
        current smoothed pose. Returns a DataFrame with columns t (absolute, starting at
        the current sample), x, y, speed and the invariant feature, like ``generate``'s.
        """
        est = self._last
        if est is None:
            raise RuntimeError("no sample yet; call update first")
        if primitive is None:
            # The spoken command decides while the motion agrees with it; else the motion.
            agree = self.named is not None and not est.disagreement
            primitive = self.named if agree else est.best
        prim = primitive
        p = self.primitives.index(prim)
        trel = est.t - self._t0
        dt0 = float(self._dt0[p])
        alpha = self._alpha[p]  # (J, N)
        if self._pos is not None:  # the position evidence weighs the hypotheses too
            alpha = alpha + self.position_weight * self._pos[p][:, None]
        L = _logsumexp(alpha, -1)
        if model == "phmm":
            cands = self._remainder_models_for(prim, use_sentence)
        elif model == "thmm":
            thmm = self.library.phmms[prim].thmm
            cands = [(thmm.params_, thmm.expected_duration())]
        else:
            raise ValueError(f"model must be 'phmm' or 'thmm', got {model!r}")
        if self.time_axis == "phase":
            # Duration: each candidate PHMM's expected duration D_s is a prior on the
            # hypotheses (log-normal, width duration_bandwidth); the tempered prefix
            # likelihood (see DisagreementRule) weighs them; the candidate (adverb) with the
            # largest evidence is used. The untempered posterior is overconfident about T.
            beta = dt0 / self.rule.correlation_time
            lg = np.log(self.durations_)
            best = None
            for par_s, dur_s in cands:
                lp = -0.5 * ((lg - math.log(dur_s)) / self._bandwidth) ** 2
                lp = lp - _logsumexp(lp, 0)
                joint = beta * L + lp
                ev = float(_logsumexp(joint, 0))
                if best is None or ev > best[0]:
                    best = (ev, par_s, np.exp(joint - ev))
            _, par, wj = best
            # Where we are: the phase under the duration posterior. How long the rest takes:
            # the chosen PHMM's own duration, whose speeds and time axis belong together,
            # so that the predicted path has that model's geometry wherever T was misjudged.
            phase = float(wj @ np.minimum(trel / self.durations_, 1.0))
            par_duration = [d for q, d in cands if q is par][0]
            duration = trel + (1.0 - phase) * par_duration
            # The filtered state given each hypothesis, weighted by the duration posterior.
            g = wj @ np.exp(alpha - L[:, None])
        else:
            g = np.exp(alpha[0] - L[0])
            duration = trel + float(g @ self._remaining_samples(p)) * dt0
            par = min(cands, key=lambda c: abs(math.log(c[1] / duration)))[0]
        n_future = max(int(round((duration - trel) / dt0)), 0)
        tk = trel + dt0 * np.arange(n_future + 1)
        if self.time_axis == "phase":
            tau = phase + (1.0 - phase) * (tk - trel) / max(duration - trel, dt0)
        else:
            tau = tk
        mu = par.means.detach().cpu().numpy()
        cov = par.covs.detach().cpu().numpy()
        w = par.weights.detach().cpu().numpy()
        stay = np.diagonal(par.trans.detach().cpu().numpy()).copy()
        N, K, D = mu.shape
        if weighting == "propagate":
            preds = np.empty((n_future + 1, N))
            preds[0] = g
            for k in range(1, n_future + 1):
                prev = preds[k - 1]
                nxt = prev * stay
                nxt[1:] += prev[:-1] * (1.0 - stay[:-1])
                nxt[-1] += prev[-1] * (1.0 - stay[-1])  # the end: rest in the last state
                preds[k] = nxt
        elif weighting == "reachable":
            # A left-to-right chain never returns: state i can still be visited with the
            # probability that the filtered state is i or before it.
            preds = np.broadcast_to(np.cumsum(g), (n_future + 1, N))
        else:
            raise ValueError(f"weighting must be 'reachable' or 'propagate', got {weighting!r}")
        s_tt = cov[..., 0, 0]
        log_time = (np.log(w) - 0.5 * np.log(2 * math.pi * s_tt))[None] - 0.5 * (
            (tau[:, None, None] - mu[None, ..., 0]) ** 2 / s_tt[None])  # (M, N, K)
        logh = np.log(np.maximum(preds, 1e-300))[..., None] + log_time
        logh = logh.reshape(len(tk), -1)
        h = np.exp(logh - logh.max(1, keepdims=True))
        h /= h.sum(1, keepdims=True)
        gain = cov[..., 1:, 0] / s_tt[..., None]  # (N, K, F)
        cm = mu[None, ..., 1:] + gain[None] * (tau[:, None, None, None] - mu[None, ..., 0:1])
        mean = np.einsum("mc,mcf->mf", h, cm.reshape(len(tk), N * K, D - 1))
        mean[0] = (self.encoder.speed, self.encoder.feature)
        speed, feature = mean[:, 0], mean[:, 1]
        kind = self.library.encoder.features
        pos = self.encoder.position
        if kind == "heading":
            phi0 = self.encoder.reference
            if phi0 is None:
                phi0 = float(self.library.starts[prim][2])
        else:
            phi0 = self.encoder.heading if self.encoder.heading is not None else float(
                self.library.starts[prim][2])
            feature = feature.copy()
        t_abs = self._t0 + tk
        if len(t_abs) == 1:
            xy = pos[None]
        else:
            xy = decode(t_abs, speed, feature, kind, (pos[0], pos[1], phi0))
        return pd.DataFrame({"t": t_abs, "x": xy[:, 0], "y": xy[:, 1], "speed": speed,
                             kind: feature})


def recognize_trajectory(recognizer: OnlineRecognizer, t, xy) -> pd.DataFrame:
    """Stream a whole recorded trajectory through ``recognizer`` (after ``reset``).

    Returns one row per sample: t, the posterior of each primitive (``p[NAME]`` columns),
    best, phase, elapsed, duration and disagreement (and, with a sentence,
    ``named_tempered``: the tempered posterior of the named primitive that the rule uses).
    """
    recognizer.reset()
    rows = []
    for tk, (xk, yk) in zip(np.asarray(t, dtype=np.float64), np.asarray(xy, dtype=np.float64),
                            strict=True):
        e = recognizer.update(tk, xk, yk)
        row = {"t": e.t}
        row.update({f"p[{k}]": v for k, v in e.probabilities.items()})
        row.update(best=e.best, phase=e.phase, elapsed=e.elapsed, duration=e.duration,
                   disagreement=e.disagreement)
        if e.named is not None:
            row["named_tempered"] = e.named_probability
        rows.append(row)
    return pd.DataFrame(rows)



def plot_recognition(table: pd.DataFrame, xy, path, named: str | None = None,
                     remainder: pd.DataFrame | None = None):
    """Posteriors over time (top) above the path coloured by the best primitive (bottom).

    ``table`` is :func:`recognize_trajectory`'s output, ``xy`` the (T, 2) positions; the
    first time the disagreement flag is raised is marked on both panels. Written as PNG.
    """
    from .plotting import label_axes, plt, save_figure

    xy = np.asarray(xy, dtype=np.float64)
    names = [c[2:-1] for c in table.columns if c.startswith("p[")]
    colours = {n: plt.cm.tab10(i % 10) for i, n in enumerate(names)}
    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(8, 9), height_ratios=(1, 1.4))
    for n in names:
        ax.plot(table.t, table[f"p[{n}]"], color=colours[n], lw=2.5 if n == named else 1.2,
                label=n + (" (named)" if n == named else ""))
    if named is not None and "named_tempered" in table.columns:
        ax.plot(table.t, table.named_tempered, color=colours.get(named, "k"), ls=":", lw=1.5,
                label="named, tempered (rule)")
    flagged = table.t[table.disagreement]
    if len(flagged):
        ax.axvline(flagged.iloc[0], color="k", ls="--", lw=1, label="disagreement")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("posterior")
    ax.set_ylim(-0.02, 1.02)
    ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.01, 0.5))
    for n in names:
        sel = (table.best == n).to_numpy()
        if sel.any():
            ax2.scatter(xy[sel, 0], xy[sel, 1], s=4, color=colours[n])
    if remainder is not None:
        ax2.plot(remainder.x, remainder.y, "k--", lw=1, label="predicted remainder")
        ax2.legend(fontsize=7)
    if len(flagged):
        k = int(np.flatnonzero(table.disagreement.to_numpy())[0])
        ax2.plot(*xy[k], "kx", ms=10, mew=2)
    label_axes(ax2, path_title="path, coloured by the best primitive at each sample")
    fig.tight_layout()
    save_figure(fig, path)
