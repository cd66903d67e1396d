"""The data-layer defects of issue 20, one test each, named after the defect.

Each fails on the code before the fix (checked against /work/base) and passes now.
"""

import numpy as np
import pandas as pd
import pytest

from phmm_pyro.data import (
    Demonstration,
    DemonstrationFormatError,
    DemonstrationSet,
    load_demonstrations,
    make_navigation_dataset,
    save_demonstrations,
)


@pytest.fixture
def small():
    return make_navigation_dataset(seed=1, n_per_primitive=2)


def _demo(demo_id="d0", sentence="go straight", primitive="go straight", n=40, env=None,
          scale=1.0, dt=0.02):
    t = np.arange(n) * dt
    xy = scale * np.column_stack([0.1 * np.sin(t), t])
    return Demonstration(demo_id, sentence, primitive, t, xy, env or {"box_size": 1.0})


def _one_line(e):
    assert "\n" not in str(e) and str(e).strip()


# Writers that keep data ----------------------------------------------------------------------


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_writer_keeps_text_that_looks_missing(tmp_path, suffix):
    """Sentences 'NA' / 'null', primitives 'None' / 'N/A', demo_id 'nan' were written into a
    CSV the loader then refused (read as missing values)."""
    demos = [_demo("nan", "NA", "None"), _demo("NULL", "null", "N/A", env={"box_size": 2.0}),
             _demo("#N/A", "nan fast", "NaN"), _demo("1.0", "n/a", "null")]
    ds = DemonstrationSet(demos)
    back = load_demonstrations(save_demonstrations(ds, tmp_path / f"d{suffix}"))
    pd.testing.assert_frame_equal(back.to_frame(), ds.to_frame())
    assert [d.demo_id for d in back] == ["nan", "NULL", "#N/A", "1.0"]


def test_empty_demo_id_is_refused_not_written():
    """An empty demo_id reads back as a missing value: refused when the set is built."""
    with pytest.raises(DemonstrationFormatError, match="demo_id '': is empty"):
        DemonstrationSet([_demo("")])


def test_demo_ids_mixing_text_and_integers_refused():
    """1 and '1' are one id once written to a CSV: a set mixing the two types is refused."""
    with pytest.raises(DemonstrationFormatError, match="mixes text and integer"):
        DemonstrationSet([_demo(1), _demo("1", env={"box_size": 2.0})])


# One reading of columns and words -------------------------------------------------------------


LOOK_ALIKES = {
    "leading space": (" env_box_size", "env_box_size"),
    "capitalised env": ("Env_box_size", "env_box_size"),
    "upper-case env": ("ENV_box_size", "env_box_size"),
    "upper-case x": ("X", "x"),
    "trailing space t": ("t ", "t"),
    "demo id with a space": ("demo id", "demo_id"),
}


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
@pytest.mark.parametrize("case", sorted(LOOK_ALIKES))
def test_look_alike_column_refused_with_the_column_named(tmp_path, small, case, suffix):
    """' env_box_size', 'Env_box_size', 'ENV_box_size' were dropped silently, and so on."""
    bad, good = LOOK_ALIKES[case]
    frame = small.to_frame()
    if good in ("x", "t", "demo_id"):
        frame = frame.rename(columns={good: bad})
    else:
        frame = frame.rename(columns={"env_box_size": bad})
    path = tmp_path / f"d{suffix}"
    frame.to_csv(path, index=False) if suffix == ".csv" else frame.to_parquet(path)
    with pytest.raises(DemonstrationFormatError) as info:
        load_demonstrations(path)
    assert info.value.problem == "bad_column" and repr(bad) in str(info.value)
    _one_line(info.value)


def test_second_x_column_refused(tmp_path, small):
    """A second 'x' column was ignored (pandas renames it 'x.1')."""
    path = tmp_path / "d.csv"
    frame = small.to_frame()
    text = frame.to_csv(index=False).splitlines()
    rows = [text[0] + ",x"] + [r + ",0.5" for r in text[1:]]
    path.write_text("\n".join(rows) + "\n")
    with pytest.raises(DemonstrationFormatError, match="column 'x' appears twice") as info:
        load_demonstrations(path)
    assert info.value.problem == "bad_column"


def test_duplicate_env_column_refused_not_renamed(tmp_path, small):
    """A duplicated env column became a feature 'box_size.1'."""
    path = tmp_path / "d.csv"
    text = small.to_frame().to_csv(index=False).splitlines()
    rows = [text[0] + ",env_box_size"] + [r + ",3.0" for r in text[1:]]
    path.write_text("\n".join(rows) + "\n")
    with pytest.raises(DemonstrationFormatError, match="'env_box_size' appears twice"):
        load_demonstrations(path)
    frame = small.to_frame().assign(**{"env_box_size.1": 3.0})
    with pytest.raises(DemonstrationFormatError, match="repeats 'env_box_size'"):
        DemonstrationSet.from_frame(frame)


