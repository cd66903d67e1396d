"""The predicted rest of a motion being recognised online.

GMR over the future time axis (:func:`~phmm_pyro.ops.gaussian.gmr` with per-step component
weights): each future step's state weights are the filtered state distribution propagated
through the transitions (:func:`~phmm_pyro.ops.hmm.filter_step` without evidence), times the
state's time density; the PHMM is parameterised for the sentence (or, without one, the
primitive's training sentence with the largest evidence) and the environment, over the rest
of that PHMM's own duration; decoded from the current smoothed pose.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import torch

from ..invariants import decode
from ..ops.backend import logsumexp
from ..ops.chain import remaining_steps, stay_of
from ..ops.gaussian import gmr
from ..ops.hmm import filter_step

__all__ = ["predict_remainder", "remainder_models"]


def remainder_models(rec, prim, use_sentence=True):
    """(parameters, expected duration) of ``prim``'s PHMM for each candidate sentence
    (cached on the recognizer)."""
    phmm = rec.library.phmms[prim]
    if use_sentence and rec.sentence is not None and rec.named == prim:
        sentences = [rec.sentence]
    else:
        sentences = sorted(set(rec.system.training_sentences.get(prim, [prim])))
    out = []
    for s in sentences:
        key = (prim, s)
        if key not in rec._remainder_models:
            theta, _ = rec.library.theta(s, rec.env)
            par = phmm.parameters(theta).params.index(0)
            rec._remainder_models[key] = (par, phmm.thmm.expected_duration(par))
        out.append(rec._remainder_models[key])
    return out


def _propagate(g, stay, n_future, weighting):
    """State weights (n_future + 1, N) of the future steps from the filtered state g."""
    N = len(g)
    if weighting == "reachable":
        # A left-to-right chain never returns: state i can still be visited with the
        # probability that the filtered state is i or before it.
        return np.broadcast_to(np.cumsum(g), (n_future + 1, N))
    if weighting != "propagate":
        raise ValueError(f"weighting must be 'reachable' or 'propagate', got {weighting!r}")
    log_stay = np.log(stay)
    log_stay[-1] = 0.0  # the end: rest in the last state
    log_move = np.log1p(-stay[:-1])
    no_evidence = np.zeros(N)
    with np.errstate(divide="ignore"):
        la = np.log(g)
    out = [la]
    for _ in range(n_future):
        la = filter_step(la, log_stay, log_move, no_evidence)
        out.append(la)
    return np.exp(np.stack(out))


def predict_remainder(rec, primitive=None, weighting="propagate", model="phmm",
                      use_sentence=True) -> pd.DataFrame:
    """The predicted rest of the motion from the current sample to its end.

    ``primitive`` defaults to the one the sentence names while the motion agrees with it
    (no disagreement flag), otherwise the most probable one. ``model="phmm"``: the PHMM
    parameterised for the sentence's words (``use_sentence`` and the sentence names this
    primitive) or else for the primitive's training sentence whose duration fits the motion
    best, and the environment; ``"thmm"``: lambda_bar. ``weighting``: ``"propagate"`` (the
    filtered state pushed through the transitions) or ``"reachable"`` (states not yet left).
    Returns a DataFrame with columns t (absolute, starting at the current sample), x, y
    (and z for a 3-D model), speed and the invariant feature(s) (3-D: and the elevation),
    like ``generate``'s; with ``features=position`` t and the coordinates.
    """
    est = rec.estimate
    if est is None:
        raise RuntimeError("no sample yet; call update first")
    if primitive is None:
        # The spoken command decides while the motion agrees with it; else the motion.
        agree = rec.named is not None and not est.disagreement
        primitive = rec.named if agree else est.best
    prim = primitive
    p = rec.primitives.index(prim)
    trel = est.t - rec._t0
    dt0 = float(rec._dt0[p])
    alpha = rec.log_alpha(prim)  # (J, N), the position evidence weighs the hypotheses too
    L = logsumexp(alpha, -1)
    if model == "phmm":
        cands = remainder_models(rec, prim, use_sentence)
    elif model == "thmm":
        thmm = rec.library.phmms[prim].thmm
        cands = [(rec.library.phmms[prim].lambda_bar, thmm.expected_duration())]
    else:
        raise ValueError(f"model must be 'phmm' or 'thmm', got {model!r}")
    if rec.time_axis == "phase":
        # Duration: each candidate PHMM's expected duration D_s is a prior on the
        # hypotheses (log-normal, width duration_bandwidth); the tempered prefix likelihood
        # (see DisagreementRule) weighs them; the candidate (adverb) with the largest
        # evidence is used. The untempered posterior is overconfident about T.
        beta = dt0 / rec.rule.correlation_time
        lg = np.log(rec.durations_)
        best = None
        for par_s, dur_s in cands:
            lp = -0.5 * ((lg - math.log(dur_s)) / rec.config.duration_bandwidth) ** 2
            lp = lp - logsumexp(lp, 0)
            joint = beta * L + lp
            ev = float(logsumexp(joint, 0))
            if best is None or ev > best[0]:
                best = (ev, par_s, np.exp(joint - ev))
        _, par, wj = best
        # Where we are: the phase under the duration posterior. How long the rest takes:
        # the chosen PHMM's own duration, whose speeds and time axis belong together, so
        # that the predicted path has that model's geometry wherever T was misjudged.
        phase = float(wj @ np.minimum(trel / rec.durations_, 1.0))
        par_duration = [d for q, d in cands if q is par][0]
        duration = trel + (1.0 - phase) * par_duration
        # The filtered state given each hypothesis, weighted by the duration posterior.
        g = wj @ np.exp(alpha - L[:, None])
    else:
        g = np.exp(alpha[0] - L[0])
        duration = trel + float(g @ remaining_steps(rec._stay[p])) * dt0
        par = min(cands, key=lambda c: abs(math.log(c[1] / duration)))[0]
    n_future = max(int(round((duration - trel) / dt0)), 0)
    tk = trel + dt0 * np.arange(n_future + 1)
    if rec.time_axis == "phase":
        tau = phase + (1.0 - phase) * (tk - trel) / max(duration - trel, dt0)
    else:
        tau = tk
    par = par.to("cpu")
    N, K, D = par.means.shape
    preds = _propagate(g, stay_of(par.trans).detach().numpy().copy(), n_future, weighting)
    w = torch.as_tensor(np.ascontiguousarray(preds))[:, :, None] * par.weights[None]
    res = gmr(w.reshape(len(tk), N * K), par.means.reshape(N * K, D),
              par.covs.reshape(N * K, D, D), [0], list(range(1, D)),
              torch.as_tensor(tau, dtype=par.means.dtype)[:, None], with_cov=False)
    mean = res.mean.detach().numpy().copy()
    mean[0] = rec.encoder.values  # from where the motion is now, as it is now
    t_abs = rec._t0 + tk
    enc = rec.library.encoder
    kind = enc.features
    cols = ["x", "y", "z"][:rec.dim]
    if kind == "position":  # the features are the positions (decoding is the identity)
        return pd.DataFrame({"t": t_abs, **{c: mean[:, i] for i, c in enumerate(cols)}})
    speed, feature = mean[:, 0], mean[:, 1]
    pos = rec.encoder.position
    if kind == "heading":
        phi0 = rec.encoder.reference
        if phi0 is None:
            phi0 = float(rec.library.starts[prim][-1])
    else:
        phi0 = rec.encoder.heading if rec.encoder.heading is not None else float(
            rec.library.starts[prim][-1])
    elevation = mean[:, 2] if rec.dim == 3 else None
    if len(t_abs) == 1:
        xy = pos[None]
    else:
        xy = decode(t_abs, speed, feature, kind, (*pos, phi0), elevation)
    extra = {} if elevation is None else {"elevation": elevation}
    return pd.DataFrame({"t": t_abs, **{c: xy[:, i] for i, c in enumerate(cols)},
                         "speed": speed, kind: feature, **extra})
