import numpy as np
import pandas as pd
import pytest

from phmm_pyro.data import (
    ADVERBS,
    BOX_SIZES,
    PRIMITIVES,
    DemonstrationFormatError,
    DemonstrationSet,
    ground_truth,
    load_demonstrations,
    load_lasa,
    make_navigation_dataset,
    save_demonstrations,
)


def adverb_of(demo):
    extra = demo.sentence[len(demo.primitive):].split()
    return extra[0] if extra else None


# Generator -------------------------------------------------------------------------------------


def test_generator_shape_and_combinations(navigation):
    assert len(navigation) == 7 * 25
    assert set(navigation.primitives) == set(PRIMITIVES)
    for p in PRIMITIVES:
        demos = navigation.by_primitive(p)
        assert len(demos) == 25
        combos = {(adverb_of(d), d.env["box_size"]) for d in demos}
        assert combos == {(a, b) for a in ADVERBS for b in BOX_SIZES}
        for d in demos:
            assert d.t[0] == 0 and np.all(np.diff(d.t) > 0)
            np.testing.assert_allclose(np.diff(d.t), 1 / 50)


def test_generator_seeded():
    a = make_navigation_dataset(seed=3, n_per_primitive=4).to_frame()
    b = make_navigation_dataset(seed=3, n_per_primitive=4).to_frame()
    c = make_navigation_dataset(seed=4, n_per_primitive=4).to_frame()
    pd.testing.assert_frame_equal(a, b)
    assert not np.allclose(a["x"].to_numpy()[: len(c)], c["x"].to_numpy()[: len(a)])


def _lateral_extent(xy):
    return np.abs(xy[:, 0]).max()


@pytest.mark.parametrize("primitive", PRIMITIVES)
def test_box_size_effect(navigation, primitive):
    detour = primitive.startswith("go to") or primitive.startswith("go behind")
    # Ground truth: strictly monotone for detours, identical for the others.
    sizes = [0.8, 1, 2, 3, 4, 5]
    extents = [_lateral_extent(ground_truth(primitive, None, s)[1]) for s in sizes]
    if detour:
        assert np.all(np.diff(extents) > 0.01)
    else:
        np.testing.assert_allclose(extents, extents[0], atol=1e-12)
    # Demonstrations: the mean extent per size follows the same pattern.
    demos = navigation.by_primitive(primitive)
    mean = [np.mean([_lateral_extent(d.xy) for d in demos if d.env["box_size"] == s])
            for s in BOX_SIZES]
    if detour:
        assert mean[0] < mean[1] < mean[2]
    else:
        assert np.ptp(mean) < 0.05


@pytest.mark.parametrize("primitive", PRIMITIVES)
def test_durations_fast_normal_slow(navigation, primitive):
    demos = navigation.by_primitive(primitive)
    for size in BOX_SIZES:
        dur = {a: np.mean([d.duration for d in demos
                           if adverb_of(d) == a and d.env["box_size"] == size]) for a in ADVERBS}
        assert dur["fast"] < dur[None] < dur["slow"]
    gt = [ground_truth(primitive, a, 2.0)[0][-1] for a in ("fast", None, "slow")]
    assert gt[0] < gt[1] < gt[2]


def test_ground_truth_rejects_bad_input():
    with pytest.raises(ValueError, match="unknown primitive"):
        ground_truth("go up", None, 1.0)
    with pytest.raises(ValueError, match="adverb"):
        ground_truth("go straight", "quickly", 1.0)
    with pytest.raises(ValueError, match="box_size"):
        ground_truth("go straight", None, float("nan"))


def test_demos_at_rest_at_both_ends(navigation):
    # Minimum-jerk timing: the first and last 0.06 s move less than the sensor noise allows
    # (0.5 mm std), while the whole demo travels metres.
    for d in list(navigation)[::10]:
        assert np.linalg.norm(d.xy[:4] - d.xy[0], axis=1).max() < 0.004
        assert np.linalg.norm(d.xy[-4:] - d.xy[-1], axis=1).max() < 0.004
    t, xy = ground_truth("turn left", "fast", 2.0)
    v = np.linalg.norm(np.diff(xy, axis=0), axis=1) / np.diff(t)
    assert v[0] < 1e-3 * v.max() and v[-1] < 1e-3 * v.max()


# File format -----------------------------------------------------------------------------------


@pytest.fixture
def small():
    return make_navigation_dataset(seed=1, n_per_primitive=2)


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_round_trip(tmp_path, small, suffix):
    path = save_demonstrations(small, tmp_path / f"demos{suffix}")
    back = load_demonstrations(path)
    pd.testing.assert_frame_equal(back.to_frame(), small.to_frame())
    assert back.primitives == small.primitives and back.env_names == ("box_size",)
    assert not list(tmp_path.glob(".*tmp"))


def test_int_demo_ids_round_trip_parquet(tmp_path, small):
    frame = small.to_frame()
    frame["demo_id"] = pd.factorize(frame["demo_id"])[0]
    ds = DemonstrationSet.from_frame(frame)
    back = load_demonstrations(save_demonstrations(ds, tmp_path / "d.parquet"))
    pd.testing.assert_frame_equal(back.to_frame(), ds.to_frame())


def _frame(small):
    return small.to_frame().copy()


def _first_demo_rows(f):
    return f.index[f["demo_id"] == f["demo_id"].iloc[0]]


def _set(f, rows, col, value):
    f = f.copy()
    if col not in f.columns:
        f[col] = 0.0
    f[col] = f[col].astype(object) if isinstance(value, str) or value is None else f[col]
    f.loc[rows, col] = value
    return f