def test_env_prefix_alone_refused(small):
    """A column 'env_' made a feature named '' that no command can set."""
    with pytest.raises(DemonstrationFormatError, match="'env_': an environment feature name"):
        DemonstrationSet.from_frame(small.to_frame().assign(env_=1.0))


def test_parquet_timedelta_t_read_as_seconds(tmp_path, small):
    """A Parquet timedelta 't' was read as nanoseconds."""
    frame = small.to_frame()
    frame["t"] = pd.to_timedelta(frame["t"], unit="s")
    frame.to_parquet(tmp_path / "d.parquet")
    back = load_demonstrations(tmp_path / "d.parquet")
    for a, b in zip(back, small, strict=True):
        np.testing.assert_allclose(a.t, b.t, rtol=0, atol=1e-9)


@pytest.mark.parametrize("column", ["env_box_size", "x", "t"])
def test_parquet_bool_column_refused(tmp_path, small, column):
    """Bool columns were read as 0 / 1."""
    frame = small.to_frame()
    frame[column] = frame[column] > frame[column].median()
    frame.to_parquet(tmp_path / "d.parquet")
    with pytest.raises(DemonstrationFormatError, match=f"column '{column}' holds booleans"):
        load_demonstrations(tmp_path / "d.parquet")


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_sentence_without_words_refused_at_load(tmp_path, small, suffix):
    """A sentence '!!!' passed the loader and the fit crashed with a traceback."""
    frame = small.to_frame()
    first = frame["demo_id"] == frame["demo_id"].iloc[0]
    frame.loc[first, "sentence"] = "!!!"
    path = tmp_path / f"d{suffix}"
    frame.to_csv(path, index=False) if suffix == ".csv" else frame.to_parquet(path)
    with pytest.raises(DemonstrationFormatError, match="has no word") as info:
        load_demonstrations(path)
    assert info.value.problem == "bad_sentence"
    assert info.value.demo_id == frame["demo_id"].iloc[0]


def test_overlong_sentence_refused_at_load(tmp_path, small):
    """One 10,000-word sentence grew to 9 GB while fitting."""
    from phmm_pyro.data import MAX_SENTENCE_WORDS

    frame = small.to_frame()
    first = frame["demo_id"] == frame["demo_id"].iloc[0]
    frame.loc[first, "sentence"] = " ".join(f"w{i}" for i in range(10_000))
    frame.to_csv(tmp_path / "d.csv", index=False)
    with pytest.raises(DemonstrationFormatError, match="characters, more than") as info:
        load_demonstrations(tmp_path / "d.csv")
    assert info.value.problem == "bad_sentence" and info.value.demo_id is not None
    words = " ".join(["go"] * (MAX_SENTENCE_WORDS + 1))
    with pytest.raises(DemonstrationFormatError, match="101 words, more than the 100"):
        DemonstrationSet([_demo(sentence=words)])
    DemonstrationSet([_demo(sentence=" ".join(["go"] * MAX_SENTENCE_WORDS))])  # the limit


# No successful run writes what cannot be read: the data side ---------------------------------


def _with(dataset, index, **changes):
    demos = list(dataset)
    d = demos[index]
    fields = dict(demo_id=d.demo_id, sentence=d.sentence, primitive=d.primitive, t=d.t,
                  xy=d.xy, env=d.env)
    fields.update(changes)
    demos[index] = Demonstration(**fields)
    return DemonstrationSet(demos)


def _loader_would_refuse(dataset):
    """The model-file loader's rule on demonstration statistics (system.check_semantics):
    every primitive's durations, peak speed and path lengths positive finite numbers."""
    from phmm_pyro.invariants import InvariantEncoder
    from phmm_pyro.system import demonstration_summary

    stats, _ = demonstration_summary(dataset, InvariantEncoder("heading", 0.3))
    vals = [v for st in stats.values()
            for v in (*st["duration"], st["peak_speed"], *st["path_length"])]
    return not all(np.isfinite(v) and v > 0 for v in vals)


def test_stationary_demonstration_refused_before_fitting(small):
    """One stationary demonstration (x = y = 0): training exited 0 and wrote a model that
    every load refused ('demonstration statistics ... not positive numbers')."""
    from phmm_pyro.data import check_trainable

    d = small[3]
    bad = _with(small, 3, xy=np.zeros_like(d.xy))
    assert _loader_would_refuse(bad) and not _loader_would_refuse(small)
    with pytest.raises(DemonstrationFormatError, match="never moves") as info:
        check_trainable(bad)
    assert info.value.problem == "stationary" and info.value.demo_id == d.demo_id
    _one_line(info.value)
    assert check_trainable(small) is small


def test_near_stationary_demonstration_refused(small, rng):
    """Sensor noise only (0.5 mm about a fixed point) is not a motion."""
    from phmm_pyro.data import check_trainable

    d = small[5]
    noisy = _with(small, 5, xy=0.0005 * rng.normal(size=d.xy.shape))
    with pytest.raises(DemonstrationFormatError, match="near-stationary") as info:
        check_trainable(noisy)
    assert info.value.demo_id == d.demo_id


