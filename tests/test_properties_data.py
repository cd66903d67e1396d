"""Property-based checks of the file format (hypothesis).

For every generated input: either one line of the library's own error type
(:class:`~phmm_pyro.errors.DataError`) or a dataset that passes validation, reads back
identically after a save, and whose values are finite; never another exception, never a
half-written file. Each test counts its cases into ``CASES`` (printed at the end with -s).
"""

import collections
import math
import os

import numpy as np
import pandas as pd
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from phmm_pyro.data import (
    Demonstration,
    DemonstrationSet,
    check_trainable,
    load_demonstrations,
    save_demonstrations,
    teaching_gaps,
)
from phmm_pyro.errors import ConfigError, DataError

CASES = collections.Counter()  # per test and outcome
PROBLEMS = collections.Counter()  # the refusals' problem codes
SETTINGS = settings(max_examples=300, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.too_slow,
                                           HealthCheck.function_scoped_fixture])

# Text that spreadsheet and CSV readers like to turn into something else.
TRICKY = ["NA", "N/A", "n/a", "null", "NULL", "None", "nan", "NaN", "-nan", "#N/A", "", " ",
          "1", "1.0", "1e5", "True", "false", "0x10", "inf", "-inf", "go, fast", 'say "hi"',
          "line\nbreak", "tab\there", "  padded  ", "é ü ß", "日本語", "!!!", "\x00", "\ud800",
          "=1+1", "'quoted'", "a;b", "env_x", "\\", "\u2028"]
text = st.one_of(st.sampled_from(TRICKY), st.text(max_size=12))
# Mostly usable descriptions, many of them words that readers take for missing values.
WORDS = ["go straight", "turn left fast", "NA", "null", "None", "N/A", "nan fast", "NaN slow",
         "1.5", "True", "go, fast!", 'say "hi"', "é ü", "  padded  "]
words = st.one_of(st.sampled_from(WORDS), st.sampled_from(WORDS), text)


def _one_line(e):
    assert isinstance(e, DataError), type(e)
    msg = str(e)
    assert msg.strip() and "\n" not in msg and "\r" not in msg, repr(msg)


def _assert_valid(ds):
    """What a dataset that passed validation must satisfy."""
    assert isinstance(ds, DemonstrationSet) and len(ds) > 0
    for d in ds:
        assert np.isfinite(d.t).all() and np.isfinite(d.xy).all()
        assert d.t[0] == 0 or abs(d.t[0]) <= 1e-9
        assert (np.diff(d.t) > 0).all()
        assert all(math.isfinite(v) for v in d.env.values())
        assert isinstance(d.sentence, str) and isinstance(d.primitive, str)
    DemonstrationSet(list(ds))  # the in-memory path accepts it too


def _same(a, b, csv):
    fa, fb = a.to_frame(), b.to_frame()
    if csv:  # a CSV has no types: integer ids come back as their text (documented)
        fa = fa.assign(demo_id=fa["demo_id"].astype(str))
        fb = fb.assign(demo_id=fb["demo_id"].astype(str))
    pd.testing.assert_frame_equal(fa, fb)


def _round_trip(ds, directory, min_samples=2):
    for suffix in (".csv", ".parquet"):
        path = save_demonstrations(ds, directory / f"rt{suffix}")
        assert not [p for p in os.listdir(directory) if p.endswith(".tmp")]
        _same(ds, load_demonstrations(path, min_samples=min_samples), suffix == ".csv")


@st.composite
def demonstrations(draw, ident):
    n = draw(st.integers(1, 8))
    steps = draw(st.lists(st.floats(1e-6, 1.0), min_size=n - 1, max_size=n - 1))
    t = np.concatenate([[0.0], np.cumsum(steps)]) if n > 1 else np.zeros(1)
    coord = st.floats(-1e6, 1e6, allow_nan=False)
    xy = np.array(draw(st.lists(st.tuples(coord, coord), min_size=n, max_size=n)))
    env = draw(st.dictionaries(st.sampled_from(["box_size", "box_size", "mass", "", "Box",
                                                "a.1", "x y"]),
                               st.floats(-1e9, 1e9, allow_nan=False), max_size=1))
    demo_id = draw(st.one_of(words, st.integers(-5, 5))) if ident is None else ident
    return dict(demo_id=demo_id, sentence=draw(words), primitive=draw(words), t=t, xy=xy,
                env=env)


