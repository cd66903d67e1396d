"""Every primitive's tHMM under every duration hypothesis, filtered one sample at a time.

The bank is a batch of left-to-right tHMMs of shape (P, J): P primitives times J duration
hypotheses ``T_j`` (phase time axis: ``tau = t / T_j``; one hypothesis with the absolute
axis). Per sample it evaluates the emissions of all (p, j, state, component) as one matrix
product of the sample's quadratic features with the states' Gaussian weights (the model's
own emission, :func:`~phmm_pyro.ops.thmm.emission_weights`, of the hypotheses' Gaussians over
``(t, features)``), and advances the filter by :func:`~phmm_pyro.ops.hmm.filter_step`, the
step :meth:`TimeBasedHMMDistribution.filter
<phmm_pyro.distributions.TimeBasedHMMDistribution.filter>` runs, with (P, J) as its batch.
"""

from __future__ import annotations

import numpy as np
import torch

from ..ops.backend import logsumexp
from ..ops.chain import stay_of
from ..ops.gaussian import quadratic_features, unique_quadratic_weights
from ..ops.hmm import filter_start, filter_step
from ..ops.thmm import DTYPE, THMMParams, emission_weights

__all__ = ["FilterBank", "duration_aware_speed", "duration_aware_states", "duration_grid",
           "feature_noise"]


def duration_grid(train_durations, durations=64, margin: float = 1.5,
                  bandwidth: float = 0.1):
    """Duration hypotheses (J,) s and each primitive's log prior over them (P, J).

    ``durations``: a number of hypotheses log-spaced over the training durations of all
    primitives (``train_durations``, one array per primitive) widened by ``margin``, or the
    hypotheses themselves. The prior of primitive p is a kernel density (width
    ``bandwidth`` in log duration) of its training durations, with a 1 % uniform floor that
    keeps durations never seen in training possible.
    """
    train = [np.asarray(d, dtype=np.float64) for d in train_durations]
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
        prior.append(np.log(0.99 * k + 0.01 / len(grid)))
    return grid, np.array(prior)


