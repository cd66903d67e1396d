"""From demonstrations to generated motions: a library of parametric primitives.

:func:`fit_library` encodes every demonstration invariantly, fits one tHMM per primitive in
one batched EM, adapts each to its demos (the PHMM samples of f), and fits the dependency
model (shared or per primitive). :meth:`PrimitiveLibrary.generate` turns a primitive and a
theta into a task-space trajectory, decoded from the primitive's mean start pose.

theta = [binary word vector over the vocabulary, environment features] (docs/design.md s. 6-7).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd

from ..data import DemonstrationSet
from ..dependency import theta_names
from ..errors import ConfigError, DataError
from ..invariants import InvariantEncoder, PositionEncoder, mean_start_pose
from ..language import Vocabulary
from ..models import TimeBasedHMM, fit_thmms
from ..ops.kinematics import step_speed
from ..ops.thmm import THMMParams
from ..phmm import ADAPTABLE, Parameterisation, ParametricHMM, fit_dependency
from .errors import QueryKeyError
from .query import check_env_values

__all__ = ["FrameOnAccess", "GeneratedMotion", "PrimitiveLibrary", "check_fit_inputs", "columns_frame",
           "few_demo_dataset", "fit_library", "mean_start_pose"]


def columns_frame(columns: Mapping[str, np.ndarray]) -> pd.DataFrame:
    """The DataFrame of equal-length float columns, in their order (one float64 block)."""
    return pd.DataFrame(np.column_stack(list(columns.values())), columns=list(columns))


class FrameOnAccess:
    """``trajectory``: a class's ``columns`` as a DataFrame, built once on first access
    (generation itself never builds one)."""

    @property
    def trajectory(self) -> pd.DataFrame:
        """Columns t, x, y[, z], speed and the encoder's features (built once, on access)."""
        frame = self.__dict__.get("_frame")
        if frame is None:
            frame = self.__dict__["_frame"] = columns_frame(self.columns)
        return frame


@dataclass
class GeneratedMotion(FrameOnAccess):
    """A generated motion in task space.

    ``columns`` maps t, x, y (and z for 3-D motions), speed and the encoder's other
    features to arrays (T,); ``trajectory`` is the same as a DataFrame, built on first
    access (generation itself never builds one). ``parameterisation`` holds the tHMM
    parameters used and the extrapolation flags.
    """

    primitive: str
    columns: dict
    duration: float
    parameterisation: Parameterisation
    index: int = 0  # this motion's query in ``parameterisation`` (batched generation)

    @property
    def xy(self) -> np.ndarray:
        return np.column_stack([self.columns["x"], self.columns["y"]])

    @property
    def positions(self) -> np.ndarray:
        """(T, D): x, y and, for 3-D motions, z."""
        return np.column_stack([self.columns[c] for c in "xyz" if c in self.columns])

    @property
    def extrapolated(self) -> list:
        return self.parameterisation.extrapolated[self.index]