def test_tiny_time_step_refused_before_fitting(small):
    """A 1e-12 s time step was accepted at training and refused only later by generate."""
    from phmm_pyro.data import check_trainable

    d = small[2]
    t = d.t.copy()
    t[1] = 1e-12
    with pytest.raises(DemonstrationFormatError, match="time step 1e-12 s") as info:
        check_trainable(_with(small, 2, t=t))
    assert info.value.problem == "time_step_too_small" and info.value.demo_id == d.demo_id


def test_overflowing_positions_refused_before_fitting(small):
    from phmm_pyro.data import check_trainable

    d = small[0]
    xy = d.xy.copy()
    xy[::2] = 1e308
    xy[1::2] = -1e308
    with pytest.raises(DemonstrationFormatError, match="positions too large"):
        check_trainable(_with(small, 0, xy=xy))


def test_single_demonstration_primitive_flagged(small):
    """A primitive with one demonstration ignored the environment and was never flagged."""
    from phmm_pyro.data import teaching_gaps

    one = DemonstrationSet([d for d in small if d.primitive != "turn left"]
                           + [next(d for d in small if d.primitive == "turn left")])
    gaps = teaching_gaps(one)
    assert gaps["turn left"] and gaps["turn left"].n_demos == 1
    msgs = gaps["turn left"].messages()
    assert any("single demonstration" in m for m in msgs)
    assert any("the box_size was never varied for this primitive" in m for m in msgs)
    assert not gaps["go straight"] and gaps["go straight"].messages() == []


def test_never_varied_environment_flagged_at_generation():
    """Three plain demos in box 2 (the new-primitive protocol): training says the box was
    never varied, and a query at another box says so again; at box 2 nothing is said."""
    from phmm_pyro.data import TeachingGap, teaching_gaps
    from phmm_pyro.library import few_demo_dataset

    data = few_demo_dataset(make_navigation_dataset(seed=0),
                            primitive="go behind the box left", n_demos=3,
                            env={"box_size": 2.0})
    gaps = teaching_gaps(data)
    gap = gaps["go behind the box left"]
    assert gap.constant_env == {"box_size": 2.0} and gap.n_demos == 3
    assert [p for p, g in gaps.items() if g] == ["go behind the box left"]
    assert "never varied" in gap.query_warnings({"box_size": 3.0})[0]
    assert gap.query_warnings({"box_size": 2.0}) == []
    back = TeachingGap.from_dict(__import__("json").loads(__import__("json").dumps(
        gap.to_dict())))
    assert back == gap
    from phmm_pyro.errors import ModelFileError

    with pytest.raises(ModelFileError, match="constant_env"):
        TeachingGap.from_dict(dict(gap.to_dict(), constant_env={"box_size": float("nan")}))


# Error types ---------------------------------------------------------------------------------


def test_data_errors_are_the_librarys_own_type(tmp_path):
    from phmm_pyro.errors import DataError, PhmmError

    (tmp_path / "x.csv").write_text("demo_id,sentence\n")
    with pytest.raises(DataError) as info:
        load_demonstrations(tmp_path / "x.csv")
    assert isinstance(info.value, PhmmError) and isinstance(info.value, ValueError)
    assert isinstance(info.value, DemonstrationFormatError)


# The vocabulary's cost grows at most linearly with its size ----------------------------------


def _vocabulary_pairs(n_words, n_symbols=10, words_per_sentence=10, seed=0):
    rng = np.random.default_rng(seed)
    n_sent = max(n_words // words_per_sentence * 2, n_symbols)
    symbols, sentences = [], []
    for i in range(n_sent):
        s = f"sym{i % n_symbols}"
        words = [f"w{j}" for j in rng.choice(n_words, words_per_sentence, replace=False)]
        symbols.append(s)
        sentences.append(" ".join([s, *words]))
    return symbols, sentences


def _state_bytes(model):
    arrays, _ = model.state_dict()
    return sum(np.asarray(a).nbytes for a in arrays.values())


def test_bigram_file_grows_linearly_with_the_vocabulary():
    """The bigram table was dense (V + 3)^2: 53 KB -> 3.2 MB at 300 words -> 33 MB at 1000."""
    from phmm_pyro.language import BigramModel

    sizes = {}
    for v in (300, 3000):
        sizes[v] = _state_bytes(BigramModel().fit(_vocabulary_pairs(v)[1]))
    # ten times the words (and the text): about ten times the bytes, not a hundred
    assert sizes[3000] < 15 * sizes[300], sizes
    assert sizes[3000] < 1_000_000, sizes


@pytest.mark.parametrize("kind", ["latent", "naive"])
def test_language_model_state_linear_in_the_vocabulary(kind):
    from phmm_pyro.language import make_language_model

    sizes = {v: _state_bytes(make_language_model(kind, **({"n_restarts": 1} if kind == "latent"
                                                          else {})).fit(*_vocabulary_pairs(v)))
             for v in (300, 3000)}
    assert sizes[3000] < 15 * sizes[300], sizes
