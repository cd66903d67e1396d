"""The online recognizer: one sample in, an estimate out (the facade of :mod:`.online`)."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, replace

import numpy as np
import pandas as pd
import torch

from ..data import DemonstrationFormatError
from ..ops.backend import exp_floor, logsumexp
from ..ops.chain import remaining_steps, stay_of
from ..ops.kinematics import path_length
from ..ops.thmm import THMMParams
from ..system.units import UNIT
from .config import RecognizerConfig
from .encoder import OnlineInvariantEncoder
from .filter import FilterBank, duration_aware_states, duration_grid, feature_noise
from .position import DemoPaths, PositionModel

__all__ = ["STREAM", "OnlineEstimate", "OnlineRecognizer", "check_sample", "recognize_trajectory"]

STREAM = "online stream"  # the ``source`` named in errors about streamed samples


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
    novel : bool
        The motion so far is unlike everything taught (causal checks of
        :class:`~phmm_pyro.system.novelty.NoveltyMonitor`; once set, kept until ``reset``);
        ``novelty``: the reasons.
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
    novel: bool = False
    novelty: tuple = ()


class OnlineRecognizer:
    """Sample-by-sample recognition over all primitives of a trained system.

    Parameters
    ----------
    system : MotionLanguageSystem
    env : mapping, optional
        The current environment features (as for ``generate``); used for the remainder.
    sentence : str, optional
        The spoken command; enables the disagreement flag against the primitive it names.
    config : RecognizerConfig, optional
        Every other option (defaults: ``RecognizerConfig()``).

    Notes
    -----
    See :mod:`phmm_pyro.online` for the pipeline. Work per sample is O(P J N K D^2) array
    arithmetic plus the encoder's fit over at most ``max_samples`` past samples; memory is
    constant. Nothing is skipped on any sample.
    """

    def __init__(self, system, env: Mapping[str, float] | None = None,
                 sentence: str | None = None, config: RecognizerConfig | None = None):
        cfg = RecognizerConfig() if config is None else config
        if not isinstance(cfg, RecognizerConfig):
            raise TypeError(f"config must be a RecognizerConfig, got {type(cfg).__name__}")
        self.config = cfg
        lib = system.library
        self.dim = int(getattr(lib, "dim", 2))
        # What the model observes: the encoder's kinds (speed, angle, signed, position).
        self.kinds = tuple(lib.encoder.kinds(self.dim))
        #: the system's units: samples in, times and remainders out (README, "Units")
        self.units = getattr(system, "units", None) or UNIT
        self.system, self.library = system, lib
        self.env = dict(env or {})
        self.sentence = sentence
        self.rule = cfg.rule
        self.primitives = tuple(lib.primitives)
        # Validates env (missing / unknown / non-finite) the way generate does.
        lib.theta(self.primitives[0] if sentence is None else sentence, self.env)
        self.named = self._named_index = None
        if sentence is not None:
            self.named = system.language_model.recognize(sentence).best
            if self.named not in self.primitives:
                raise ValueError(f"the sentence names {self.named!r}, which has no model")
            self._named_index = self.primitives.index(self.named)
        phmms = [lib.phmms[p] for p in self.primitives]
        thmms = [m.thmm for m in phmms]
        self.time_axis = thmms[0].time_axis
        if any(m.time_axis != self.time_axis for m in thmms):
            raise ValueError("all primitives must share one time axis")
        self.end_state = thmms[0].end_state
        if cfg.model == "phmm":
            pars = [m.parameters(lib.theta(p, self.env)[0]).params.index(0)
                    for p, m in zip(self.primitives, phmms, strict=True)]
        else:
            pars = [m.lambda_bar for m in phmms]
        if len({tuple(q.means.shape) for q in pars}) != 1:
            raise ValueError(f"all primitives' tHMMs must have one shape, got "
                             f"{ {tuple(q.means.shape) for q in pars} }")
        self.parameters = THMMParams(*(torch.stack([q[i].detach().cpu() for q in pars])
                                       for i in range(4)))
        self._dt0 = np.array([m.sample_period() for m in thmms])
        self._expected = np.array([m.expected_duration(q)
                                   for m, q in zip(thmms, pars, strict=True)])
        # (duration-aware states move a speed channel: none with features=position)
        self.duration_aware = cfg.duration_aware and self.time_axis == "phase" and \
            self.kinds[0] == "speed"
        if self.time_axis == "absolute":
            self.durations_ = np.array([np.nan])
            self.log_duration_prior_ = np.zeros((len(thmms), 1))
            inv_d = np.array([1.0])
        else:
            self.durations_, self.log_duration_prior_ = duration_grid(
                [m.training_durations() for m in thmms], cfg.durations, cfg.duration_margin,
                cfg.duration_bandwidth)
            inv_d = 1.0 / self.durations_
        self._inv_d = inv_d
        covs = self.parameters.covs.clone()
        noise = self.feature_noise_ = feature_noise(covs, cfg.feature_noise)
        self.speed_shift_ = None
        if self.duration_aware:
            centres = [None if cfg.model == "thmm" else 1.0 / m.expected_duration(q)
                       for m, q in zip(thmms, pars, strict=True)]
            covs, self.speed_shift_ = duration_aware_states(phmms, covs, self.durations_,
                                                            centres)
        # The causal features are the offline ones plus estimation error: marginalising it
        # adds its variance to every state's feature covariance (a state whose offline
        # feature is exactly constant, e.g. the heading before moving, otherwise makes
        # single samples swing the posterior by hundreds of nats).
        idx = torch.arange(1, covs.shape[-1], device=covs.device)
        covs[..., idx, idx] += torch.as_tensor(noise**2, dtype=covs.dtype, device=covs.device)
        self.parameters = self.parameters._replace(covs=covs)
        self.bank = FilterBank(self.parameters, self._dt0, self.end_state, inv_d,
                               self.speed_shift_, cfg.jacobian)
        self._stay = stay_of(self.parameters.trans).numpy()
        base = lib.encoder
        moving = cfg.moving_speed
        if moving is None:  # a fraction of the slowest primitive's peak state speed
            moving = max(getattr(base, "moving_fraction", 0.2) * min(
                float(m.lambda_bar.means[..., 1].max()) for m in phmms), 1e-6) \
                if self.kinds[0] == "speed" else 1e-6
        self.encoder = OnlineInvariantEncoder(
            features=base.features, window=cfg.window, polyorder=cfg.polyorder,
            max_samples=cfg.max_samples, moving_speed=moving,
            ref_distance=cfg.ref_distance if cfg.ref_distance is not None else
            _ref_distance(base, thmms, [lib.starts[p] for p in self.primitives]),
            dim=self.dim, smooth_positions=getattr(base, "smoothing", None) is not None,
            reference_heading=base.task_heading if getattr(base, "reference", "demo") == "task"
            else None)
        self._phi0 = None
        if cfg.reference == "start" and base.features == "heading" and self.dim == 2:
            self._phi0 = np.array([lib.starts[p][-1] for p in self.primitives])
        self.position_weight = float(cfg.position_weight)
        self.position_model = None
        if cfg.position and self.time_axis == "phase":
            self.position_model = PositionModel.from_system(
                system, self.primitives, self.env, floor=cfg.position_floor)
        self.position = self.position_model is not None
        self.paths_model = DemoPaths.from_system(system, self.primitives, self.env,
                                                 sigma=cfg.paths_sigma) \
            if cfg.paths and self.position else None
        self._remainder_models = {}
        self._rows = np.empty((3,) + self.log_duration_prior_.shape)
        self._path_weights = np.array([self.position_weight, self.rule.position_weight])
        novelty = getattr(system, "novelty", None)  # the novelty flag's causal checks
        self.novelty = None if novelty is None else novelty.monitor()
        self.reset()

    # Set-up -------------------------------------------------------------------------------
    # Streaming ----------------------------------------------------------------------------
    def reset(self):
        """Forget the motion: the next sample starts a new one."""
        self.encoder.reset()
        self.bank.reset()
        self.bank.set_rate(1.0)
        self._t0 = self._t_prev = self._x0 = self._pos = self._weight = self._last = None
        if self.paths_model is not None:
            self.paths_model.reset()
        self._dt_last = -1.0
        self._n = 0
        self._below_since = None
        self._flag = False
        if self.novelty is not None:
            self.novelty.reset()

    def update(self, t, x, y, z=None) -> OnlineEstimate:
        """Take one sample (seconds, metres) and return the current estimate.

        ``z``: required by a 3-D model; for a planar one validated and otherwise unused.
        Raises :class:`~phmm_pyro.data.DemonstrationFormatError` (``bad_value``,
        ``time_not_increasing``; ``missing_columns`` for a 3-D model's missing ``z``) for a
        bad sample, which is then not taken.
        """
        t, x, y, z = self.units.sample(t, x, y, z)  # the model's units
        t, coords = check_sample(self._n, self._t_prev, t, x, y, z, self.dim)
        values = self.encoder.update(t, *coords)
        if self._phi0 is not None:
            # Relative heading from each primitive's known start heading (reference="start").
            h = self.encoder.heading
            feat = np.zeros(len(self.primitives)) if h is None else h - self._phi0
            values = np.column_stack([np.full(len(feat), values[0]), feat])
        weight = None
        if self._t0 is None:
            self._t0, self._x0 = t, coords
        elif self.config.rate_adapt:
            dt = t - self._t_prev
            if abs(dt - self._dt_last) > 1e-9 * dt:  # a new sample period: new transitions
                self.bank.set_rate(dt / self._dt0)
                self._dt_last = dt
                self._weight = self.bank.rate[:, None, None]
                self._weight_full = np.ascontiguousarray(  # (P, J, N): no broadcast per sample
                    np.broadcast_to(self._weight, self.bank.shape[:3]))
            weight = self._weight
        trel = t - self._t0
        lb = self.bank.emissions(trel, values)  # (P, J, N), a new array
        if self.position_model is not None:
            self._position_update(trel, coords, weight)
        if weight is not None:  # evidence per second, not per sample
            lb = np.multiply(lb, self._weight_full, out=lb)
        self.bank.step(lb)
        self._t_prev = t
        self._n += 1
        self._last = self._estimate(t, trel)
        if self.novelty is not None and self.novelty.update(  # novelty flag
                t, coords, self.encoder.speed):
            self._last = replace(self._last, novel=True, novelty=self.novelty.reasons)
        return self.units.estimate(self._last)

    def _position_update(self, trel, coords, weight):
        """Where the motion is: one more emission, given the primitive and the duration
        hypothesis. Every state of a hypothesis gets the same term, so it is kept apart,
        (P, J), and weighted when the estimate is formed: the recognition and the
        disagreement rule weigh it differently."""
        disp = [c - c0 for c, c0 in zip(coords, self._x0, strict=True)]
        tau = trel * self._inv_d
        pl = self.position_model.log_prob(tau, *disp) if self.config.template else \
            np.zeros((len(self.primitives), len(tau)))
        if weight is not None:
            pl = pl * weight[..., 0]
        if self.paths_model is not None:
            self.paths_model.update(trel, disp, None if weight is None else self.bank.rate)
        if self._pos is None:  # the first sample: where the motion starts, too
            pl = pl + self.position_model.start_log_prob(*coords)[:, None]
        self._pos = pl if self._pos is None else self._pos + pl

    def _position(self, weight):
        """The weighted position evidence per (primitive, hypothesis), (P, J) or 0."""
        if self._pos is None:
            return 0.0
        return self._pos if weight == 1.0 else weight * self._pos  # (1 * x is x)

    def _estimate(self, t, trel):
        alpha = self.bank.log_alpha
        # (P, J); the first state is always reachable
        L = logsumexp(alpha, -1, negligible=True)
        prior = self.log_duration_prior_
        base = prior + L
        pos = self._position(self.position_weight)
        # One log-sum-exp over the hypotheses for the posterior, the rule and the ended
        # likelihood at once, written into one buffer (small arrays: the calls, not the
        # arithmetic, cost).
        rows = self._rows
        joint = np.add(base, pos, out=rows[0])
        n_rows = 1
        separate_rule = self._pos is not None and \
            self.rule.position_weight != self.position_weight
        if separate_rule:
            np.add(base, self._position(self.rule.position_weight), out=rows[1])
            n_rows = 2
        ended_ok = self._n >= alpha.shape[-1]  # the last state needs N samples
        if ended_ok:
            ended = np.add(prior, self.bank.ended(), out=rows[n_rows])
            ended += pos
            n_rows += 1
        out = logsumexp(rows[:n_rows], -1)
        M_hyp = out[0]  # over the hypotheses only: what normalises their posterior
        if self.paths_model is not None:
            if separate_rule:  # both weights in one call
                pr, pr_rule = self.paths_model.log_prob(self._path_weights)
            else:
                pr = self.paths_model.log_prob(self.position_weight)
            out = out + pr
            if separate_rule:
                out[1] += pr_rule - pr
        M = out[0]  # (P,)
        M_rule = out[1] if separate_rule else M
        # the last state cannot be reached in fewer than N samples
        Me = out[-1] if ended_ok else np.full(len(self.primitives), -np.inf)
        post = exp_floor(M - M.max())
        post /= post.sum()
        b = int(post.argmax())
        wj = exp_floor(joint[b] - M_hyp[b])  # posterior over duration hypotheses
        if self.time_axis == "phase":
            duration = float(wj @ self.durations_)
            phase = min(float(wj @ np.minimum(trel * self._inv_d, 1.0)), 1.0)
        else:
            g = exp_floor(alpha[b, 0] - L[b, 0])
            duration = trel + float(g @ remaining_steps(self._stay[b])) * self._dt0[b]
            phase = trel / duration if duration > 0 else 0.0
        flag, named_p = self._disagreement(t, M_rule)
        names = self.primitives
        return OnlineEstimate(
            t=t, probabilities=dict(zip(names, post.tolist(), strict=True)), best=names[b],
            phase=phase, elapsed=trel / self._expected[b], duration=duration,
            disagreement=flag, named=self.named,
            log_likelihood=dict(zip(names, M.tolist(), strict=True)),
            log_likelihood_ended=dict(zip(names, Me.tolist(), strict=True)),
            named_probability=named_p,
            rule_log_likelihood=dict(zip(names, M_rule.tolist(), strict=True)))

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
        return self.units.estimate(self._last)

    def log_alpha(self, primitive: str, position: bool = True) -> np.ndarray:
        """The log forward variable of ``primitive`` (J, N) after the latest sample, with the
        position evidence (weighted by ``position_weight``) when ``position``."""
        if self._last is None:
            raise RuntimeError("no sample yet; call update first")
        p = self.primitives.index(primitive)
        alpha = self.bank.log_alpha[p]
        if position and self._pos is not None:
            alpha = alpha + self.position_weight * self._pos[p][:, None]
        return alpha

    def state_posterior(self, primitive: str | None = None) -> np.ndarray:
        """Filtered posterior over (duration hypothesis, state) of a primitive, (J, N)."""
        if self._last is None:
            raise RuntimeError("no sample yet; call update first")
        p = self.primitives.index(primitive or self._last.best)
        joint = self.log_duration_prior_[p][:, None] + self.log_alpha(self.primitives[p])
        return np.exp(joint - logsumexp(joint.ravel(), 0))

    def predict_remainder(self, primitive: str | None = None, weighting: str = "propagate",
                          model: str = "phmm", use_sentence: bool = True) -> pd.DataFrame:
        """The predicted rest of the motion from the current sample to its end
        (:func:`phmm_pyro.online.remainder.predict_remainder`)."""
        from .remainder import predict_remainder

        return self.units.frame(predict_remainder(self, primitive, weighting, model,
                                                  use_sentence))


def check_sample(n, t_prev, t, x, y, z=None, dim=2):
    """One streamed sample as ``(t, coords)`` floats (``dim`` coordinates), or
    :class:`~phmm_pyro.data.DemonstrationFormatError` (``bad_value``,
    ``time_not_increasing``; ``missing_columns`` for a missing ``z`` of a 3-D model) naming
    sample ``n``."""
    if dim == 3 and z is None:
        raise DemonstrationFormatError(
            "missing_columns", f"sample {n}: no z (a 3-D model takes t, x, y, z)",
            source=STREAM)
    if dim == 2 and z is None and t_prev is not None:  # the usual sample: no dict, no loop
        try:
            tf, xf, yf = float(t), float(x), float(y)
        except (TypeError, ValueError):
            tf = math.nan  # the loop below names the bad value
        if math.isfinite(tf) and math.isfinite(xf) and math.isfinite(yf) and tf > t_prev:
            return tf, (xf, yf)
    vals = {"t": t, "x": x, "y": y} if z is None else {"t": t, "x": x, "y": y, "z": z}
    for k, v in vals.items():
        try:
            f = float(v)
        except (TypeError, ValueError):
            raise DemonstrationFormatError(
                "bad_value", f"sample {n}: {k} is not a number ({v!r})", source=STREAM) from None
        if not math.isfinite(f):
            raise DemonstrationFormatError(
                "bad_value", f"sample {n}: {k} is {f!r}, expected a finite number",
                source=STREAM)
    t = float(t)
    if t_prev is not None and not t > t_prev:
        raise DemonstrationFormatError(
            "time_not_increasing", f"sample {n}: t={t!r} does not increase (previous "
            f"t={t_prev!r})", source=STREAM)
    coords = (float(x), float(y), float(z)) if dim == 3 else (float(x), float(y))
    return t, coords


def _ref_distance(base, thmms, starts):
    """The encoder's reference distance. Offline: min(ref_distance, 10 % of the path
    length); online the length is not known yet, so 10 % of the shortest primitive's mean
    path length stands in for it."""
    lengths = []
    for thmm, start in zip(thmms, starts, strict=True):
        t, mean, _ = thmm.generate()  # the reference heading: horizontal, as offline
        lengths.append(path_length(base.decode_values(t, mean, start)[:, :2]))
    return float(min(getattr(base, "ref_distance", np.inf), 0.1 * min(lengths)))


def recognize_trajectory(recognizer: OnlineRecognizer, t, xy) -> pd.DataFrame:
    """Stream a whole recorded trajectory through ``recognizer`` (after ``reset``).

    Returns one row per sample: t, the posterior of each primitive (``p[NAME]`` columns),
    best, phase, elapsed, duration, disagreement and novel (and, with a sentence,
    ``named_tempered``: the tempered posterior of the named primitive that the rule uses).
    """
    recognizer.reset()
    rows = []
    for tk, pk in zip(np.asarray(t, dtype=np.float64), np.asarray(xy, dtype=np.float64),
                      strict=True):
        e = recognizer.update(tk, *pk)
        row = {"t": e.t}
        row.update({f"p[{k}]": v for k, v in e.probabilities.items()})
        row.update(best=e.best, phase=e.phase, elapsed=e.elapsed, duration=e.duration,
                   disagreement=e.disagreement, novel=e.novel)
        if e.named is not None:
            row["named_tempered"] = e.named_probability
        rows.append(row)
    return pd.DataFrame(rows)