# Each malformed case: (name, how to break the table, expected problem, names the demo?)
MALFORMED = [
    ("missing column", lambda f: f.drop(columns=["primitive"]), "missing_columns", False),
    ("empty", lambda f: f.iloc[:0], "empty", False),
    ("nan x", lambda f: _set(f, _first_demo_rows(f)[3:4], "x", np.nan), "bad_value", True),
    ("inf y", lambda f: _set(f, _first_demo_rows(f)[5:6], "y", np.inf), "bad_value", True),
    ("text t", lambda f: _set(f, _first_demo_rows(f)[2:3], "t", "abc"), "bad_value", True),
    ("empty sentence", lambda f: _set(f, _first_demo_rows(f), "sentence", " "), "bad_value",
     True),
    ("missing primitive", lambda f: _set(f, _first_demo_rows(f)[1:2], "primitive", None),
     "bad_value", True),
    ("t not zero", lambda f: _set(f, _first_demo_rows(f), "t",
                                  f.loc[_first_demo_rows(f), "t"] + 0.5), "time_not_zero", True),
    ("t decreasing", lambda f: _set(f, _first_demo_rows(f)[4:5], "t", 0.01), "time_not_increasing",
     True),
    ("t repeated", lambda f: _set(f, _first_demo_rows(f)[4:5], "t",
                                  f.loc[_first_demo_rows(f)[3], "t"]), "time_not_increasing", True),
    ("env changes", lambda f: _set(f, _first_demo_rows(f)[10:], "env_box_size", 7.0),
     "not_constant", True),
    ("sentence changes", lambda f: _set(f, _first_demo_rows(f)[10:], "sentence", "turn left"),
     "not_constant", True),
    ("env nan", lambda f: _set(f, _first_demo_rows(f), "env_box_size", np.nan), "bad_value", True),
    ("duplicated row", lambda f: pd.concat([f.iloc[:5], f.iloc[4:5], f.iloc[5:]]),
     "duplicate_rows", True),
    ("split demo", lambda f: pd.concat([f.iloc[:5], f[f.demo_id != f.demo_id.iloc[0]].iloc[:50],
                                        f.iloc[5:60]]), "split_demo", True),
    ("too short", lambda f: f[~f.index.isin(_first_demo_rows(f)[3:])], "too_short", True),
]


@pytest.mark.parametrize("name,breaker,problem,names_demo", MALFORMED, ids=[m[0] for m in MALFORMED])
@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_malformed_files(tmp_path, small, name, breaker, problem, names_demo, suffix):
    frame = breaker(_frame(small)).reset_index(drop=True)
    path = tmp_path / f"bad{suffix}"
    if suffix == ".csv":
        frame.to_csv(path, index=False)
    else:
        # Parquet columns have one type: store a mixed column (a number column with a text
        # cell) as text, as a spreadsheet export would.
        mixed = {c: str for c in frame.columns if frame[c].dtype == object
                 and len({type(v) for v in frame[c] if v is not None}) > 1}
        frame.astype(mixed).to_parquet(path, index=False)
    before = path.read_bytes()
    with pytest.raises(DemonstrationFormatError) as info:
        load_demonstrations(path, min_samples=8)
    assert info.value.problem == problem, str(info.value)
    if names_demo:
        assert info.value.demo_id is not None and str(info.value.demo_id) in str(info.value)
    assert str(path) in str(info.value)
    assert path.read_bytes() == before  # loading never changes the file


def test_unreadable_files(tmp_path):
    with pytest.raises(DemonstrationFormatError, match="no such file"):
        load_demonstrations(tmp_path / "missing.csv")
    (tmp_path / "x.txt").write_text("a")
    with pytest.raises(DemonstrationFormatError, match="unknown file type"):
        load_demonstrations(tmp_path / "x.txt")
    (tmp_path / "bad.parquet").write_bytes(b"not parquet at all")
    with pytest.raises(DemonstrationFormatError) as info:
        load_demonstrations(tmp_path / "bad.parquet")
    assert info.value.problem == "unreadable"


def test_failed_save_keeps_existing_file(tmp_path, small, monkeypatch):
    path = save_demonstrations(small, tmp_path / "demos.csv")
    before = path.read_bytes()

    def boom(self, *a, **k):
        raise RuntimeError("disk full")

    monkeypatch.setattr(pd.DataFrame, "to_csv", boom)
    with pytest.raises(RuntimeError, match="disk full"):
        save_demonstrations(small[:3], path)
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["demos.csv"]


# LASA ------------------------------------------------------------------------------------------


def test_lasa_loads_offline():
    lasa = load_lasa()
    assert len(lasa.primitives) == 30
    assert len(lasa) == 30 * 7
    for p in lasa.primitives:
        assert len(lasa.by_primitive(p)) == 7
    d = lasa[0]
    assert d.xy.shape == (1000, 2) and d.env == {} and d.sentence == d.primitive
    assert d.t[0] == 0 and np.all(np.diff(d.t) > 0)
    # millimetres -> metres: shapes are a few centimetres across
    assert 0.01 < np.ptp(d.xy, axis=0).max() < 0.5


def test_lasa_resampled_to_a_common_rate():
    lasa = load_lasa(["Angle"], rate=50.0)
    for d in lasa:
        np.testing.assert_allclose(np.diff(d.t), 0.02, atol=1e-9)
    native = load_lasa(["Angle"])
    np.testing.assert_allclose([d.duration for d in lasa], [d.duration for d in native],
                               atol=0.02)
