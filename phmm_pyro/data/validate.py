"""Validation of the demonstration table: one reading of its columns, values and words.

Every problem raises :class:`DemonstrationFormatError` (a :class:`~phmm_pyro.errors.DataError`,
hence a ``ValueError``), whose ``demo_id`` names the demonstration (``None`` for file-level
problems) and whose ``problem`` is one of these codes:

======================  ==================================================================
``problem``             raised when
======================  ==================================================================
``unreadable``          the file does not exist, has an unknown suffix, or cannot be parsed
``empty``               the table has no rows
``missing_columns``     a required column is absent
``bad_column``          a column name is not matched exactly but looks like a documented one
                        (other case, spaces, ``x.1``), appears twice, is not text, or is an
                        ``env_`` column whose feature name is not an identifier (``env_``)
``bad_value``           a value is missing (NaN/None), infinite, of the wrong type (a
                        boolean, a complex number, a date), or text with control characters
``bad_sentence``        a sentence with no word or longer than the documented limits
                        (:data:`~phmm_pyro.data.text.MAX_SENTENCE_WORDS`,
                        :data:`~phmm_pyro.data.text.MAX_SENTENCE_CHARS`)
``time_not_zero``       a demo's first ``t`` is not 0
``time_not_increasing`` ``t`` does not strictly increase within a demo
``not_constant``        ``sentence``, ``primitive`` or an ``env_*`` column changes within a demo
``too_short``           a demo has fewer samples than ``min_samples``
``duplicate_rows``      two rows are identical
``split_demo``          a demo's rows are not contiguous in the file, or two demos share an id
======================  ==================================================================

Column names are matched exactly; columns that are neither documented nor look like a
documented one are ignored. Types: ``t`` may be a Parquet duration (converted to seconds,
explicitly); booleans, complex numbers and dates are refused in every numeric column;
``demo_id`` is text or an integer (one of the two for the whole table).
"""

from __future__ import annotations

import re
from typing import NamedTuple

import numpy as np
import pandas as pd

from ..errors import ConfigError, DataError
from .text import sentence_problem, text_problem

__all__ = ["DemonstrationFormatError", "ENV_PREFIX", "POSITION_COLUMNS", "REQUIRED_COLUMNS",
           "ValidatedTable", "check_column_names", "validate_frame"]

REQUIRED_COLUMNS = ("demo_id", "sentence", "primitive", "t", "x", "y")
POSITION_COLUMNS = ("x", "y", "z")
ENV_PREFIX = "env_"
DOCUMENTED = (*REQUIRED_COLUMNS, "z")
_TIME_ATOL = 1e-9
_FEATURE = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")


class DemonstrationFormatError(DataError):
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


class ValidatedTable(NamedTuple):
    """What :func:`validate_frame` read: the demos' row ranges and the columns as arrays."""

    ids: list  # demo_id per demo, file order
    starts: np.ndarray  # (n_demos,) first row of each demo
    ends: np.ndarray  # (n_demos,) one past its last row
    numeric: dict  # column -> float64 (n_rows,): t (seconds), positions, env_* columns
    text: dict  # "sentence" / "primitive" -> object array (n_rows,)
    env_columns: list
    position_columns: list


def _normal(name: str) -> str:
    return re.sub(r"[\s\-]+", "_", name.strip().lower())