@SETTINGS
@given(st.lists(demonstrations(None), min_size=1, max_size=4), st.integers(2, 4))
def test_sets_either_refused_in_one_line_or_round_trip(tmp_path_factory, specs, min_samples):
    """Demonstrations with tricky text, ids and feature names: built and saved, they read
    back identically, or they are refused in one line of DataError."""
    directory = tmp_path_factory.mktemp("rt")
    try:
        ds = DemonstrationSet([Demonstration(**s) for s in specs], min_samples=min_samples)
    except DataError as e:
        _one_line(e)
        CASES["sets: refused"] += 1
        PROBLEMS[e.problem] += 1
        return
    _assert_valid(ds)
    _round_trip(ds, directory, min_samples)
    CASES["sets: round trip"] += 1


COLUMNS = ["demo_id", "sentence", "primitive", "t", "x", "y", "z", "env_box_size", "env_",
           "X", " t", "Env_mass", "env_box_size", "x", "notes", "env_a.1", "Unnamed: 0", 7,
           "z", "notes", "speed", "env_mass"]
CELLS = st.one_of(st.sampled_from(TRICKY), st.floats(allow_nan=True, allow_infinity=True),
                  st.integers(-3, 3), st.sampled_from(["0", "0.0", "0.02", "0.04", "1", "2"]))


@st.composite
def tables(draw):
    """A small table: documented columns mostly present, sometimes a look-alike, a
    duplicate or a missing one; well-formed cells with a few replaced by numbers, tricky
    text or non-finite values."""
    cols = ["demo_id", "sentence", "primitive", "t", "x", "y"]
    drop = draw(st.sets(st.sampled_from(cols), max_size=1))
    cols = [c for c in cols if c not in drop]
    if draw(st.booleans()):
        cols += draw(st.lists(st.sampled_from(COLUMNS), max_size=2))
    n_demos, n = draw(st.integers(1, 3)), draw(st.integers(1, 5))
    rows = []
    for k in range(n_demos):
        sentence = draw(st.sampled_from(["go straight", "turn left", "NA", "null", "!!!"]))
        prim = draw(st.sampled_from(["go", "turn", "None", "N/A"]))
        box = draw(st.sampled_from([1.0, 2.0, "NA"]))
        for i in range(n):
            good = {"demo_id": f"d{k}", "sentence": sentence, "primitive": prim, "t": 0.02 * i,
                    "x": 0.1 * i * (k + 1), "y": 0.05 * i * i, "z": 0.0, "env_box_size": box}
            rows.append([good.get(c, 1.0) for c in cols])
    for _ in range(draw(st.integers(0, 2))):
        r, c = draw(st.integers(0, len(rows) - 1)), draw(st.integers(0, len(cols) - 1))
        rows[r][c] = draw(CELLS)
    return cols, rows


def _write_csv(path, cols, rows):
    frame = pd.DataFrame(rows, columns=[str(c) for c in cols])
    frame.to_csv(path, index=False)


@SETTINGS
@given(tables())
def test_csv_files_either_refused_in_one_line_or_valid(tmp_path_factory, table):
    directory = tmp_path_factory.mktemp("csv")
    path = directory / "in.csv"
    cols, rows = table
    try:
        _write_csv(path, cols, rows)
    except (UnicodeEncodeError, ValueError):
        return  # pandas cannot write this table: not an input a user could give
    before = path.read_bytes()
    try:
        ds = load_demonstrations(path)
    except DataError as e:
        _one_line(e)
        CASES["csv: refused"] += 1
        PROBLEMS[e.problem] += 1
        return
    finally:
        assert path.read_bytes() == before
    _assert_valid(ds)
    _round_trip(ds, directory)
    _trainable_or_refused(ds)
    CASES["csv: valid"] += 1


DTYPES = ["float", "int", "bool", "str", "timedelta", "datetime", "category", "object",
          "complex", "nullable"]


@SETTINGS
@given(st.dictionaries(st.sampled_from(["t", "x", "y", "env_box_size", "sentence", "primitive",
                                        "demo_id"]), st.sampled_from(DTYPES), max_size=3))
