"""The demonstration file format and its validated in-memory form.

One long table, one row per sample (docs/design.md section 3):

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

Extra columns that are neither documented nor look like a documented column are ignored.
Every problem found while validating raises :class:`DemonstrationFormatError` (a
:class:`~phmm_pyro.errors.DataError`, hence a ``ValueError``) with a ``problem`` code and the
demonstration at fault; the codes and the exact rules (column names matched exactly, types,
sentence limits) are in :mod:`phmm_pyro.data.validate`.

Writing and reading back are exact: every set that validates is written by
:func:`save_demonstrations` so that :func:`load_demonstrations` gives the same set back (text
such as ``NA``, ``null``, ``None`` or ``nan`` stays text; in a CSV, integer demo ids come back
as their text, since a CSV has no types).
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from .._io import atomic_write
from .text import text_problem
from .validate import (
    ENV_PREFIX,
    POSITION_COLUMNS,
    REQUIRED_COLUMNS,
    DemonstrationFormatError,
    check_column_names,
    validate_frame,
)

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
        def err(message):
            return DemonstrationFormatError("bad_value", message, self.demo_id)

        try:
            t = np.asarray(self.t, dtype=np.float64)
            xy = np.asarray(self.xy, dtype=np.float64)
        except (TypeError, ValueError) as e:
            raise err(f"t and positions must be numbers: {e}") from None
        if t.ndim != 1:
            raise err(f"expected t of shape (T,), got {t.shape}")
        if xy.ndim != 2 or xy.shape[0] != t.shape[0] or xy.shape[1] not in (2, 3):
            raise err(f"expected positions of shape ({t.shape[0]}, 2) or ({t.shape[0]}, 3), "
                      f"got {xy.shape}")
        if isinstance(self.demo_id, bool | np.bool_) or not isinstance(
                self.demo_id, str | int | np.integer):
            raise err(f"demo_id {self.demo_id!r} is a {type(self.demo_id).__name__}; "
                      "expected text or an integer")
        for name in ("demo_id", "sentence", "primitive"):
            v = getattr(self, name)
            if name != "demo_id" and not isinstance(v, str):
                raise err(f"{name} {v!r} is a {type(v).__name__}; expected text")
            why = text_problem(v)
            if why:
                raise err(f"{name} {why}")
        env = {}
        for k, v in dict(self.env).items():
            if isinstance(v, bool | np.bool_) or not isinstance(v, int | float | np.number):
                raise err(f"environment feature {k!r} = {v!r}: expected a number")
            env[str(k)] = float(v)
        t.setflags(write=False)
        xy.setflags(write=False)
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "xy", xy)
        object.__setattr__(self, "env", env)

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
        validate_frame(self.to_frame(), min_samples=min_samples)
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
        table = validate_frame(frame, min_samples=min_samples, source=source)
        num, text = table.numeric, table.text
        pos = np.column_stack([num[c] for c in table.position_columns])
        demos = []
        for demo_id, s, e in zip(table.ids, table.starts, table.ends, strict=True):
            demos.append(Demonstration(
                demo_id=demo_id.item() if isinstance(demo_id, np.generic) else demo_id,
                sentence=str(text["sentence"][s]), primitive=str(text["primitive"][s]),
                t=num["t"][s:e], xy=pos[s:e],
                env={c[len(ENV_PREFIX):]: float(num[c][s]) for c in table.env_columns}))
        out = cls.__new__(cls)
        out._demos = tuple(demos)
        out.env_names = tuple(sorted(c[len(ENV_PREFIX):] for c in table.env_columns))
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

    def unreadable(e):
        return DemonstrationFormatError("unreadable", f"cannot parse: {e}", source=str(path))

    try:
        if suffix == ".csv":
            # The header as written (pandas renames a second 'x' to 'x.1').
            header = pd.read_csv(path, header=None, nrows=1, dtype=str, keep_default_na=False)
            check_column_names(header.iloc[0].tolist() if len(header) else [], str(path))
            # Text stays text, exactly ('NA', 'null', 'nan' are words, not missing values);
            # numbers are parsed and checked by the validator.
            frame = pd.read_csv(path, dtype={"demo_id": str, "sentence": str, "primitive": str},
                                keep_default_na=False)
        else:
            import pyarrow.parquet as pq

            check_column_names(pq.read_schema(path).names, str(path))
            frame = pd.read_parquet(path)
    except DemonstrationFormatError:
        raise
    except (ValueError, UnicodeError, OSError, pd.errors.ParserError) as e:
        raise unreadable(e) from e
    except Exception as e:  # pyarrow raises its own types for corrupt files
        if type(e).__module__.startswith("pyarrow"):
            raise unreadable(e) from e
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