class FilterBank:
    """The (P, J) batch of tHMMs and its filter state.

    Parameters
    ----------
    params : THMMParams
        The primitives' tHMMs, leading dimension P (observations ``[tau, features]``).
    dt0 : (P,) training sample periods (s)
    end_state : bool
    inv_duration : (J,)
        ``1 / T_j`` for the phase axis; ``[1.0]`` for the absolute axis (tau = t).
    speed_shift : (P, J, N, K), optional
        Added to each state's speed mean under each hypothesis (duration-aware states).
    jacobian : bool
        The emission is a density of t (``-log T_j`` per sample) instead of tau.

    The state is ``log_alpha`` (P, J, N), the log forward variable of each (p, j).

    The P J chains are filtered as one left-to-right chain of P J N states whose blocks do
    not communicate (no move from one block's last state to the next block's first: its log
    probability is ``-inf``): :func:`~phmm_pyro.ops.hmm.filter_step` then runs on contiguous
    1-d arrays instead of broadcasting (P, 1, N) transitions over (P, J, N) strided views,
    the same arithmetic per state (a first state's advance term is ``-inf``, which leaves
    its stay term unchanged).
    """

    def __init__(self, params: THMMParams, dt0, end_state: bool, inv_duration,
                 speed_shift=None, jacobian: bool = False):
        P, N, K, D = params.means.shape
        if D < 2:
            raise ValueError(f"online recognition takes [time, features...] models, got "
                             f"{D} dimensions")
        inv_d = np.asarray(inv_duration, dtype=np.float64)
        J = len(inv_d)
        self.shape = (P, J, N, K)
        self.end_state = bool(end_state)
        # Each hypothesis as a Gaussian over (t, features): tau = t / T_j scales the time
        # mean and the time rows / columns of the covariance by T_j.
        dev = params.means.device
        T = torch.as_tensor(1.0 / inv_d, dtype=DTYPE, device=dev)
        scale = torch.ones(J, D, dtype=DTYPE, device=dev)
        scale[:, 0] = T
        means = params.means[:, None] * scale[None, :, None, None, :]  # (P, J, N, K, D)
        if speed_shift is not None:
            means = means.clone()
            means[..., 1] = means[..., 1] + torch.as_tensor(speed_shift, dtype=DTYPE, device=dev)
        covs = params.covs[:, None] * (scale[:, :, None] * scale[:, None, :])[
            None, :, None, None]
        weights = params.weights[:, None].expand(P, J, N, K)
        bank = THMMParams(torch.zeros(P * J, N, N, dtype=DTYPE, device=dev), weights.reshape(P * J, N, K),
                          means.reshape(P * J, N, K, D), covs.reshape(P * J, N, K, D, D))
        self.shift = means.reshape(-1, D).mean(0).numpy()  # one centre for every model
        W = emission_weights(bank, torch.as_tensor(self.shift, device=dev).expand(P * J, D))
        W = W.reshape(P, J, N, K, -1)
        if not jacobian:  # the density of tau = t / T_j: + log T_j
            W[..., 0] = W[..., 0] + torch.log(T)[None, :, None, None]
        W = unique_quadratic_weights(W, D)  # the symmetric products once: 10 rows, not 13
        self._W = np.ascontiguousarray(W.reshape(-1, W.shape[-1]).T.numpy())  # (Q, PJNK)
        self._Wp = np.ascontiguousarray(W.reshape(P, -1, W.shape[-1]).transpose(1, 2)
                                        .numpy())  # (P, Q, JNK): per-primitive features
        self.D = D
        self._log_stay0 = np.log(stay_of(params.trans).numpy())  # (P, N)
        self.dt0 = np.asarray(dt0, dtype=np.float64)
        self.set_rate(1.0)
        self.reset()

    def reset(self):
        self.log_alpha = None

    def set_rate(self, r):
        """Per-sample transitions for the sample-period ratio ``r = dt / dt0`` (P,) or
        scalar: the stay probabilities of a continuous-time chain, ``a_ii^r``."""
        r = np.broadcast_to(np.asarray(r, dtype=np.float64), (len(self.dt0),))
        self.rate = r.copy()
        log_stay = self._log_stay0 * r[:, None]
        log_move = np.log(-np.expm1(log_stay))
        if not self.end_state:
            log_stay[:, -1] = 0.0
        # The last state's exit is not an advance: it only enters the "ended" likelihood.
        self.log_exit = log_move[:, -1].copy()
        self.log_stay = log_stay[:, None, :]  # (P, 1, N)
        self.log_move = log_move[:, None, :-1]  # (P, 1, N - 1)
        # The one chain of P J N states (class notes): stays, and the advances into each
        # state (none into a block's first state).
        P, J, N, _ = self.shape
        self._stay_flat = np.ascontiguousarray(
            np.broadcast_to(self.log_stay, (P, J, N))).reshape(-1)
        into = np.full((P, J, N), -np.inf)
        into[..., 1:] = self.log_move
        self._move_flat = into.reshape(-1)[1:]

    def emissions(self, t, values):
        """Emission log-likelihoods (P, J, N) of one sample at ``t`` s since the start.

        ``values``: the sample's features (F,), or one row per primitive (P, F) (a
        per-primitive reference).
        """
        P, J, N, K = self.shape
        if values.ndim == 1:
            x = np.empty(self.D)
            x[0] = t
            x[1:] = values
            x -= self.shift
            lb = (quadratic_features(x, True) @ self._W).reshape(P, J, N, K)
        else:
            x = np.empty((P, self.D))
            x[:, 0] = t
            x[:, 1:] = values
            phi = quadratic_features(x - self.shift, True)  # (P, Q)
            lb = np.matmul(phi[:, None, :], self._Wp)[:, 0].reshape(P, J, N, K)
        return lb[..., 0] if K == 1 else logsumexp(lb, -1)

    def step(self, log_factor):
        """Advance the filter by one sample's log-factors (P, J, N)."""
        if self.log_alpha is None:
            flat = filter_start(log_factor).reshape(-1)
        else:
            flat = filter_step(self.log_alpha.reshape(-1), self._stay_flat, self._move_flat,
                               log_factor.reshape(-1))
        self.log_alpha = flat.reshape(log_factor.shape)
        return self.log_alpha

    def ended(self):
        """``log alpha_t(N)`` times the exit: the motion ended at this sample, (P, J)."""
        a = self.log_alpha[..., -1]
        return a + self.log_exit[:, None] if self.end_state else a