def check_column_names(names, source: str | None = None) -> None:
    """Refuse column names that are not exactly documented but look so (module docstring),
    duplicates and non-text names; ``names`` as the file has them (before any renaming)."""
    def err(message):
        return DemonstrationFormatError("bad_column", message, source=source)

    names = list(names)
    for c in names:
        if not isinstance(c, str):
            raise err(f"column name {c!r} is not text")
    seen = set()
    for c in names:
        if c in seen:
            raise err(f"column {c!r} appears twice; each column must appear once")
        seen.add(c)
    for c in names:
        n = _normal(c)
        base = re.sub(r"\.\d+\Z", "", c)
        if c in DOCUMENTED:
            continue
        if c.startswith(ENV_PREFIX):
            feature = c[len(ENV_PREFIX):]
            if re.fullmatch(r".*\.\d+", feature) and base in seen:
                raise err(f"column {c!r} repeats {base!r} (a duplicated column renamed)")
            if not _FEATURE.match(feature):
                raise err(f"column {c!r}: an environment feature name must be an identifier "
                          f"(letters, digits, underscores, not starting with a digit), got "
                          f"{feature!r}")
            continue
        if base != c and (base in DOCUMENTED or base.startswith(ENV_PREFIX)):
            raise err(f"column {c!r} looks like a second {base!r} column (a duplicated "
                      f"column renamed); each column must appear once")
        if n in DOCUMENTED or n.startswith(ENV_PREFIX) or n.rstrip("_") == "env":
            want = n if n in DOCUMENTED else ENV_PREFIX + n[len(ENV_PREFIX):]
            raise err(f"column {c!r} is not a documented column name; names are matched "
                      f"exactly (did you mean {want!r}?)")


def _numeric(col: pd.Series, name: str, err, ids) -> np.ndarray:
    """One numeric column as float64 seconds / metres / feature values, or the error."""
    dtype = col.dtype
    if pd.api.types.is_bool_dtype(dtype):
        raise err("bad_value", f"column {name!r} holds booleans; store numbers (0 / 1) if "
                  "that is what you mean", None)
    if pd.api.types.is_complex_dtype(dtype):
        raise err("bad_value", f"column {name!r} holds complex numbers", None)
    if pd.api.types.is_datetime64_any_dtype(dtype):
        raise err("bad_value", f"column {name!r} holds dates; "
                  + ("t must be seconds since the demonstration started" if name == "t"
                     else "expected numbers"), None)
    if pd.api.types.is_timedelta64_dtype(dtype):
        if name != "t":
            raise err("bad_value", f"column {name!r} holds durations; expected numbers", None)
        return col.dt.total_seconds().to_numpy(np.float64, na_value=np.nan)
    if pd.api.types.is_object_dtype(dtype):
        kinds = {type(v) for v in col if v is not None}
        odd = [k for k in kinds
               if issubclass(k, bool | np.bool_ | complex | np.complexfloating)]
        if odd:
            row = int(np.flatnonzero([isinstance(v, tuple(odd)) for v in col])[0])
            raise err("bad_value", f"row {row}: column {name!r} has {col.iloc[row]!r}, "
                      "expected a finite number", ids.iloc[row])
    try:
        num = pd.to_numeric(col, errors="coerce")
        values = num.to_numpy(np.float64, na_value=np.nan)
    except (TypeError, ValueError) as e:
        raise err("bad_value", f"column {name!r} cannot be read as numbers: {e}", None) from e
    bad = ~np.isfinite(values)
    if bad.any():
        row = int(np.flatnonzero(bad)[0])
        raise err("bad_value", f"row {row}: column {name!r} has {col.iloc[row]!r}, expected a "
                  "finite number", ids.iloc[row])
    return values


def _check_ids(ids: pd.Series, err) -> None:
    if ids.isna().any():
        row = int(np.flatnonzero(ids.isna().to_numpy())[0])
        raise err("bad_value", f"row {row}: demo_id is missing", None)
    kinds = set()
    for v in pd.unique(ids):
        if isinstance(v, bool | np.bool_) or not isinstance(v, str | int | np.integer):
            raise err("bad_value", f"demo_id {v!r} is a {type(v).__name__}; expected text or "
                      "an integer", None)
        if isinstance(v, str) and (not v.strip() or text_problem(v)):
            raise err("bad_value", f"demo_id {v!r}: " + (text_problem(v) or "is empty"), None)
        kinds.add(str if isinstance(v, str) else int)
    if len(kinds) > 1:
        raise err("bad_value", "demo_id mixes text and integer identifiers; use one type "
                  "(a CSV file could not keep them apart)", None)