class PrimitiveLibrary:
    """Parametric primitives sharing one vocabulary, environment and invariant encoder."""

    def __init__(self, phmms: Mapping[str, ParametricHMM], encoder: InvariantEncoder,
                 vocabulary: Vocabulary, env_names: Sequence[str], starts: Mapping,
                 dependency_kind: str, sharing: str, holdout: Sequence[str], dim: int = 2):
        self.phmms = dict(phmms)
        self.dim = int(dim)  # of the task-space positions (2 or 3)
        self.encoder = encoder
        self.vocabulary = vocabulary
        self.env_names = tuple(env_names)
        self.starts = {k: np.asarray(v, dtype=np.float64) for k, v in starts.items()}
        self.dependency_kind = dependency_kind
        self.sharing = sharing
        self.holdout = tuple(holdout)

    @property
    def primitives(self) -> tuple:
        return tuple(self.phmms)

    @property
    def theta_names(self) -> list[str]:
        return theta_names(self.vocabulary.words, self.env_names)

    def theta(self, sentence: str, env: Mapping[str, float]) -> tuple[np.ndarray, list[str]]:
        """theta for a sentence and environment, and the sentence's unknown words (the
        environment checked by :func:`~phmm_pyro.system.query.check_env_values`)."""
        env = check_env_values(env, self.env_names)
        words, unknown = self.vocabulary.encode(sentence)
        vals = np.array([env[e] for e in self.env_names])
        return np.concatenate([words, vals]), unknown

    def index_of(self, name: str) -> int:
        try:
            return self.theta_names.index(name)
        except ValueError:
            raise QueryKeyError(f"no theta component {name!r}; have {self.theta_names}") from None

    def generate(self, primitive: str, theta, given=None, duration=None) -> GeneratedMotion:
        """Generate ``primitive`` for one theta (P,); ``given``: known components only."""
        return self.generate_many(primitive, np.asarray(theta)[None], given, duration)[0]

    def generate_many(self, primitive: str, thetas, given=None,
                      duration=None) -> list[GeneratedMotion]:
        """Generate ``primitive`` for many thetas (Q, P), parameterised in one batch."""
        if primitive not in self.phmms:
            raise QueryKeyError(f"unknown primitive {primitive!r}; have {list(self.phmms)}")
        phmm = self.phmms[primitive]
        par = phmm.parameters(thetas, given)
        # On the CPU the tHMM's GMR over time reads NumPy views of the parameters.
        cpu = phmm.device.type == "cpu"
        arrays = THMMParams(*(a.detach().numpy() for a in par.params)) if cpu else None
        out = []
        for q in range(par.params.trans.shape[0]):
            t, mean, _ = phmm.thmm.generate(duration=duration, params=arrays.index(q) if cpu
                                            else par.params.index(q))
            pos = self.encoder.decode_values(t, mean, self.starts[primitive])
            cols = {"t": t, **dict(zip("xyz", pos.T, strict=False))}
            names = self.encoder.value_names(self.dim)
            if "speed" not in names:
                step = step_speed(t, pos)
                cols["speed"] = np.append(step, 0.0)
            for j, name in enumerate(names):
                cols.setdefault(name, mean[:, j])
            out.append(GeneratedMotion(primitive, cols, float(t[-1]), par, q))
        return out


def few_demo_dataset(dataset: DemonstrationSet, primitive: str, n_demos: int = 3,
                     sentence: str | None = None, env: Mapping[str, float] | None = None
                     ) -> DemonstrationSet:
    """The few-demo protocol: ``primitive`` keeps only its first ``n_demos`` demonstrations
    described by ``sentence`` (default: the primitive's plain name, no modifier) in ``env``
    (default: any); every other primitive keeps all its demonstrations. A primitive taught
    this way gets the effect of the other words and of the environment from the shared
    dependency model only (hold it out of it)."""
    if primitive not in dataset.primitives:
        raise ConfigError(f"unknown primitive {primitive!r}; have {list(dataset.primitives)}")
    if n_demos < 1:
        raise ConfigError(f"n_demos must be >= 1, got {n_demos}")
    sentence = primitive if sentence is None else sentence
    env = dict(env or {})

    def match(d):
        return d.sentence == sentence and all(
            np.isclose(d.env.get(k, np.nan), float(v)) for k, v in env.items())

    kept = [d for d in dataset.by_primitive(primitive) if match(d)][:n_demos]
    if len(kept) < n_demos:
        raise DataError(f"{primitive!r} has {len(kept)} demonstrations described as "
                         f"{sentence!r} with environment {env}, fewer than n_demos={n_demos}")
    return DemonstrationSet([d for d in dataset if d.primitive != primitive] + kept)


