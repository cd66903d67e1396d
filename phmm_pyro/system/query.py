"""A query's words and environment: checked once, turned into theta, judged for ambiguity.

:func:`check_env_values` is the one environment check (generation, description and online
recognition call it). :class:`QueryParser` holds what depends only on the fit - the
vocabulary's index, the training ranges of the environment features, the core words of
each primitive and the stop-words - so that preparing a query is a few dictionary look-ups
(:meth:`QueryParser.prepare`).

theta = [binary word vector over the vocabulary, environment features] (docs/design.md s. 6-7).
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from ..errors import QueryError
from ..language import tokenize
from .errors import AmbiguousQueryError, GenerationError, QueryTypeError

__all__ = ["STOP_WORDS", "PreparedQuery", "QueryParser", "check_env_values",
           "check_env_window", "check_trajectory", "recognize_sentence",
           "stored_teaching_gap"]

# Function words that never name a motion on their own (English); with the words that occur
# in every primitive's training sentences (e.g. the adverbs) they are a system's stop-words.
STOP_WORDS = frozenset(
    "a an the of to and or then please now and at in on by with for from into onto it its "
    "this that is be you robot".split())


def check_env_values(env, env_names, require_all: bool = True,
                     ranges: Mapping | None = None) -> dict:
    """Environment features as floats; refuses booleans, text, None and non-finite values,
    naming the feature (``env`` must be a mapping of feature name -> number), names outside
    ``env_names`` and, with ``require_all``, missing ones.

    ``ranges`` (feature -> (lowest, highest) training value): a value <= 0 of a feature that
    was positive in every demonstration is refused too (the one check generation,
    description and online recognition share: a box of -5 is no scene any of them was
    taught). Raises :class:`~phmm_pyro.errors.QueryError` (``QueryTypeError`` for a value
    that is not a number).
    """
    if env is None:
        env = {}
    if not isinstance(env, Mapping):
        raise QueryTypeError(f"env must be a mapping of feature name -> number, got "
                             f"{type(env).__name__}")
    out = {}
    for k, v in env.items():
        if isinstance(v, bool | np.bool_) or not isinstance(v, numbers.Real):
            raise QueryTypeError(f"environment feature {k!r} must be a number, got "
                                 f"{type(v).__name__} {v!r}")
        out[k] = float(v)
    missing = [e for e in env_names if e not in out]
    if missing and require_all:
        raise QueryError(f"missing environment feature(s) {missing}; expected "
                         f"{list(env_names)}")
    extra = [e for e in out if e not in env_names]
    if extra:
        raise QueryError(f"unknown environment feature(s) {extra}; expected "
                         f"{list(env_names)}")
    bad = {k: v for k, v in out.items() if not np.isfinite(v)}
    if bad:
        raise QueryError(f"environment features must be finite, got {bad}")
    for name, v in out.items():
        lo, hi = (ranges or {}).get(name, (None, None))
        if lo is not None and lo > 0 and v <= 0:
            raise GenerationError(
                f"environment feature {name!r} = {v:g}: every demonstration had it "
                f"positive ({lo:g} to {hi:g}); a value <= 0 is not a scene the system "
                f"was taught")
    return out


def check_env_window(env: Mapping[str, float], ranges: Mapping, limit: float,
                     what: str) -> None:
    """Refuse a given feature outside the window generation clamps to (the training range
    widened by ``limit`` times its width on each side, and >= 0 for a positive feature):
    description and recognition score a motion under the model at that value and cannot
    clamp it, so a box of 1e308 is one clear error instead of non-finite numbers."""
    for name, v in env.items():
        if name not in ranges:
            continue
        lo, hi = (float(x) for x in ranges[name])
        width = hi - lo if hi > lo else max(abs(lo), 1.0)  # one value taught: its own scale
        a, b = lo - limit * width, hi + limit * width
        if lo > 0:
            a = max(a, 0.0)
        # a tiny positive value of a positive feature is as far from the scene as a huge one
        if v < a - 1e-12 or v > b + 1e-12 or (lo > 0 and v < 1e-6 * lo):
            raise QueryError(
                f"environment feature {name!r} = {v:g} is outside what {what} can judge "
                f"(training range {lo:g} to {hi:g}; at most extrapolation_limit {limit:g} "
                f"widths beyond it: {max(a, 1e-6 * lo if lo > 0 else a):g} to {b:g})")


def recognize_sentence(language_model, sentence):
    """``language_model.recognize(sentence)``, its refusals of the sentence as the library's
    own types: the language models raise ``TypeError`` for a sentence that is not text and
    ``ValueError`` for an empty or wordless one (the compatibility boundary of the query
    side: these two, from this one call, and nothing else)."""
    if not isinstance(sentence, str):
        raise QueryTypeError(f"the sentence must be text, got {type(sentence).__name__} "
                             f"{sentence!r}")
    try:
        return language_model.recognize(sentence)
    except TypeError as e:
        raise QueryTypeError(str(e)) from e
    except ValueError as e:
        if isinstance(e, QueryError):
            raise
        raise QueryError(str(e)) from e


def stored_teaching_gap(primitive: str, demos: Sequence, env_names: Sequence[str]):
    """The :class:`~phmm_pyro.data.TeachingGap` of ``primitive`` from the demonstrations a
    model stores (``[(env (E,), positions), ...]``): taught from one demonstration, or
    never with another value of an environment feature; ``None`` when none is stored."""
    from ..data import TeachingGap

    if not demos:
        return None
    envs = np.array([np.asarray(e, dtype=np.float64) for e, _ in demos])
    const = {name: float(envs[0, j]) for j, name in enumerate(env_names)
             if envs.shape[1] > j and (envs[:, j] == envs[0, j]).all()}
    return TeachingGap(primitive, len(demos), const)


def check_trajectory(t, positions, dim: int) -> tuple[np.ndarray, np.ndarray]:
    """An observed trajectory as float64 ``t`` (N,) and ``positions`` (N, dim), refused in
    one :class:`~phmm_pyro.errors.QueryError` when it is not that: another number of
    coordinates than the model's ``dim`` (a 3-column trajectory on a 2-D model), fewer than
    two samples, non-finite values or times that do not increase."""
    try:
        t = np.asarray(t, dtype=np.float64)
        pos = np.asarray(positions, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise QueryError(f"trajectory: not numbers ({e})") from e
    if pos.ndim != 2 or pos.shape[1] != dim:
        raise QueryError(f"trajectory: positions of shape {pos.shape}; this model is "
                         f"{dim}-D and needs (N, {dim})")
    if t.ndim != 1 or len(t) != len(pos):
        raise QueryError(f"trajectory: {t.shape} times for {len(pos)} positions")
    if len(t) < 2:
        raise QueryError(f"trajectory: {len(t)} sample(s); at least 2 are needed")
    if not (np.isfinite(t).all() and np.isfinite(pos).all()):
        raise QueryError("trajectory: times and positions must be finite")
    if not (np.diff(t) > 0).all():
        raise QueryError("trajectory: times must increase")
    return t, pos


@dataclass
class PreparedQuery:
    """A query checked and turned into theta, with every flag raised on the way.

    ``theta`` (P,) holds the environment features after clamping; ``clamped`` maps a
    feature to (asked, used); ``extrapolated`` lists ``env:NAME`` for each feature outside
    its training range as asked; ``warnings`` one line per flag so far.
    """

    sentence: str
    env: dict
    recognition: object
    primitive: str
    theta: np.ndarray
    unknown: tuple
    ambiguity: str | None
    strict: bool
    clamped: dict = field(default_factory=dict)
    extrapolated: list = field(default_factory=list)
    warnings: list = field(default_factory=list)


class QueryParser:
    """Sentence + environment -> :class:`PreparedQuery`, from tables built once per fit.

    Parameters
    ----------
    vocabulary : Vocabulary
        theta's words, in order.
    env_names : sequence of str
        theta's environment features, in order.
    env_ranges : mapping
        Feature -> (lowest, highest) value in the demonstrations.
    training_sentences : mapping
        Primitive -> its training sentences (for the core words and the stop-words).
    modifiers : sequence of str
        The language model's modifier words (``modifiers_``: the adverbs); with the words
        said with every primitive, two of them never said together in one training sentence
        (``fast`` and ``slow``) make a query ambiguous.
    """

    def __init__(self, vocabulary, env_names: Sequence[str], env_ranges: Mapping,
                 training_sentences: Mapping[str, Sequence[str]],
                 modifiers: Sequence[str] = ()):
        self.index = dict(vocabulary.index)
        self.n_words = len(vocabulary)
        self.env_names = tuple(env_names)
        self.env_set = frozenset(self.env_names)
        self.ranges = {n: tuple(float(v) for v in env_ranges[n]) for n in self.env_names
                       if n in env_ranges}
        sets = {p: [set(tokenize(s)) for s in ss] for p, ss in training_sentences.items()}
        self.core = {p: set.intersection(*v) for p, v in sets.items() if v}
        occurs: dict = {}
        for p, v in sets.items():
            for w in set.union(*v) if v else ():
                occurs.setdefault(w, set()).add(p)
        self.occurs = occurs
        everywhere = {w for w, ps in occurs.items() if len(ps) == len(sets)}
        self.stop = STOP_WORDS | everywhere
        # modifiers (the adverbs: words said with every primitive, or optional words said
        # with several, or the language model's) and the pairs of them said together in one
        # training sentence: two never said together contradict
        core_words = set().union(*self.core.values()) if self.core else set()
        optional = {w for w, ps in occurs.items() if len(ps) >= 2 and w not in core_words}
        self.modifiers = (everywhere | optional | set(modifiers)) - STOP_WORDS
        self.together = {frozenset((a, b)) for v in sets.values() for ws in v
                         for a in ws & self.modifiers for b in ws & self.modifiers if a != b}

    def check_env(self, env, require_all: bool = True) -> dict:
        """:func:`check_env_values` against this fit's features (fast path for a plain
        dict of floats naming exactly them)."""
        if (type(env) is dict and len(env) == len(self.env_names)
                and all(type(v) is float and k in self.env_set and math.isfinite(v)
                        and (v > 0 or self.ranges.get(k, (0.0,))[0] <= 0)
                        for k, v in env.items())):
            return dict(env)
        return check_env_values(env, self.env_names, require_all, self.ranges)

    def theta(self, tokens: Sequence[str], env: Mapping[str, float]
              ) -> tuple[np.ndarray, list[str]]:
        """theta (P,) for a sentence's tokens and a checked environment, and the tokens
        outside the vocabulary (in order)."""
        theta = np.zeros(self.n_words + len(self.env_names), dtype=np.float64)
        unknown = []
        for t in tokens:
            i = self.index.get(t)
            if i is None:
                unknown.append(t)
            else:
                theta[i] = 1.0
        theta[self.n_words:] = [env[e] for e in self.env_names]
        return theta, unknown

    def ambiguity(self, sentence: str, recognition, min_probability: float) -> str | None:
        """Why a sentence is ambiguous, or None.

        Ambiguous: the best primitive's probability is below ``min_probability``, or the
        sentence names more than one primitive - it contains all the core words of two
        primitives neither of which contains the other (``turn left and go straight``), or
        a word only another primitive's sentences use. Raises :class:`AmbiguousQueryError`
        for a sentence whose known words are all stop-words.
        """
        recog, core, occurs = recognition, self.core, self.occurs
        words = [w for w in recog.tokens if w in occurs]
        if words and all(w in self.stop for w in words):
            raise AmbiguousQueryError(
                f"ambiguous: {sentence!r} names no primitive (only stop-words "
                f"{sorted(set(words))}); say which motion, e.g. {recog.best!r}")
        named = {p for p, c in core.items() if c and c <= set(words)}
        named = {p for p in named if not any(core[p] < core[o] for o in named)}
        named |= {next(iter(occurs[w])) for w in words if len(occurs[w]) == 1}
        if len(named) > 1:
            return (f"the sentence names more than one primitive: {sorted(named)} "
                    f"(best {recog.best!r}, p = {recog.probability:.2f})")
        mods = sorted({w for w in words if w in self.modifiers})
        clash = [(a, b) for i, a in enumerate(mods) for b in mods[i + 1:]
                 if frozenset((a, b)) not in self.together]
        if clash:
            return (f"the sentence combines words never said together in training: "
                    f"{clash[0][0]!r} and {clash[0][1]!r} (contradictory?)")
        if recog.probability < min_probability:
            return (f"best primitive {recog.best!r} has p = {recog.probability:.2f} < "
                    f"min_probability {min_probability:g}; runner-up "
                    f"{recog.symbols[1]!r} p = {float(recog.probabilities[1]):.2f}"
                    if len(recog.symbols) > 1 else
                    f"best primitive {recog.best!r} has p = {recog.probability:.2f} < "
                    f"min_probability {min_probability:g}")
        return None

    def prepare(self, sentence: str, env, recognition, primitive: str | None, policy,
                strict: bool) -> PreparedQuery:
        """Choose the primitive (``recognition.best`` unless ``primitive``),
        judge ambiguity and clamp the environment to ``policy.extrapolation_limit``.

        Raises :class:`AmbiguousQueryError` (stop-words only; ambiguous under ``strict``)
        and :class:`GenerationError` (a feature <= 0 that was positive in every
        demonstration; a clamp under ``strict``). ``env`` is what :meth:`check_env`
        returned (checked before the sentence is recognised, so a bad environment is the
        error reported first).
        """
        warnings = []
        if primitive is None:
            prim = recognition.best
            why = self.ambiguity(sentence, recognition, policy.min_probability)
        else:
            prim, why = primitive, None
        if why is not None:
            if strict:
                raise AmbiguousQueryError(f"ambiguous (strict): {why}")
            warnings.append(f"ambiguous: {why}")
        theta, unknown = self.theta(recognition.tokens, env)
        clamped, extrapolated = {}, []
        lim = policy.extrapolation_limit
        for j, name in enumerate(self.env_names):
            if name not in self.ranges:
                continue
            lo, hi = self.ranges[name]
            v = env[name]
            if v < lo - 1e-12 or v > hi + 1e-12:
                extrapolated.append(f"env:{name}")
            a, b = lo - lim * (hi - lo), hi + lim * (hi - lo)
            if lo > 0:
                a = max(a, 0.0)
            used = min(max(v, a), b)
            if used != v:
                clamped[name] = (v, used)
                theta[self.n_words + j] = used
                warnings.append(f"clamped {name} = {v:g} to {used:g} (training range "
                                f"{lo:g} to {hi:g}, extrapolation_limit {lim:g})")
        if clamped and strict:
            raise GenerationError("strict: " + "; ".join(w for w in warnings
                                                          if w.startswith("clamped")))
        for name in extrapolated:
            if name[4:] not in clamped:
                lo, hi = self.ranges[name[4:]]
                warnings.append(f"extrapolating in {name} = {env[name[4:]]:g} (training "
                                f"range {lo:g} to {hi:g})")
        return PreparedQuery(sentence, env, recognition, prim, theta, tuple(unknown), why,
                             strict, clamped, extrapolated, warnings)