def validate_frame(frame: pd.DataFrame, min_samples: int = 2,
                   source: str | None = None) -> ValidatedTable:
    """Validate a long table (module docstring) and return what was read from it."""
    def err(problem, message, demo_id=None):
        return DemonstrationFormatError(problem, message, demo_id, source)

    if isinstance(min_samples, bool) or not isinstance(min_samples, int | np.integer) \
            or min_samples < 2:
        raise ConfigError(f"min_samples must be an integer >= 2 (a demonstration needs a "
                          f"duration), got {min_samples!r}")
    if not isinstance(frame, pd.DataFrame):
        raise err("unreadable", f"expected a pandas DataFrame, got {type(frame).__name__}")
    check_column_names(frame.columns, source)
    missing = [c for c in REQUIRED_COLUMNS if c not in frame.columns]
    if missing:
        raise err("missing_columns",
                  f"missing required column(s) {missing}; have {list(map(str, frame.columns))}")
    if len(frame) == 0:
        raise err("empty", "the table has no rows")
    env_cols = [c for c in frame.columns if c.startswith(ENV_PREFIX)]
    pos_cols = [c for c in POSITION_COLUMNS if c in frame.columns]
    ids = frame["demo_id"].reset_index(drop=True)
    _check_ids(ids, err)

    # Non-contiguous demos would be silently merged by a groupby.
    codes, uniques = pd.factorize(ids)
    starts = np.concatenate([[0], np.flatnonzero(np.diff(codes) != 0) + 1])
    if len(starts) != len(uniques):
        seen, dup = set(), None
        for s in starts:
            if codes[s] in seen:
                dup = uniques[codes[s]]
                break
            seen.add(codes[s])
        raise err("split_demo", "rows are not contiguous (the demo appears twice)", dup)
    ends = np.concatenate([starts[1:], [len(frame)]])

    if frame.duplicated().any():
        row = int(np.flatnonzero(frame.duplicated().to_numpy())[0])
        raise err("duplicate_rows", f"row {row} duplicates an earlier row", ids.iloc[row])

    values = {c: _numeric(frame[c].reset_index(drop=True), c, err, ids)
              for c in ["t", *pos_cols, *env_cols]}
    text = {}
    for c in ("sentence", "primitive"):
        col = frame[c].reset_index(drop=True)
        arr = col.to_numpy(dtype=object)
        bad = col.isna().to_numpy() | np.array(
            [not isinstance(v, str) or not v.strip() for v in arr], dtype=bool)
        if bad.any():
            row = int(np.flatnonzero(bad)[0])
            raise err("bad_value", f"row {row}: column {c!r} has {arr[row]!r}, expected "
                      "non-empty text", ids.iloc[row])
        for v in pd.unique(col):
            why = text_problem(v)
            if why:
                row = int(np.flatnonzero(arr == v)[0])
                raise err("bad_value", f"row {row}: column {c!r} {why}", ids.iloc[row])
        text[c] = arr

    t = values["t"]
    const_cols = ["sentence", "primitive", *env_cols]
    const_vals = {c: text.get(c, values.get(c)) for c in const_cols}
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
            raise err("time_not_increasing", f"t is not strictly increasing at sample {k + 1} "
                      f"({ts[k]!r} -> {ts[k + 1]!r})", demo_id)
        for c in const_cols:
            v = const_vals[c][s:e]
            if (v != v[0]).any():
                k = int(np.flatnonzero(v != v[0])[0])
                raise err("not_constant", f"column {c!r} changes within the demo at sample "
                          f"{k} ({v[0]!r} -> {v[k]!r}); it must be constant per demo", demo_id)
        why = sentence_problem(text["sentence"][s])
        if why:
            raise err("bad_sentence", f"sentence: {why}", demo_id)
    return ValidatedTable([ids.iloc[s] for s in starts], starts, ends, values, text, env_cols,
                          pos_cols)
