"""Baselines a practitioner would use instead of the paper's PHMM (for comparison tables).

- :class:`NearestDemonstration`: retrieve the recorded demo of the primitive whose theta is
  closest (standardised Euclidean distance) and replay it.
- :class:`DirectGMR`: per primitive, one Gaussian mixture over ``[phase, theta, features]``
  of all samples of all its demos, conditioned on ``[phase, theta]`` by GMR (a conditional
  GMM: no HMM, no adaptation); the duration comes from GMR of a mixture over
  ``[theta, duration]``. Decoded from the primitive's mean start pose like the PHMM.

Both expose ``generate(primitive, theta) -> (t, xy, duration)`` and plug into
:func:`phmm_pyro.scenarios.navigation.evaluate_baseline`.
"""

from __future__ import annotations

import numpy as np

from .data import DemonstrationSet
from .dependency import GMMDependency
from .invariants import InvariantEncoder
from .language import Vocabulary
from .library import mean_start_pose

__all__ = ["DirectGMR", "NearestDemonstration"]


def _theta(vocab, env_names, sentence, env):
    words, _ = vocab.encode(sentence)
    return np.concatenate([words, [float(env[e]) for e in env_names]])


class _Base:
    def __init__(self, dataset: DemonstrationSet, vocabulary: Vocabulary | None = None):
        self.vocabulary = vocabulary or Vocabulary.from_sentences(dataset.sentences)
        self.env_names = dataset.env_names
        self.dataset = dataset

    def theta(self, sentence, env):
        return _theta(self.vocabulary, self.env_names, sentence, env)


class NearestDemonstration(_Base):
    """Replay the demonstration of the primitive with the closest theta."""

    def __init__(self, dataset, vocabulary=None):
        super().__init__(dataset, vocabulary)
        self.demos = {p: list(dataset.by_primitive(p)) for p in dataset.primitives}
        self.thetas = {p: np.array([self.theta(d.sentence, d.env) for d in ds])
                       for p, ds in self.demos.items()}
        allt = np.concatenate(list(self.thetas.values()))
        self.scale = np.where(allt.std(0) > 1e-12, allt.std(0), 1.0)

    def generate(self, primitive, theta):
        d2 = (((self.thetas[primitive] - theta) / self.scale) ** 2).sum(1)
        demo = self.demos[primitive][int(np.argmin(d2))]
        return demo.t, demo.xy, demo.duration


class DirectGMR(_Base):
    """A conditional GMM per primitive over ``[phase, theta, features]``.

    Parameters
    ----------
    n_components : int
        Components of the trajectory mixture (per primitive).
    features : str or InvariantEncoder
    samples_per_demo : int
        Samples of each demo used for fitting (equally spaced in phase).
    rate : float
        Output sample rate (Hz).
    """

    def __init__(self, dataset, vocabulary=None, n_components: int = 12,
                 features="heading", samples_per_demo: int = 60, rate: float = 50.0,
                 reg: float = 1e-2, seed: int = 0):
        super().__init__(dataset, vocabulary)
        self.encoder = features if isinstance(features, InvariantEncoder) else \
            InvariantEncoder(features)
        self.rate = rate
        self.models, self.durations, self.starts = {}, {}, {}
        for p in dataset.primitives:
            rows, dur_rows, starts = [], [], []
            for d in dataset.by_primitive(p):
                z = self.encoder.encode(d.t, d.xy)
                th = self.theta(d.sentence, d.env)
                phase = d.t / d.t[-1]
                idx = np.linspace(0, len(d) - 1, samples_per_demo).round().astype(int)
                rows.append(np.column_stack([z.values[idx], phase[idx],
                                             np.tile(th, (len(idx), 1))]))
                dur_rows.append(np.concatenate([[d.duration], th]))
                starts.append(z.start)
            X = np.concatenate(rows)  # [speed, feature | phase, theta]
            self.models[p] = GMMDependency(n_components=n_components, reg=reg,
                                           seed=seed).fit(X[:, 2:], X[:, :2])
            D = np.array(dur_rows)
            self.durations[p] = GMMDependency(n_components=3, reg=0.1, seed=seed).fit(
                D[:, 1:], D[:, :1])
            self.starts[p] = mean_start_pose(starts)

    def generate(self, primitive, theta):
        duration = float(max(self.durations[primitive].predict(theta[None])[0, 0], 0.2))
        M = max(int(round(duration * self.rate)) + 1, 2)
        t = np.linspace(0.0, duration, M)
        q = np.column_stack([t / duration, np.tile(theta, (M, 1))])
        feats = self.models[primitive].predict(q)
        xy = self.encoder.decode(t, feats[:, 0], feats[:, 1], self.starts[primitive])
        return t, xy, duration

