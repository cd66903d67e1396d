"""What the page asks of a trained system, without any web framework: generation payloads,
the CSV download, a live drawing session and the one-line error texts.

Everything here calls the library's public API (:class:`~phmm_pyro.MotionLanguageSystem`,
:class:`~phmm_pyro.online.OnlineRecognizer`) and the command line's own helpers, so the page
and the commands cannot disagree about a query or an error.
"""

from __future__ import annotations

import io
import math
import time
from collections.abc import Mapping

import numpy as np

__all__ = ["AXES", "AppModel", "DrawSession", "error_line", "parse_env"]

AXES = ("x", "y", "z")  # the position columns of the demonstration format, in order


def error_line(exc: BaseException) -> str | None:
    """The one line the command line prints for ``exc`` (``error: ...``), or ``None`` when
    ``exc`` is not a user error (a bug: the server logs its traceback)."""
    from phmm_pyro.cli.common import error_message

    msg = error_message(exc)
    return None if msg is None else f"error: {msg}"


def parse_env(texts: Mapping[str, object]) -> dict:
    """Environment features from the page's text fields, read as the command line reads
    ``env.NAME=VALUE``: Hydra's override grammar types each value, then the commands'
    ``env_from`` refuses what is not a number with the same message."""
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from omegaconf import OmegaConf

    from phmm_pyro.cli.common import UserError, env_from

    if not isinstance(texts, Mapping):
        raise UserError("env must be a mapping of feature name -> number")
    parser = OverridesParser.create()
    values = {}
    for name, text in texts.items():
        if not isinstance(name, str) or not name.isidentifier():
            raise UserError(f"bad environment feature name {name!r}")
        text = str(text).strip()
        try:
            values[name] = parser.parse_override(f"env.{name}={text}").value()
        except Exception:  # Hydra's grammar error: the value is text, as on the command line
            values[name] = text
    return env_from(OmegaConf.create({"env": values}))


def _finite_list(a) -> list:
    """An array as a JSON-ready list (NaN/inf as None, which JSON has no words for)."""
    a = np.asarray(a, dtype=np.float64)
    return [float(v) if math.isfinite(v) else None for v in a.ravel()]


