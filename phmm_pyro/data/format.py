"""The demonstration file format and its validated in-memory form.

One long table, one row per sample (DESIGN.md section 3):

============  ===============================================================
column        meaning
============  ===============================================================
``demo_id``   identifier of the demonstration (string or int)
``sentence``  the description, constant per demo
``primitive`` motion-symbol label, constant per demo (never guessed)
``t``         seconds since the demo started: starts at 0, strictly increasing
``x``, ``y``  position in metres, task frame
``z``         optional: the third coordinate of 3-D demonstrations
``env_*``     environment features, finite floats, constant per demo
============  ===============================================================

Every problem found while validating raises :class:`DemonstrationFormatError`, whose
``demo_id`` names the demonstration (``None`` for file-level problems) and whose ``problem``
is one of the codes below, so callers and tests can tell the cases apart:

======================  ==================================================================
``problem``             raised when
======================  ==================================================================
``unreadable``          the file does not exist, has an unknown suffix, or cannot be parsed
``empty``               the table has no rows
``missing_columns``     a required column is absent
``bad_value``           a value is missing (NaN/None), infinite, or not a number/text
``time_not_zero``       a demo's first ``t`` is not 0
``time_not_increasing`` ``t`` does not strictly increase within a demo
``not_constant``        ``sentence``, ``primitive`` or an ``env_*`` column changes within a demo
``too_short``           a demo has fewer samples than ``min_samples``
``duplicate_rows``      two rows are identical
``split_demo``          a demo's rows are not contiguous in the file
======================  ==================================================================
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from .._io import atomic_write

__all__ = [
    "REQUIRED_COLUMNS",
    "ENV_PREFIX",
    "POSITION_COLUMNS",
    "Demonstration",
    "DemonstrationSet",
    "DemonstrationFormatError",
    "load_demonstrations",
    "save_demonstrations",
]

REQUIRED_COLUMNS = ("demo_id", "sentence", "primitive", "t", "x", "y")
POSITION_COLUMNS = ("x", "y", "z")
ENV_PREFIX = "env_"
_TIME_ATOL = 1e-9


class DemonstrationFormatError(ValueError):
    """A demonstration table violates the file format.

    Attributes
    ----------
    problem : str
        One of the codes in the module docstring.
    demo_id : object or None
        The demonstration at fault, ``None`` for file-level problems.
    """

    def __init__(self, problem: str, message: str, demo_id=None, source: str | None = None):
        self.problem = problem
        self.demo_id = demo_id
        self.source = source
        where = f"{source}: " if source else ""
        who = f"demo {demo_id!r}: " if demo_id is not None else ""
        super().__init__(f"{where}{who}{message} [{problem}]")


@dataclass(frozen=True, eq=False)
class Demonstration:
    """One demonstration: a trajectory (planar or 3-D) with its sentence and environment.

    Attributes
    ----------
    demo_id : str or int
    sentence : str
    primitive : str
    t : ndarray, shape (T,)
        Seconds since the start, ``t[0] == 0``, strictly increasing.
    xy : ndarray, shape (T, 2) or (T, 3)
        Positions in metres, columns x, y[, z] (also as :attr:`pos`; the name is historical).
    env : dict[str, float]
        Environment features without the ``env_`` prefix, e.g. ``{"mass": 1.5}``.
    """

    demo_id: object
    sentence: str
    primitive: str
    t: np.ndarray
    xy: np.ndarray
    env: dict = field(default_factory=dict)

    def __post_init__(self):
        t = np.asarray(self.t, dtype=np.float64)
        xy = np.asarray(self.xy, dtype=np.float64)
        if t.ndim != 1:
            raise ValueError(f"demo {self.demo_id!r}: expected t of shape (T,), got {t.shape}")
        if xy.ndim != 2 or xy.shape[0] != t.shape[0] or xy.shape[1] not in (2, 3):
            raise ValueError(
                f"demo {self.demo_id!r}: expected positions of shape ({t.shape[0]}, 2) or "
                f"({t.shape[0]}, 3), got {xy.shape}"
            )
        t.setflags(write=False)
        xy.setflags(write=False)
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "xy", xy)
        object.__setattr__(self, "env", {str(k): float(v) for k, v in self.env.items()})

    @property
    def pos(self) -> np.ndarray:
        """Positions (T, D): x, y and, for 3-D demonstrations, z."""
        return self.xy

    @property
    def dim(self) -> int:
        """2 for planar, 3 for 3-D demonstrations."""
        return int(self.xy.shape[1])

    @property
    def duration(self) -> float:
        return float(self.t[-1])

    def __len__(self) -> int:
        return int(self.t.shape[0])

    def __repr__(self) -> str:
        return (
            f"Demonstration(demo_id={self.demo_id!r}, primitive={self.primitive!r}, "
            f"sentence={self.sentence!r}, T={len(self)}, env={self.env})"
        )


class DemonstrationSet(Sequence):
    """A validated, immutable collection of :class:`Demonstration`.

    Build one with :func:`load_demonstrations`, :meth:`from_frame` or :meth:`from_demos`.
    Iterating yields demonstrations in file order; ``primitives`` lists labels in order of
    first appearance.
    """

    def __init__(self, demos: Iterable[Demonstration], min_samples: int = 2):
        demos = tuple(demos)
        if not demos:
            raise DemonstrationFormatError("empty", "no demonstrations")
        env_keys = set(demos[0].env)
        ids = set()
        for d in demos:
            if d.demo_id in ids:
                raise DemonstrationFormatError("split_demo", "demo_id used twice", d.demo_id)
            ids.add(d.demo_id)
            if d.dim != demos[0].dim:
                raise DemonstrationFormatError(
                    "missing_columns", f"{d.dim}-D positions among {demos[0].dim}-D ones",
                    d.demo_id)
            if set(d.env) != env_keys:
                raise DemonstrationFormatError(
                    "missing_columns",
                    f"environment features {sorted(d.env)} differ from {sorted(env_keys)}",
                    d.demo_id,
                )
        self._demos = demos
        # Validate through the one code path the file loader uses.
        _validate_frame(self.to_frame(), min_samples=min_samples)
        self.env_names = tuple(sorted(env_keys))
        self.primitives = tuple(dict.fromkeys(d.primitive for d in demos))

    # Sequence protocol -------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self._demos)

    def __getitem__(self, i):
        if isinstance(i, slice):
            return DemonstrationSet(self._demos[i])
        return self._demos[i]

    def __iter__(self) -> Iterator[Demonstration]:
        return iter(self._demos)

    def __repr__(self) -> str:
        return (
            f"DemonstrationSet({len(self)} demos, primitives={list(self.primitives)}, "
            f"env={list(self.env_names)})"
        )

    @property
    def dim(self) -> int:
        """Dimension of the positions (2 or 3)."""
        return self._demos[0].dim

    # Views --------------------------------------------------------------------------------
    def by_primitive(self, primitive: str) -> DemonstrationSet:
        """The demonstrations of one primitive (raises ``KeyError`` if there are none)."""
        sel = [d for d in self._demos if d.primitive == primitive]
        if not sel:
            raise KeyError(f"no demonstrations of primitive {primitive!r}; have {self.primitives}")
        return DemonstrationSet(sel)

    def select(self, primitives: Iterable[str]) -> DemonstrationSet:
        keep = set(primitives)
        unknown = keep - set(self.primitives)
        if unknown:
            raise KeyError(f"unknown primitives {sorted(unknown)}; have {self.primitives}")
        return DemonstrationSet(d for d in self._demos if d.primitive in keep)

    @property
    def sentences(self) -> list[str]:
        return [d.sentence for d in self._demos]

    # Conversions ---------------------------------------------------------------------------
    @classmethod
    def from_demos(cls, demos: Iterable[Demonstration], min_samples: int = 2) -> DemonstrationSet:
        return cls(demos, min_samples=min_samples)

    @classmethod
    def from_frame(
        cls, frame: pd.DataFrame, min_samples: int = 2, source: str | None = None
    ) -> DemonstrationSet:
        """Validate a long table (see module docstring) and build the set."""
        _validate_frame(frame, min_samples=min_samples, source=source)
        env_cols = [c for c in frame.columns if str(c).startswith(ENV_PREFIX)]
        pos_cols = ["x", "y", "z"] if "z" in frame.columns else ["x", "y"]
        demos = []
        for demo_id, g in frame.groupby("demo_id", sort=False):
            first = g.iloc[0]
            demos.append(
                Demonstration(
                    demo_id=demo_id,
                    sentence=str(first["sentence"]),
                    primitive=str(first["primitive"]),
                    t=g["t"].to_numpy(np.float64),
                    xy=g[pos_cols].to_numpy(np.float64),
                    env={c[len(ENV_PREFIX):]: float(first[c]) for c in env_cols},
                )
            )
        out = cls.__new__(cls)
        out._demos = tuple(demos)
        out.env_names = tuple(sorted(c[len(ENV_PREFIX):] for c in env_cols))
        out.primitives = tuple(dict.fromkeys(d.primitive for d in demos))
        return out

    def to_frame(self) -> pd.DataFrame:
        """The long table of the file format, one row per sample."""
        parts = []
        for d in self._demos:
            n = len(d)
            cols = {
                "demo_id": [d.demo_id] * n,
                "sentence": [d.sentence] * n,
                "primitive": [d.primitive] * n,
                "t": d.t,
                "x": d.xy[:, 0],
                "y": d.xy[:, 1],
            }
            if d.dim == 3:
                cols["z"] = d.xy[:, 2]
            for k in sorted(d.env):
                cols[ENV_PREFIX + k] = np.full(n, d.env[k])
            parts.append(pd.DataFrame(cols))
        return pd.concat(parts, ignore_index=True)


# Validation ------------------------------------------------------------------------------------


def _validate_frame(frame: pd.DataFrame, min_samples: int = 2, source: str | None = None) -> None:
    def err(problem, message, demo_id=None):
        return DemonstrationFormatError(problem, message, demo_id, source)

    if not isinstance(frame, pd.DataFrame):
        raise err("unreadable", f"expected a pandas DataFrame, got {type(frame).__name__}")
    missing = [c for c in REQUIRED_COLUMNS if c not in frame.columns]
    if missing:
        raise err(
            "missing_columns",
            f"missing required column(s) {missing}; have {list(map(str, frame.columns))}",
        )
    if len(frame) == 0:
        raise err("empty", "the table has no rows")
    env_cols = [c for c in frame.columns if str(c).startswith(ENV_PREFIX)]
    numeric = ["t", *[c for c in POSITION_COLUMNS if c in frame.columns], *env_cols]

    # demo_id itself must be present on every row.
    ids = frame["demo_id"]
    if ids.isna().any():
        row = int(np.flatnonzero(ids.isna().to_numpy())[0])
        raise err("bad_value", f"row {row}: demo_id is missing")

    # Non-contiguous demos would be silently merged by a groupby.
    codes, uniques = pd.factorize(ids)
    changes = np.flatnonzero(np.diff(codes) != 0)
    starts = np.concatenate([[0], changes + 1])
    if len(starts) != len(uniques):
        seen, dup = set(), None
        for s in starts:
            c = codes[s]
            if c in seen:
                dup = uniques[c]
                break
            seen.add(c)
        raise err("split_demo", "rows are not contiguous (the demo appears twice)", dup)

    if frame.duplicated().any():
        row = int(np.flatnonzero(frame.duplicated().to_numpy())[0])
        raise err("duplicate_rows", f"row {row} duplicates an earlier row", ids.iloc[row])

    values = {}
    for c in numeric:
        col = frame[c]
        num = pd.to_numeric(col, errors="coerce")
        bad = num.isna().to_numpy() | ~np.isfinite(num.to_numpy(np.float64, na_value=np.nan))
        if bad.any():
            row = int(np.flatnonzero(bad)[0])
            raise err(
                "bad_value",
                f"row {row}: column {c!r} has {col.iloc[row]!r}, expected a finite number",
                ids.iloc[row],
            )
        values[c] = num.to_numpy(np.float64)
    for c in ("sentence", "primitive"):
        col = frame[c]
        bad = col.isna().to_numpy() | np.array(
            [not isinstance(v, str) or not v.strip() for v in col], dtype=bool
        )
        if bad.any():
            row = int(np.flatnonzero(bad)[0])
            raise err(
                "bad_value",
                f"row {row}: column {c!r} has {col.iloc[row]!r}, expected non-empty text",
                ids.iloc[row],
            )

    ends = np.concatenate([starts[1:], [len(frame)]])
    t = values["t"]
    const_cols = ["sentence", "primitive", *env_cols]
    const_vals = {c: (frame[c].to_numpy() if c in ("sentence", "primitive") else values[c])
                  for c in const_cols}
    for s, e in zip(starts, ends, strict=True):
        demo_id = ids.iloc[s]
        n = e - s
        if n < min_samples:
            raise err("too_short", f"has {n} samples, fewer than the {min_samples} required",
                      demo_id)
        ts = t[s:e]
        if abs(ts[0]) > _TIME_ATOL:
            raise err("time_not_zero", f"t starts at {ts[0]!r}, expected 0", demo_id)
        dts = np.diff(ts)
        if (dts <= 0).any():
            k = int(np.flatnonzero(dts <= 0)[0])
            raise err(
                "time_not_increasing",
                f"t is not strictly increasing at sample {k + 1} ({ts[k]!r} -> {ts[k + 1]!r})",
                demo_id,
            )
        for c in const_cols:
            v = const_vals[c][s:e]
            if (v != v[0]).any():
                k = int(np.flatnonzero(v != v[0])[0])
                raise err(
                    "not_constant",
                    f"column {c!r} changes within the demo at sample {k} "
                    f"({v[0]!r} -> {v[k]!r}); it must be constant per demo",
                    demo_id,
                )


# Files -----------------------------------------------------------------------------------------


def _suffix(path: Path) -> str:
    s = path.suffix.lower()
    if s not in (".csv", ".parquet", ".pq"):
        raise DemonstrationFormatError(
            "unreadable", f"unknown file type {s!r}; expected .csv or .parquet", source=str(path)
        )
    return s


def load_demonstrations(path: str | os.PathLike, min_samples: int = 2) -> DemonstrationSet:
    """Load and validate a demonstration table from CSV or Parquet.

    Parameters
    ----------
    path : path-like
        A ``.csv`` or ``.parquet`` file in the format of the module docstring.
    min_samples : int
        Demos with fewer samples raise ``too_short`` (pass the number of HMM states).

    Raises
    ------
    DemonstrationFormatError
        With ``problem`` and ``demo_id`` set; the file is never modified.
    """
    path = Path(path)
    suffix = _suffix(path)
    if not path.is_file():
        raise DemonstrationFormatError("unreadable", "no such file", source=str(path))
    try:
        if suffix == ".csv":
            # demo_id and text stay text; numbers are checked by the validator.
            frame = pd.read_csv(path, dtype={"demo_id": str, "sentence": str, "primitive": str},
                                keep_default_na=True)
        else:
            frame = pd.read_parquet(path)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError, OSError) as e:
        raise DemonstrationFormatError("unreadable", f"cannot parse: {e}", source=str(path)) from e
    except Exception as e:  # pyarrow raises its own types for corrupt files
        if type(e).__module__.startswith("pyarrow"):
            raise DemonstrationFormatError("unreadable", f"cannot parse: {e}",
                                           source=str(path)) from e
        raise
    return DemonstrationSet.from_frame(frame, min_samples=min_samples, source=str(path))


def save_demonstrations(dataset: DemonstrationSet, path: str | os.PathLike) -> Path:
    """Write ``dataset`` atomically as CSV or Parquet (by suffix).

    The table goes to a temporary file in the target directory, which is then renamed over
    ``path``: a failure never leaves a half-written file, and an existing file is replaced
    only once the new one is complete.
    """
    if not isinstance(dataset, DemonstrationSet):
        raise TypeError(f"expected a DemonstrationSet, got {type(dataset).__name__}")
    path = Path(path)
    suffix = _suffix(path)
    frame = dataset.to_frame()
    if suffix == ".csv":
        # demo ids are written as text: a CSV has no types, and the loader reads them as text.
        frame = frame.assign(demo_id=frame["demo_id"].astype(str))
    with atomic_write(path, "wb") as fh:
        if suffix == ".csv":
            frame.to_csv(fh, index=False, float_format="%.17g")
        else:
            frame.to_parquet(fh, index=False)
    return path
