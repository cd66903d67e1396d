"""The trained system: sentence + environment -> trajectory, trajectory -> sentence.

:class:`MotionLanguageSystem` bundles the primitive library (invariant encoder, tHMMs,
PHMMs, dependency model), the motion-language model and the bigram model, and delegates:
queries to :class:`~phmm_pyro.system.query.QueryParser`, the limits to
:mod:`~phmm_pyro.system.policy`, motions to
:class:`~phmm_pyro.system.library.PrimitiveLibrary`, description to
:func:`~phmm_pyro.describe.describe_motion` and the model file to
:mod:`phmm_pyro.io.model_file` (:meth:`~MotionLanguageSystem.save`,
:meth:`~MotionLanguageSystem.load`).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from ..data import DemonstrationSet
from ..describe import Description, describe_motion
from ..errors import ConfigError, QueryError
from ..io.model_file import SystemState, load_system, save_system
from ..language import BigramModel, make_language_model
from ..language.motion_language import Recognition
from .errors import GenerationError, QueryKeyError, QueryTypeError
from .library import FrameOnAccess, PrimitiveLibrary, check_fit_inputs, fit_library
from .novelty import NoveltyModel, calibrate_novelty, novelty_from_summary, query_novelty, refused
from .policy import (
    GenerationPolicy,
    bound_motion,
    clear_obstacles,
    demonstration_summary,
    demos_clear_of,
    invariant_columns,
    nearest_demos,
    path_invariants,
)
from .query import (
    PreparedQuery,
    QueryParser,
    check_env_window,
    check_trajectory,
    recognize_sentence,
    stored_teaching_gap,
)
from .uncertainty import with_env_calibration
from .units import UNIT, Units

__all__ = ["GenerationResult", "MotionLanguageSystem"]


@dataclass
class GenerationResult(FrameOnAccess):
    """The answer to "sentence + environment -> trajectory".

    Attributes
    ----------
    primitive : str
        The motion primitive the sentence names.
    probability : float
        Its posterior probability under the motion-language model.
    duration : float
        Seconds.
    unknown_words : tuple of str
        Words of the sentence outside the vocabulary (ignored).
    trajectory : DataFrame
        Columns t, x, y, speed (m/s, >= 0), curvature (1/m) (3-D models: t, x, y, z,
        speed), built on first access from ``columns`` (the same arrays, name -> (T,)),
        so generation builds no DataFrame unless one is asked for. Speed and curvature are
        the generated invariants (curvature = d heading / d arc length while moving, 0 at
        rest), not derivatives of the decoded path (except for a path moved clear of an
        obstacle, or position features: first differences).
    theta : ndarray
        The parameter vector used (word vector, environment features after clamping).
    extrapolated : list of str
        Components of theta outside their training range (as asked, before clamping).
    recognition : Recognition
        All primitives ranked.
    clamped : dict
        Feature -> (asked, used) for each environment feature clamped to the
        extrapolation limit.
    ambiguous : bool
        The best primitive's probability is below ``min_probability``, or the sentence
        names more than one primitive (``ambiguity`` says which).
    ambiguity : str or None
    warnings : list of str
        One line per flag (ambiguity, clamp, speed limit, obstacle correction,
        extrapolation); empty when the query was honoured as asked within the training range.
    """

    primitive: str
    probability: float
    duration: float
    unknown_words: tuple
    columns: dict = field(repr=False)
    theta: np.ndarray
    extrapolated: list
    recognition: Recognition = field(repr=False)
    clamped: dict = field(default_factory=dict)
    ambiguous: bool = False
    ambiguity: str | None = None
    warnings: list = field(default_factory=list)

    @property
    def positions(self) -> np.ndarray:
        """(T, D): x, y and, for 3-D models, z (no DataFrame built)."""
        return np.column_stack([self.columns[c] for c in "xyz" if c in self.columns])

    @property
    def novelty(self) -> tuple:
        """Why the query is unlike everything taught (the novelty flag): an ambiguous
        sentence or a feature clamped beyond the extrapolation limit, as flagged above
        (:func:`~phmm_pyro.system.novelty.query_novelty`; ``strict`` refuses both)."""
        return query_novelty(self.ambiguity, self.clamped)

    @property
    def novel(self) -> bool:
        return bool(self.novelty)


def motion_result(system, q: PreparedQuery, motion, obstacles) -> GenerationResult:
    """The :class:`GenerationResult` of a generated ``motion`` for query ``q``: kinematic
    columns, the policy's bounds, teaching gaps, obstacles cleared, in the user's units."""
    col = motion.columns
    enc = system.library.encoder
    moving_fraction = float(getattr(enc, "moving_fraction", 0.2))
    t = col["t"]
    cols = ["x", "y", "z"] if "z" in col else ["x", "y"]
    pos = np.column_stack([col[c] for c in cols])
    planar = len(cols) == 2
    if planar and enc.features in ("heading", "curvature", "angular_rate"):
        speed, curv = invariant_columns(t, col["speed"], col[enc.features], enc.features,
                                        moving_fraction)
    elif planar:
        speed, curv = path_invariants(t, pos, moving_fraction)
    else:
        speed, curv = np.clip(col["speed"], 0.0, None), None
    warnings, strict, prim = list(q.warnings), q.strict, motion.primitive
    gap = stored_teaching_gap(prim, system.demos.get(prim, []), system.env_names)
    if gap is not None:  # "the box was never varied for this primitive"
        warnings.extend(gap.query_warnings(q.env))
    stats = system.demo_stats.get(prim)
    if stats is not None:
        t, pos, speed, curv = bound_motion(system.policy, prim, stats, t, pos, speed, curv,
                                           warnings, strict)
    if obstacles is None and planar and system.avoids_obstacles(prim):
        obstacles = system.scene_obstacles(q.env)
    if obstacles and planar:
        new_pos, moved = clear_obstacles(pos, system.units.obstacles(obstacles),  # model's
                                         system.policy.obstacle_margin)
        moved *= system.units.length  # in the user's units
        if moved > 0:
            if strict:
                raise GenerationError(f"strict: the motion passes through an obstacle "
                                      f"(it would have to move {moved:.3g})")
            warnings.append(f"path moved by up to {moved:.3g} to clear the obstacles")
            pos = new_pos
            speed, curv = path_invariants(t, pos, moving_fraction)
    data = {"t": t, **dict(zip(cols, pos.T, strict=True)), "speed": speed}
    if curv is not None:
        data["curvature"] = curv
    recog = q.recognition
    prob = float(recog.probabilities[recog.symbols.index(prim)])
    data = system.units.columns(data)  # back to the user's units
    return GenerationResult(prim, prob, float(data["t"][-1]), q.unknown, data, q.theta,
                            list(q.extrapolated), recog, dict(q.clamped),
                            q.ambiguity is not None, q.ambiguity, warnings)


class MotionLanguageSystem:
    """The whole trained pipeline (usable without Hydra)."""

    env_posterior = None  #: EnvCalibration of describe(uncertainty=True), or None
    def __init__(self, library: PrimitiveLibrary, language_model, bigram: BigramModel,
                 training_sentences: Mapping[str, Sequence[str]], config: Mapping | None = None,
                 env_ranges: Mapping[str, tuple] | None = None,
                 demo_stats: Mapping[str, Mapping] | None = None,
                 demos: Mapping[str, Sequence] | None = None,
                 policy: GenerationPolicy | None = None,
                 obstacles: Callable[[Mapping[str, float]], Sequence] | None = None,
                 novelty: NoveltyModel | None = None, units: Units = UNIT):
        self.library = library
        self.units = units  #: user units per model unit (README, "Units"; inputs, outputs)
        self.language_model = language_model
        self.bigram = bigram
        self.training_sentences = {k: list(v) for k, v in training_sentences.items()}
        self.config = dict(config or {})
        self.env_ranges = dict(env_ranges or {})
        self.demo_stats = {k: dict(v) for k, v in (demo_stats or {}).items()}
        self.demos = {k: list(v) for k, v in (demos or {}).items()}
        #: what generation refuses, bounds and flags (a :class:`GenerationPolicy`)
        self.policy = policy or GenerationPolicy()
        #: env -> obstacles ``(x_min, y_min, x_max, y_max)`` generated paths must clear
        #: (e.g. a scenario's ``obstacles``; not saved in the model file); None: none
        self.obstacles = obstacles
        self.novelty = novelty or novelty_from_summary(self.demo_stats, self.demos, library.dim)
        self._parser = None

    # Training ---------------------------------------------------------------------------------
    @classmethod
    def fit(cls, dataset: DemonstrationSet, features="heading", n_states: int = 8,
            time_axis: str = "phase", dependency="gmm", sharing: str = "shared",
            holdout: Sequence[str] = (), language="latent",
            dependency_kwargs: Mapping | None = None, language_kwargs: Mapping | None = None,
            thmm_kwargs: Mapping | None = None, phmm_kwargs: Mapping | None = None,
            config: Mapping | None = None,
            obstacles: Callable[[Mapping[str, float]], Sequence] | None = None,
            env_calibration: bool | Mapping = False) -> MotionLanguageSystem:
        """Train every component from demonstrations.

        ``features``: a feature name or an :class:`~phmm_pyro.invariants.InvariantEncoder`;
        ``dependency`` and ``language``: a name or a factory of a new unfitted model;
        ``obstacles``: the scene's obstacles (:attr:`obstacles`, e.g. a scenario's
        ``obstacles``). ``thmm_kwargs={"device": ...}`` puts the models on a device.
        ``env_calibration``: see :func:`~phmm_pyro.system.uncertainty.with_env_calibration`.
        """
        check_fit_inputs(dataset, holdout, sharing)
        dataset = (units := Units.of(dataset)).dataset(dataset)  # README, "Units"
        lib = fit_library(dataset, features=features, n_states=n_states, time_axis=time_axis,
                          dependency=dependency, sharing=sharing, holdout=holdout,
                          thmm_kwargs=thmm_kwargs, phmm_kwargs=phmm_kwargs,
                          dependency_kwargs=dependency_kwargs)
        lm = (make_language_model(language, **(language_kwargs or {})) if isinstance(
            language, str) else language()).fit([d.primitive for d in dataset],
                                                dataset.sentences)
        bigram = BigramModel().fit(dataset.sentences)
        sentences = {p: [d.sentence for d in dataset.by_primitive(p)]
                     for p in dataset.primitives}
        ranges = {e: (min(d.env[e] for d in dataset), max(d.env[e] for d in dataset))
                  for e in dataset.env_names}
        stats, demos = demonstration_summary(dataset, lib.encoder)
        novelty = calibrate_novelty(dataset, lib.encoder, dict(  # the novelty flag's folds
            thmm_kwargs or {}, n_states=n_states, time_axis=time_axis))
        return with_env_calibration(cls(lib, lm, bigram, sentences, config, ranges, stats,
                                        demos, obstacles=obstacles, novelty=novelty,
                                        units=units), dataset, env_calibration)

    @property
    def primitives(self) -> tuple:
        return self.library.primitives

    @property
    def env_names(self) -> tuple:
        return self.library.env_names

    @property
    def device(self):
        """The torch device of the models' tensors (that of the first primitive's tHMM)."""
        return next(iter(self.library.phmms.values())).thmm.params_.means.device

    @property
    def query_parser(self) -> QueryParser:
        """The tables queries are prepared from, built on first use from the fit (the
        vocabulary, the environment ranges and the training sentences, which a trained
        system does not change)."""
        if self._parser is None:
            self._parser = QueryParser(self.library.vocabulary, self.env_names,
                                       self.env_ranges, self.training_sentences,
                                       getattr(self.language_model, "modifiers_", ()))
        return self._parser

    # Sentence -> motion -----------------------------------------------------------------------
    def generate(self, sentence: str, env: Mapping[str, float] | None = None,
                 primitive: str | None = None, strict: bool | None = None,
                 obstacles: Sequence | None = None) -> GenerationResult:
        """Choose the primitive the sentence names and generate its trajectory for ``env``.

        The motion is held to :attr:`policy` (README, "What generate refuses"): features
        beyond the extrapolation limit are clamped, the peak speed is limited, duration and
        path length must stay near the demonstrations', the path is pushed clear of
        ``obstacles`` (default: :attr:`obstacles` of ``env``), and ambiguous sentences are
        flagged. Every flag is in the result's ``warnings``; ``strict`` (default
        ``policy.strict``) raises instead.

        Raises ``TypeError`` / ``ValueError`` for non-text, empty or wordless sentences and
        for missing, unknown, non-numeric or non-finite environment features;
        :class:`~phmm_pyro.system.AmbiguousQueryError` for a sentence of stop-words only;
        :class:`~phmm_pyro.system.GenerationError` for a motion that cannot be honoured.
        """
        q = self._prepare(sentence, env, primitive, strict)
        motion = self.library.generate(q.primitive, q.theta)
        return self._result(q, motion, obstacles)

    def generate_batch(self, queries: Sequence[tuple[str, Mapping[str, float]]],
                       strict: bool | None = None) -> list:
        """Many ``(sentence, env)`` queries; each primitive's parameters in one batch.

        Same policy as :meth:`generate`; the first refused query raises."""
        prepared = [self._prepare(sentence, env, None, strict) for sentence, env in queries]
        out = [None] * len(prepared)
        by_prim = {}
        for i, q in enumerate(prepared):
            by_prim.setdefault(q.primitive, []).append(i)
        for prim, idx in by_prim.items():
            motions = self.library.generate_many(prim, np.array([prepared[i].theta
                                                                 for i in idx]))
            for i, motion in zip(idx, motions, strict=True):
                out[i] = self._result(prepared[i], motion, None)
        return out

    def ambiguity(self, sentence: str, recognition: Recognition | None = None) -> str | None:
        """Why a sentence is ambiguous, or None (see
        :meth:`~phmm_pyro.system.query.QueryParser.ambiguity`); raises
        :class:`~phmm_pyro.system.AmbiguousQueryError` for a sentence whose known words
        are all stop-words."""
        recog = recognition or recognize_sentence(self.language_model, sentence)
        return self.query_parser.ambiguity(sentence, recog, self.policy.min_probability)

    def _prepare(self, sentence, env, primitive, strict) -> PreparedQuery:
        strict = self.policy.strict if strict is None else strict
        if not isinstance(strict, bool):
            raise QueryTypeError(f"strict must be True or False, got {strict!r}")
        parser = self.query_parser
        env = parser.check_env(env)
        recog = recognize_sentence(self.language_model, sentence)
        if primitive is not None and primitive not in self.library.phmms:
            raise QueryKeyError(f"unknown primitive {primitive!r}; have {list(self.primitives)}")
        return parser.prepare(sentence, env, recog, primitive, self.policy, strict)

    def _result(self, q: PreparedQuery, motion, obstacles) -> GenerationResult:
        return motion_result(self, q, motion, obstacles)

    def scene_obstacles(self, env: Mapping[str, float]) -> list:
        """Obstacles of the scene ``env`` (:attr:`obstacles`); empty when none is set."""
        return [] if self.obstacles is None else list(self.obstacles(env))

    def nearest_demos(self, primitive: str, theta, k: int = 5) -> list[np.ndarray]:
        """Paths (thinned, (n, 2)) of the ``k`` demonstrations of ``primitive`` nearest to
        ``theta`` (distance over theta's components, each scaled by its spread in the
        primitive's demonstrations), nearest first; empty if none were stored."""
        return self.units.positions(nearest_demos(
            self.demos.get(primitive, []), getattr(self.library.phmms[primitive], "theta_",
                                                   None), theta, len(self.library.vocabulary), k))

    def demo_statistics(self, primitive: str, model_units: bool = False) -> dict:
        """``primitive``'s stored demo statistics (``duration`` and ``path_length`` (min, max),
        ``peak_speed``, ``durations`` per demo; user's units or ``model_units``), or ``{}``."""
        return self.units.statistics(self.demo_stats.get(primitive) or {}, model_units)

    def demo_paths(self, primitive: str, model_units: bool = False) -> list:
        """``primitive``'s stored demonstrations, ``[(env values (E,), positions (n, D))]``
        (thinned uniformly in time; the user's units or ``model_units``); ``[]`` if none."""
        return self.units.paths(self.demos.get(primitive) or [], model_units)

    def avoids_obstacles(self, primitive: str) -> bool:
        """Whether every stored demonstration of ``primitive`` keeps clear of the
        obstacles of its own scene (:attr:`obstacles`): only then are its generated paths
        pushed clear (a straight line taught through the box is left alone)."""
        if self.obstacles is None:
            return False
        key = (primitive, id(self.obstacles))
        cache = self.__dict__.setdefault("_avoids", {})
        if key not in cache:
            cache[key] = demos_clear_of(self.demos.get(primitive, []), self.env_names,
                                        self.units.scene(self.obstacles))
        return cache[key]

    # Motion -> sentence -----------------------------------------------------------------------
    def describe(self, trajectory, env: Mapping[str, float] | None = None,
                 unknown: Mapping[str, Sequence[float]] | None = None,
                 uncertainty: bool = False,
                 temperature: float | Mapping[str, float] | None = None,
                 num_samples: int = 100, seed: int = 0, strict: bool = False) -> Description:
        """Primitive, estimated theta and a sentence for an observed trajectory.

        ``trajectory``: a DataFrame with columns t, x, y (and z for a 3-D model), or a tuple
        ``(t, positions)``.
        Environment features not in ``env`` are estimated by maximum likelihood over
        ``unknown[name]`` (default: 25 values over the training range widened by 25 %).
        ``uncertainty=True``: their posterior (``Description.env_posterior``: MAP, mean and
        90 % interval per feature, and the method) at each feature's calibrated temperature
        :attr:`env_posterior` (or ``temperature``: one number, or feature -> number):
        :func:`phmm_pyro.describe.describe_motion`.
        ``strict=True`` refuses a novel motion (:mod:`phmm_pyro.system.novelty`).
        """
        if isinstance(trajectory, pd.DataFrame):
            pos_cols = ["x", "y", "z"][: self.library.dim]
            missing = [c for c in ("t", *pos_cols) if c not in trajectory.columns]
            if missing:
                raise QueryError(f"trajectory is missing column(s) {missing}")
            t = trajectory["t"].to_numpy(np.float64)
            xy = trajectory[pos_cols].to_numpy(np.float64)
        else:
            t, xy = trajectory
        t, xy = self.units.trajectory(*check_trajectory(t, xy, self.library.dim))  # model's
        env = self.query_parser.check_env(env, require_all=False)
        check_env_window(env, self.env_ranges, self.policy.extrapolation_limit, "describe")
        grids = dict(unknown or {})
        for name in self.env_names:
            if name not in env and name not in grids:
                lo, hi = self.env_ranges.get(name, (0.0, 1.0))
                pad = 0.25 * (hi - lo)
                grids[name] = np.linspace(lo - pad, hi + pad, 25)
        return refused(describe_motion(self.library, self.language_model, self.bigram, t, xy,
                                       env=env, unknown=grids,
                                       training_sentences=self.training_sentences,
                                       uncertainty=uncertainty, temperature=temperature,
                                       num_samples=num_samples, seed=seed,
                                       calibration=self.env_posterior,
                                       novelty=self.novelty), strict)

    # Files ------------------------------------------------------------------------------------
    def save(self, path: str | os.PathLike) -> Path:
        """Write the model file atomically (:func:`phmm_pyro.io.model_file.save_system`)."""
        return save_system(self, path)

    @classmethod
    def load(cls, path: str | os.PathLike, device="cpu",
             obstacles: Callable[[Mapping[str, float]], Sequence] | None = None
             ) -> MotionLanguageSystem:
        """Read a model file, validating its format, version and every shape
        (:func:`phmm_pyro.io.model_file.load_system`).

        ``device`` (a torch device or its name, default ``cpu``): where the models' tensors
        go. ``obstacles``: the scene's obstacles (:attr:`obstacles`; a model file does not
        hold them: e.g. ``scenario_from_config(system.config).obstacles``).
        Raises :class:`~phmm_pyro.io.ModelFileError` (a ``ValueError``) for a truncated,
        corrupted, foreign or inconsistent file and ``ValueError`` for an unknown device;
        nothing in the file is executed.
        """
        import torch

        try:
            dev = torch.device(device)
        except (RuntimeError, TypeError, ValueError) as e:
            raise ConfigError(f"device={device!r} is not a torch device (e.g. cpu, cuda, "
                             f"cuda:1): {e}") from None

        def build(state: SystemState) -> MotionLanguageSystem:
            lib = PrimitiveLibrary(**state.library)
            return cls(lib, state.language_model, state.bigram, state.training_sentences,
                       state.config, state.env_ranges, state.demo_stats, state.demos,
                       obstacles=obstacles,
                       novelty=NoveltyModel.from_state(state.novelty, lib.primitives, lib.dim),
                       units=Units.from_state(state.units))

        return load_system(path, build, device=None if dev.type == "cpu" else dev)