class AppModel:
    """A loaded system plus what the page needs to draw it.

    Parameters
    ----------
    system : MotionLanguageSystem
        With its ``policy`` set as the command line would (``phmm-generate``'s keys).
    source : str
        Where the model came from (shown on the page).
    """

    def __init__(self, system, source: str = ""):
        from phmm_pyro.errors import ConfigError

        dim = int(system.library.dim)
        if dim not in (2, 3):  # the file format's positions: x, y and optionally z
            raise ConfigError(f"{source or 'the model'}: the page draws models of x, y or "
                              f"x, y, z positions; this one has {dim} coordinates")
        self.system = system
        self.source = str(source)
        #: the position columns of the model, the order of every sample and path
        self.axes = AXES[:dim]

    # The page's set-up ------------------------------------------------------------------------
    def info(self) -> dict:
        """Primitives, environment features with their slider ranges, example sentences and
        the scene's extent: everything the page lays out before the first query."""
        sys_ = self.system
        lim = float(sys_.policy.extrapolation_limit)
        env = []
        for name in sys_.env_names:
            lo, hi = (float(v) for v in sys_.env_ranges.get(name, (0.0, 1.0)))
            span = hi - lo if hi > lo else max(abs(hi), 1.0)
            env.append({"name": name, "train_min": lo, "train_max": hi,
                        "min": lo - lim * span, "max": hi + lim * span,
                        "default": 0.5 * (lo + hi)})
        examples = {p: sorted(set(s))[0] for p, s in sys_.training_sentences.items() if s}
        planes = self.planes()
        return {"source": self.source, "primitives": list(sys_.primitives), "env": env,
                "dim": len(self.axes), "axes": list(self.axes), "examples": examples,
                "extent": planes[0]["extent"], "planes": planes, "policy": {
                    "extrapolation_limit": lim, "strict": bool(sys_.policy.strict)}}

    def planes(self) -> list:
        """The views the page offers, the default first: each a pair of ``axes`` drawn
        (equal aspect), the ``depth`` axis off the view (``None`` for a 2-D model), the
        view's ``extent`` (u_min, v_min, u_max, v_max) and, for a 3-D model, the drawing
        plane's ``depth`` range and default (where the demonstrations start, on average).

        A 2-D model has one view, x-y. A 3-D model has x-y, x-z and y-z, the one whose two
        axes the demonstrations spread over most first: a drawn stroke lies in the view's
        plane at the chosen depth, and generated paths are drawn in the view with the
        depth as colour."""
        D = len(self.axes)
        pts = [np.asarray(pos, dtype=np.float64)[:, :D] for p in self.system.primitives
               for _, pos in self.system.demo_paths(p)]  # in the user's units
        boxes = []  # the scene's obstacles: rectangles in x-y
        for lo_hi in ({n: v[i] for n, v in self.system.env_ranges.items()} for i in (0, 1)):
            try:
                boxes += [np.array([[b[0], b[1]], [b[2], b[3]]])
                          for b in self.system.scene_obstacles(lo_hi)]
            except (KeyError, TypeError, ValueError):  # no scene for that corner: none drawn
                pass
        cols = [[p[:, i] for p in pts] + ([b[:, i] for b in boxes] if i < 2 else [])
                for i in range(D)]
        lo = np.array([min((c.min() for c in col), default=-1.0) for col in cols])
        hi = np.array([max((c.max() for c in col), default=1.0) for col in cols])
        pad = 0.1 * max(float((hi - lo).max()), 1e-3)
        start = np.mean([p[0] for p in pts], 0) if pts else 0.5 * (lo + hi)
        spread = np.concatenate(pts).std(0) if pts else np.ones(D)
        pairs = [(0, 1)] if D == 2 else [(0, 1), (0, 2), (1, 2)]
        pairs.sort(key=lambda ab: -float(spread[ab[0]] * spread[ab[1]]))  # stable on ties
        out = []
        for a, b in pairs:
            d = ({0, 1, 2} - {a, b}).pop() if D == 3 else None
            view = {"name": f"{self.axes[a]}-{self.axes[b]}",
                    "axes": [self.axes[a], self.axes[b]],
                    "extent": [float(lo[a] - pad), float(lo[b] - pad), float(hi[a] + pad),
                               float(hi[b] + pad)],
                    "depth": None if d is None else self.axes[d]}
            if d is not None:
                view.update(depth_min=float(lo[d] - pad), depth_max=float(hi[d] + pad),
                            depth_default=float(start[d]))
            out.append(view)
        return out

    # Sentence -> motion -----------------------------------------------------------------------
    def result(self, sentence, env_texts: Mapping):
        """``system.generate(sentence, env)`` with the env read as the command line reads it
        (raises the library's errors unchanged)."""
        env = parse_env(env_texts)
        return self.system.generate(sentence, env), env

    def generate(self, sentence, env_texts: Mapping) -> dict:
        """The JSON the page draws: path, speed, obstacles, nearest demonstrations, primitive
        probabilities, theta, duration and the policy's warnings (as ``warning: ...`` lines,
        the words ``phmm-generate`` prints)."""
        t0 = time.perf_counter()
        res, env = self.result(sentence, env_texts)
        sys_ = self.system
        traj = res.trajectory
        theta = dict(zip(sys_.library.theta_names, res.theta.tolist(), strict=True))
        active = {k: v for k, v in theta.items() if not k.startswith("word:") or v}
        recog = res.recognition
        out = {
            "sentence": sentence, "env": env, "primitive": res.primitive,
            "probability": float(res.probability), "duration": float(res.duration),
            "unknown_words": list(res.unknown_words), "theta": active,
            "extrapolated": list(res.extrapolated),
            "clamped": {k: list(v) for k, v in res.clamped.items()},
            "probabilities": dict(zip(recog.symbols, map(float, recog.probabilities),
                                      strict=True)),
            "warnings": [f"warning: {w}" for w in res.warnings],
            "trajectory": {c: _finite_list(traj[c]) for c in traj.columns},
            "obstacles": [list(map(float, b)) for b in sys_.scene_obstacles(env)],
            "demos": [{a: _finite_list(p[:, i]) for i, a in enumerate(self.axes)}
                      for p in sys_.nearest_demos(res.primitive, res.theta)],
        }
        out["server_ms"] = 1e3 * (time.perf_counter() - t0)
        return out

    def csv(self, sentence, env_texts: Mapping) -> str:
        """The motion as the CSV ``phmm-generate out=`` writes (the same DataFrame call)."""
        res, _ = self.result(sentence, env_texts)
        fh = io.StringIO()
        res.trajectory.to_csv(fh, index=False)
        return fh.getvalue()

    def obstacles(self, env_texts: Mapping) -> list:
        """The scene's obstacles for an environment (drawn before any motion exists)."""
        return [list(map(float, b)) for b in self.system.scene_obstacles(parse_env(env_texts))]

    # Motion -> sentence -----------------------------------------------------------------------
    def describe(self, t, pos, env_texts: Mapping | None = None) -> dict:
        """``system.describe`` of a drawn motion (``pos``: (T, dim), the model's axes):
        primitive, probabilities, the estimated environment (the features not given) and
        a sentence."""
        import pandas as pd

        pos = np.asarray(pos, dtype=np.float64).reshape(len(t), -1)
        frame = pd.DataFrame({"t": np.asarray(t, dtype=np.float64),
                              **{a: pos[:, i] for i, a in enumerate(self.axes)}})
        d = self.system.describe(frame, env=parse_env(env_texts or {}))
        return {"primitive": d.primitive, "sentence": d.sentence,
                "env": {k: float(v) for k, v in d.env.items()},
                "probabilities": {k: float(v) for k, v in d.probabilities.items()}}

    def read_trajectory(self, text: str, name: str = "upload.csv", demo_id=None):
        """A trajectory CSV uploaded through the page, checked as ``phmm-recognize`` checks
        its ``trajectory=`` file (one trajectory, columns t, x, y and, for a 3-D model, z;
        every sample validated by a recognizer, which raises the command's own errors).
        Returns (t, positions (T, dim))."""
        import pandas as pd

        from phmm_pyro.cli.common import UserError
        from phmm_pyro.cli.describe import one_trajectory
        from phmm_pyro.online import OnlineRecognizer

        try:
            table = pd.read_csv(io.StringIO(text))
        except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as e:
            raise UserError(f"{name}: not a readable CSV file: {e}") from None
        traj = one_trajectory(table, name, demo_id)
        missing = [c for c in ("t", *self.axes) if c not in traj.columns]
        if missing:
            dims = f" (a {len(self.axes)}-D model)" if len(self.axes) == 3 else ""
            raise UserError(f"{name}: missing column(s) {missing}{dims}")
        rec = OnlineRecognizer(self.system, env=self._any_env())
        t, *coords = (traj[c].tolist() for c in ("t", *self.axes))
        for tk, *ck in zip(t, *coords, strict=True):
            rec.update(tk, *ck)
        return (np.asarray(t, dtype=np.float64),
                np.column_stack([np.asarray(c, dtype=np.float64) for c in coords]))

    def _any_env(self) -> dict:
        """The middle of the training range (for checks that need some environment)."""
        return {n: 0.5 * sum(self.system.env_ranges.get(n, (0.0, 0.0)))
                for n in self.system.env_names}


