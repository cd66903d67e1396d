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

__all__ = ["AppModel", "DrawSession", "error_line", "parse_env"]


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
        self.system = system
        self.source = str(source)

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
        return {"source": self.source, "primitives": list(sys_.primitives), "env": env,
                "dim": int(sys_.library.dim), "examples": examples,
                "extent": self._extent(), "policy": {
                    "extrapolation_limit": lim, "strict": bool(sys_.policy.strict)}}

    def _extent(self) -> list:
        """(x_min, y_min, x_max, y_max) over the stored demonstrations and the obstacles of
        the training range's corners, padded by 10 %: a scene every query fits in."""
        pts = [xy[:, :2] for p in self.system.primitives  # in the user's units
               for _, xy in self.system.demo_paths(p)]
        boxes = []
        for lo_hi in ({n: v[i] for n, v in self.system.env_ranges.items()} for i in (0, 1)):
            try:
                boxes += [np.array([[b[0], b[1]], [b[2], b[3]]])
                          for b in self.system.scene_obstacles(lo_hi)]
            except (KeyError, TypeError, ValueError):  # no scene for that corner: none drawn
                pass
        allp = np.concatenate(pts + boxes) if pts or boxes else np.array([[-1.0, -1.0],
                                                                          [1.0, 1.0]])
        lo, hi = allp.min(0), allp.max(0)
        pad = 0.1 * max(float((hi - lo).max()), 1e-3)
        return [float(lo[0] - pad), float(lo[1] - pad), float(hi[0] + pad), float(hi[1] + pad)]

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
            "demos": [{"x": _finite_list(p[:, 0]), "y": _finite_list(p[:, 1])}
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
    def describe(self, t, xy, env_texts: Mapping | None = None) -> dict:
        """``system.describe`` of a drawn motion: primitive, probabilities, the estimated
        environment (the features not given) and a sentence."""
        import pandas as pd

        xy = np.asarray(xy, dtype=np.float64)
        frame = pd.DataFrame({"t": np.asarray(t, dtype=np.float64), "x": xy[:, 0],
                              "y": xy[:, 1]})
        d = self.system.describe(frame, env=parse_env(env_texts or {}))
        return {"primitive": d.primitive, "sentence": d.sentence,
                "env": {k: float(v) for k, v in d.env.items()},
                "probabilities": {k: float(v) for k, v in d.probabilities.items()}}

    def read_trajectory(self, text: str, name: str = "upload.csv", demo_id=None):
        """A trajectory CSV uploaded through the page, checked as ``phmm-recognize`` checks
        its ``trajectory=`` file (one trajectory, columns t, x, y; every sample validated
        by a recognizer, which raises the command's own errors). Returns (t, xy)."""
        import pandas as pd

        from phmm_pyro.cli.common import UserError
        from phmm_pyro.cli.describe import one_trajectory
        from phmm_pyro.online import OnlineRecognizer

        try:
            table = pd.read_csv(io.StringIO(text))
        except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as e:
            raise UserError(f"{name}: not a readable CSV file: {e}") from None
        traj = one_trajectory(table, name, demo_id)
        missing = [c for c in ("t", "x", "y") if c not in traj.columns]
        if missing:
            raise UserError(f"{name}: missing column(s) {missing}")
        rec = OnlineRecognizer(self.system, env=self._any_env())
        t, xs, ys = (traj[c].tolist() for c in ("t", "x", "y"))
        for tk, xk, yk in zip(t, xs, ys, strict=True):
            rec.update(tk, xk, yk)
        return (np.asarray(t, dtype=np.float64),
                np.column_stack([np.asarray(xs, dtype=np.float64),
                                 np.asarray(ys, dtype=np.float64)]))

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
        self.xy: list[tuple[float, float]] = []
        self.first_flag: int | None = None

    @property
    def named(self) -> str | None:
        return self.recognizer.named

    def sample(self, t, x, y) -> dict:
        """Take one sample (raises the recognizer's own error for a bad one, not taken)."""
        t0 = time.perf_counter()
        e = self.recognizer.update(t, x, y)
        i = len(self.t)
        self.t.append(float(t))
        self.xy.append((float(x), float(y)))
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
        return {"type": "remainder", "i": len(self.t) - 1, "x": _finite_list(r["x"]),
                "y": _finite_list(r["y"]), "server_ms": 1e3 * (time.perf_counter() - now)}

    def describe(self) -> dict:
        """``describe`` of the whole drawn motion (the typed environment is not given, so
        it is estimated, as ``phmm-describe`` does for features left unset)."""
        out = self.model.describe(self.t, np.array(self.xy))
        out["type"] = "described"
        return out
