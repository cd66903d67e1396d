"""Online recognition for physical interaction: one sample in, an estimate out.

A robot coupled to a person needs, at every control step, which primitive the partner is
performing, how far along it is, the predicted rest of the path, and whether the felt motion
contradicts the spoken command. :class:`OnlineRecognizer` gives all four from a trained
:class:`~phmm_pyro.system.MotionLanguageSystem`, in constant time and memory per sample.

The package, layer by layer: :mod:`.config` (:class:`RecognizerConfig`, every option),
:mod:`.encoder` (causal invariants), :mod:`.filter` (the (primitive, duration hypothesis)
bank of tHMMs on :func:`phmm_pyro.ops.hmm.filter_step`), :mod:`.position` (where the motion
is), :mod:`.rule` (the disagreement flag), :mod:`.remainder` (the predicted rest) and
:mod:`.recognizer` (the facade).

Pipeline per sample ``(t, x, y)`` (``(t, x, y, z)`` for a 3-D model; every ``features``
option: planar heading, curvature or angular rate, the 3-D heading and elevation, or the
positions themselves, which the encoder passes through):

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
   hypothesis at once: the emissions are the tHMM's own (its Gaussians' weights on the
   sample's quadratic features, one matrix product), and the recursion is the single
   left-to-right filter step of :mod:`phmm_pyro.ops.hmm` over an array (P, J, N). The prefix likelihood is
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

from .config import RecognizerConfig
from .encoder import OnlineInvariantEncoder
from .filter import FilterBank, duration_aware_speed, duration_aware_states, duration_grid
from .plot import plot_recognition
from .position import DemoPaths, PositionModel, mean_path_length
from .recognizer import STREAM, OnlineEstimate, OnlineRecognizer, recognize_trajectory
from .remainder import predict_remainder
from .rule import DisagreementRule

__all__ = ["STREAM", "DemoPaths", "DisagreementRule", "FilterBank", "OnlineEstimate",
           "OnlineInvariantEncoder", "OnlineRecognizer", "PositionModel", "RecognizerConfig",
           "duration_aware_speed", "duration_aware_states", "duration_grid", "mean_path_length", "plot_recognition",
           "predict_remainder", "recognize_trajectory"]