def duration_aware_speed(adapted_speed, train_durations, speed_var, durations, centre=None):
    """A duration-aware state: each state's speed mean as a function of the duration T.

    With a phase axis a state's speed averages demos of every duration (fast and slow
    adverbs), although within one motion the speed scales like 1 / T. The PHMM's per-demo
    adaptations give each training demo's state speed means ``adapted_speed`` (n, N, K);
    a regression on ``1 / T_d`` per state, ``mu_v(T) = mu_v + b (1 / T - centre)``, moves
    the speed mean with each duration hypothesis, and the variance it explains,
    ``b^2 Var[1 / T_d]``, leaves the state's speed variance ``speed_var`` (N, K) (floored at
    10 % of it). ``centre`` defaults to the demos' mean 1 / T (where lambda_bar's speeds
    belong).

    Returns ``(shift (J, N, K), new speed variance (N, K))``, or ``None`` where the demos
    do not determine a slope (fewer than 3, or one duration).
    """
    v = np.asarray(adapted_speed, dtype=np.float64)
    x = 1.0 / np.asarray(train_durations, dtype=np.float64)
    if v.shape[0] != x.shape[0] or v.shape[0] < 3 or np.var(x) <= 0:
        return None
    xc = x - x.mean()
    b = np.tensordot(xc, v - v.mean(0), axes=(0, 0)) / (xc @ xc)  # (N, K)
    new = np.maximum(speed_var - b**2 * np.var(x), 0.1 * speed_var)
    centre = x.mean() if centre is None else centre
    shift = b[None] * (1.0 / np.asarray(durations, dtype=np.float64) - centre)[:, None, None]
    return shift, new


def duration_aware_states(phmms, covs, durations, centres):
    """Speed shifts (P, J, N, K) and the covariances (P, N, K, D, D) with the speed
    variances :func:`duration_aware_speed` leaves, from each PHMM's adapted demos
    (``phmm.adapted_parameters()``); a primitive without samples of f, or whose adjusted
    covariance would not be positive definite, keeps its own."""
    P, N, K = covs.shape[:3]
    shifts = np.zeros((P, len(durations), N, K))
    for i, phmm in enumerate(phmms):
        try:
            adapted = phmm.adapted_parameters()
        except RuntimeError:  # no samples of f: nothing to regress on
            continue
        out = duration_aware_speed(adapted.means[..., 1].detach().cpu().numpy(),
                                   phmm.thmm.training_durations(),
                                   covs[i, :, :, 1, 1].numpy(), durations, centres[i])
        if out is None:
            continue
        shift, new = out
        trial = covs[i].clone()
        trial[:, :, 1, 1] = torch.as_tensor(new, dtype=trial.dtype, device=trial.device)
        if (torch.linalg.eigvalsh(trial)[..., 0] > 0).all():
            covs[i] = trial
        shifts[i] = shift
    return covs, shifts


def feature_noise(covs, spec):
    """The standard deviations (F,) of the causal features' estimation error: ``spec`` a
    fraction of the typical state spread (a number) or the values themselves (F numbers)."""
    F = covs.shape[-1] - 1
    var = torch.diagonal(covs, dim1=-2, dim2=-1)[..., 1:].reshape(-1, F).numpy()
    if np.ndim(spec) == 0:
        noise = float(spec) * np.sqrt(var.mean(0))
    else:
        noise = np.asarray(spec, dtype=np.float64).ravel()
        if noise.shape != (F,):
            raise ValueError(f"feature_noise: expected {F} values, got {noise.shape}")
    if not (np.isfinite(noise).all() and (noise >= 0).all()):
        raise ValueError(f"feature_noise must be finite and >= 0, got {spec}")
    return noise