def test_parquet_types_either_refused_in_one_line_or_valid(tmp_path_factory, types):
    """Parquet columns of every type pandas writes: numbers, booleans, durations, dates,
    categories, nullable integers, complex, mixed objects."""
    from phmm_pyro.data import make_navigation_dataset

    directory = tmp_path_factory.mktemp("pq")
    frame = make_navigation_dataset(seed=2, n_per_primitive=1, primitives=(
        "go straight", "turn left")).to_frame()
    for col, kind in types.items():
        v = frame[col]
        numeric = pd.api.types.is_numeric_dtype(v)
        if kind == "float":
            frame[col] = pd.to_numeric(v, errors="coerce")
        elif kind == "int":
            frame[col] = (v * 50).round() if numeric else pd.factorize(v)[0]
        elif kind == "bool":
            frame[col] = pd.factorize(v)[0] % 2 == 0
        elif kind == "str":
            frame[col] = v.astype(str)
        elif kind == "timedelta":
            frame[col] = pd.to_timedelta(v if numeric else pd.factorize(v)[0], unit="s")
        elif kind == "datetime":
            frame[col] = pd.Timestamp("2020-01-01") + pd.to_timedelta(pd.factorize(v)[0],
                                                                      unit="s")
        elif kind == "category":
            frame[col] = v.astype("category")
        elif kind == "object":
            frame[col] = [x if i % 3 else str(x) for i, x in enumerate(v)]
        elif kind == "complex":
            frame[col] = pd.factorize(v)[0] + 1j
        elif kind == "nullable":
            frame[col] = pd.array(pd.factorize(v)[0], dtype="Int64")
    path = directory / "in.parquet"
    try:
        frame.to_parquet(path)
    except Exception:  # pyarrow cannot store this column: not an input a user could give
        CASES["parquet: not storable"] += 1
        return
    try:
        ds = load_demonstrations(path)
    except DataError as e:
        _one_line(e)
        PROBLEMS[e.problem] += 1
        CASES["parquet: refused"] += 1
        return
    _assert_valid(ds)
    _round_trip(ds, directory)
    CASES["parquet: valid"] += 1


@pytest.mark.parametrize("min_samples", [0, 1, -3, 2.5, True, "2"])
def test_min_samples_below_two_is_a_config_error(min_samples):
    """data.min_samples=1 gave a traceback later (a one-sample demo has no duration)."""
    t = np.arange(5) * 0.1
    with pytest.raises(ConfigError, match="min_samples must be an integer >= 2"):
        DemonstrationSet([Demonstration("a", "go", "go", t, np.column_stack([t, t]))],
                         min_samples=min_samples)


def _trainable_or_refused(ds):
    """check_trainable refuses in one line, or the loader's rule on demonstration statistics
    (positive finite durations, path lengths, peak speed) holds for the set."""
    try:
        check_trainable(ds)
    except DataError as e:
        _one_line(e)
        return False
    for d in ds:
        length = np.linalg.norm(np.diff(d.pos, axis=0), axis=1).sum()
        assert np.isfinite(length) and length > 0 and d.duration > 0
    for gap in teaching_gaps(ds).values():
        assert all("\n" not in m for m in gap.messages())
    return True


@SETTINGS
@given(st.lists(st.tuples(st.sampled_from(["a", "b"]),
                          st.sampled_from(["still", "moving", "noise", "tiny_dt", "huge"]),
                          st.sampled_from([0.5, 1.0, 2.0])), min_size=1, max_size=6))
def test_trainable_check_refuses_in_one_line_or_the_loader_rule_holds(kinds):
    rng = np.random.default_rng(0)
    demos = []
    for i, (prim, kind, env) in enumerate(kinds):
        t = np.arange(30) * 0.02
        xy = np.column_stack([np.sin(t), t])
        if kind == "still":
            xy = np.zeros_like(xy)
        elif kind == "noise":
            xy = 1e-4 * rng.normal(size=xy.shape)
        elif kind == "tiny_dt":
            t = t.copy()
            t[1] = 1e-13
        elif kind == "huge":
            xy = np.where(np.arange(30)[:, None] % 2, 1e308, -1e308) * np.ones_like(xy)
        demos.append(Demonstration(f"{prim}{i}", f"do {prim}", prim, t, xy, {"box": env}))
    ds = DemonstrationSet(demos)
    ok = _trainable_or_refused(ds)
    CASES["trainable: " + ("accepted" if ok else "refused")] += 1
    if any(k in ("still", "tiny_dt", "huge") for _, k, _ in kinds):
        assert not ok


@pytest.fixture(scope="module", autouse=True)
def _report_cases():
    yield
    print(f"\nproperty cases: {dict(CASES)} (total {sum(CASES.values())}); refusals by "
          f"problem: {dict(PROBLEMS)}")