class DrawSession:
    """One drawn motion streamed sample by sample through an :class:`OnlineRecognizer`.

    Parameters
    ----------
    model : AppModel
    sentence : str or None
        The typed command (empty: none); enables the disagreement flag.
    env_texts : mapping of name -> text
    remainder_every : float
        Seconds of wall time between two predicted remainders (each costs milliseconds).
    """

    def __init__(self, model: AppModel, sentence=None, env_texts: Mapping | None = None,
                 remainder_every: float = 0.1):
        from phmm_pyro.online import OnlineRecognizer

        self.model = model
        sentence = None if sentence is None or not str(sentence).strip() else str(sentence)
        self.env = parse_env(env_texts or {})
        self.recognizer = OnlineRecognizer(model.system, env=self.env, sentence=sentence)
        self.sentence = sentence
        self.remainder_every = float(remainder_every)
        self._last_remainder = -math.inf
        self.t: list[float] = []
        self.pos: list[tuple[float, ...]] = []  # (x, y[, z]): the model's axes
        self.first_flag: int | None = None

    @property
    def named(self) -> str | None:
        return self.recognizer.named

    def sample(self, t, x, y, z=None) -> dict:
        """Take one sample (``z``: a 3-D model's; raises the recognizer's own error for a
        bad one, not taken)."""
        t0 = time.perf_counter()
        e = self.recognizer.update(t, x, y, z)
        i = len(self.t)
        self.t.append(float(t))
        self.pos.append((float(x), float(y), float(z)) if len(self.model.axes) == 3
                        else (float(x), float(y)))
        if e.disagreement and self.first_flag is None:
            self.first_flag = i
        return {"type": "estimate", "i": i, "t": float(e.t), "best": e.best,
                "probabilities": {k: float(v) for k, v in e.probabilities.items()},
                "phase": float(e.phase), "elapsed": float(e.elapsed),
                "duration": float(e.duration), "disagreement": bool(e.disagreement),
                "named": e.named, "first_flag": self.first_flag,
                "server_ms": 1e3 * (time.perf_counter() - t0)}

    def remainder(self, force: bool = False) -> dict | None:
        """The predicted rest of the motion from the current sample, or ``None`` when one
        was computed less than ``remainder_every`` seconds ago (each costs ~1-10 ms: GMR
        over the rest of the motion, more than every sample's period should carry)."""
        now = time.perf_counter()
        if not self.t or (not force and now - self._last_remainder < self.remainder_every):
            return None
        self._last_remainder = now
        r = self.recognizer.predict_remainder()
        out = {"type": "remainder", "i": len(self.t) - 1}
        out.update({a: _finite_list(r[a]) for a in self.model.axes})
        out["server_ms"] = 1e3 * (time.perf_counter() - now)
        return out

    def describe(self) -> dict:
        """``describe`` of the whole drawn motion (the typed environment is not given, so
        it is estimated, as ``phmm-describe`` does for features left unset)."""
        out = self.model.describe(self.t, np.array(self.pos))
        out["type"] = "described"
        return out