def fit_library(dataset: DemonstrationSet, features: str | InvariantEncoder = "heading",
                n_states: int = 8, time_axis: str = "phase", dependency="gmm",
                sharing: str = "shared",
                holdout: Sequence[str] = (), adapt: Sequence[str] = ADAPTABLE,
                encoder_kwargs: Mapping | None = None, thmm_kwargs: Mapping | None = None,
                phmm_kwargs: Mapping | None = None, dependency_kwargs: Mapping | None = None,
                vocabulary: Vocabulary | None = None,
                thmms: Mapping[str, TimeBasedHMM] | None = None) -> PrimitiveLibrary:
    """Fit the whole motion side of the system from demonstrations.

    ``features`` is a feature name or a configured :class:`InvariantEncoder`;
    ``dependency`` a model name (``gmm_groups``, ``gmm``, ``linear``, ``none``; see
    :func:`~phmm_pyro.dependency.make_dependency`) or a factory returning a new
    unfitted dependency model (e.g. a ``functools.partial`` from a config).
    ``phmm_kwargs`` go to every :class:`~phmm_pyro.phmm.ParametricHMM` (e.g.
    ``parametrisation``, ``theta_words``, ``relevance``). ``thmms``: tHMMs already fitted on
    this dataset with these features (e.g. reused across an ablation of the dependency
    model); by default they are fitted here.
    """
    if isinstance(features, InvariantEncoder | PositionEncoder):
        if encoder_kwargs:
            raise TypeError("pass encoder settings in the encoder, not encoder_kwargs")
        encoder = features
    elif features == "position":
        encoder = PositionEncoder(**(encoder_kwargs or {}))
    else:
        encoder = InvariantEncoder(features=features, **(encoder_kwargs or {}))
    if hasattr(encoder, "fit_reference"):  # reference="task": the demos' mean start heading
        encoder = encoder.fit_reference([(d.t, d.pos) for d in dataset])
    vocabulary = vocabulary or Vocabulary.from_sentences(dataset.sentences)
    seqs, thetas, starts = {}, {}, {}
    for name in dataset.primitives:
        demos = dataset.by_primitive(name)
        s, th, st = [], [], []
        for d in demos:
            z = encoder.encode(d.t, d.pos)
            s.append(np.column_stack([d.t, z.values]))
            words, _ = vocabulary.encode(d.sentence)
            th.append(np.concatenate([words, [d.env[e] for e in dataset.env_names]]))
            st.append(z.start)
        seqs[name], thetas[name] = s, np.array(th)
        starts[name] = encoder.mean_start(st)
    if thmms is None:
        template = TimeBasedHMM(n_states=n_states, time_axis=time_axis, **(thmm_kwargs or {}))
        thmms = fit_thmms(seqs, template=template)
    else:
        missing = [n for n in dataset.primitives if n not in thmms]
        if missing:
            raise ValueError(f"thmms has no model for primitive(s) {missing}")
    names = theta_names(vocabulary.words, dataset.env_names)
    phmm_kwargs = dict(phmm_kwargs or {})
    # A gain on the lateral slope, tan(heading), means something for headings only.
    phmm_kwargs.setdefault("signed_gain", "slope" if encoder.features == "heading" else "scale")
    if phmm_kwargs.get("parametrisation") == "effects":
        # the effect coordinates follow what each feature means, as the encoder declares it
        phmm_kwargs.setdefault("kinds", list(encoder.kinds(dataset.dim)))
    phmms = {}
    for name in dataset.primitives:
        p = ParametricHMM(thmms[name], adapt=adapt, theta_names=names, **phmm_kwargs)
        phmms[name] = p.fit_samples(seqs[name], thetas[name])
    fit_dependency(phmms, dependency, sharing, holdout, **(dependency_kwargs or {}))
    kind = next(iter(phmms.values())).dependency.kind
    return PrimitiveLibrary(phmms, encoder, vocabulary, dataset.env_names, starts, kind,
                            sharing, holdout, dim=dataset.dim)


def check_fit_inputs(dataset, holdout: Sequence[str] = (), sharing: str = "shared") -> None:
    """What :meth:`MotionLanguageSystem.fit` checks before any fitting: a dataset with at
    least one primitive, and held-out names that are its primitives (with the nearest
    name suggested for a misspelt one)."""
    import difflib

    if not isinstance(dataset, DemonstrationSet):
        raise TypeError(f"expected a DemonstrationSet, got {type(dataset).__name__}")
    prims = list(dataset.primitives)
    if not prims:
        raise DataError("the dataset has no primitive (no demonstrations to learn from)")
    if isinstance(holdout, str) or not all(isinstance(h, str) for h in holdout):
        raise ConfigError(f"holdout must be a list of primitive names, got {holdout!r}")
    for h in holdout:
        if h not in prims:
            near = difflib.get_close_matches(h, prims, n=1)
            hint = f"; did you mean {near[0]!r}?" if near else f"; have {prims}"
            raise ConfigError(f"holdout names an unknown primitive {h!r}{hint}")
    if sharing not in ("shared", "per_primitive"):
        raise ConfigError(f"sharing must be 'shared' or 'per_primitive', got {sharing!r}")
    if sharing == "shared" and set(prims) <= set(holdout):
        raise ConfigError("every primitive is held out; nothing to fit the shared model on")
