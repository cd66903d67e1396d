"""Outputs a robot can follow: the policy table (query or file -> exit status, message,
what was written), bounded and obstacle-clearing generation, ambiguity, model-file integrity.

The table below is the README's "What generate refuses" section; each row runs the command
in-process (config composed as the console script would, errors as it reports them).
"""

import json
import warnings

import numpy as np
import pandas as pd
import pytest

from phmm_pyro import ModelFileError, MotionLanguageSystem
from phmm_pyro.data import make_navigation_dataset, save_demonstrations
from phmm_pyro.scenarios import scenario_from_config
from phmm_pyro.system import (
    AmbiguousQueryError,
    GenerationError,
    GenerationPolicy,
    clear_obstacles,
    invariant_columns,
)

NAV = {"_target_": "phmm_pyro.scenarios.NavigationScenario", "seed": 0, "n_per_primitive": 9}


@pytest.fixture(scope="session")
def small():
    """A small system on the navigation scenario (9 demos per primitive, 4 states)."""
    from phmm_pyro.models import ConvergenceWarning

    data = make_navigation_dataset(seed=0, n_per_primitive=9)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        system = MotionLanguageSystem.fit(data, n_states=4, thmm_kwargs={"max_iter": 15},
                                          config={"data": NAV},
                                          obstacles=scenario_from_config({"data": NAV}).obstacles)
    return system, data


@pytest.fixture(scope="session")
def model_file(small, tmp_path_factory):
    return small[0].save(tmp_path_factory.mktemp("model") / "model.safetensors")


def cli(name, overrides, capsys):
    """Run ``phmm-NAME OVERRIDES`` in-process: (exit status, stdout, stderr lines)."""
    import importlib

    from phmm_pyro.cli import compose_config
    from phmm_pyro.cli.common import one_line_errors

    module = importlib.import_module(f"phmm_pyro.cli.{name}")
    status = 0
    capsys.readouterr()
    try:
        cfg = compose_config(name, overrides)
        with one_line_errors():
            getattr(module, name)(cfg)
    except SystemExit as e:
        status = e.code
    out = capsys.readouterr()
    return status, out.out, [ln for ln in out.err.splitlines() if ln.strip()]


# query / file                      exit  message on stderr (one line each)    written
POLICY = [
    ("missing query", [], 2, "error: missing query=", ()),
    ("out= a directory", ["query='turn left'", "env.box_size=2", "out={tmp}"], 2,
     "is a directory", ()),
    ("plot=x.gif", ["query='turn left'", "env.box_size=2", "plot={tmp}/x.gif"], 2,
     "unsupported file type", ()),
    ("box 1e9", ["query='turn left'", "env.box_size=1e9", "out={tmp}/t.csv"], 0,
     "warning: clamped box_size = 1e+09 to 5", ("t.csv",)),
    ("box 1000", ["query='turn left'", "env.box_size=1000", "out={tmp}/t.csv"], 0,
     "warning: clamped box_size = 1000 to 5", ("t.csv",)),
    ("box 0", ["query='turn left'", "env.box_size=0", "out={tmp}/t.csv"], 2,
     "error: environment feature 'box_size' = 0", ()),
    ("box -5", ["query='turn left'", "env.box_size=-5", "out={tmp}/t.csv"], 2,
     "error: environment feature 'box_size' = -5", ()),
    ("box 4 (extrapolated, in the margin)", ["query='turn left'", "env.box_size=4",
                                             "out={tmp}/t.csv"], 0,
     "warning: extrapolating in env:box_size = 4", ("t.csv",)),
    ("box 1e9, strict", ["query='turn left'", "env.box_size=1e9", "strict=true",
                         "out={tmp}/t.csv"], 2, "error: strict: clamped box_size", ()),
    ("two primitives named", ["query='turn left and go straight'", "env.box_size=2",
                              "out={tmp}/t.csv"], 0,
     "warning: ambiguous: the sentence names more than one primitive", ("t.csv",)),
    ("two primitives named, strict", ["query='turn left and go straight'", "strict=true",
                                      "env.box_size=2", "out={tmp}/t.csv"], 2,
     "error: ambiguous (strict)", ()),
    ("stop-words only", ["query=the", "env.box_size=2", "out={tmp}/t.csv"], 2,
     "error: ambiguous: 'the' names no primitive", ()),
    ("no known word", ["query='fly away'", "env.box_size=2", "out={tmp}/t.csv"], 2,
     "error: no known word", ()),
    ("env value true", ["query='turn left'", "env.box_size=true"], 2,
     "error: environment feature 'box_size' must be a number", ()),
    ("env value text", ["query='turn left'", "env.box_size=big"], 2,
     "error: environment feature 'box_size' must be a number", ()),
    ("plot=x.pdf", ["query='turn left'", "env.box_size=2", "plot={tmp}/x.pdf"], 0, None,
     ("x.pdf",)),
    ("plot=x.svg", ["query='go behind the box left'", "env.box_size=2",
                    "plot={tmp}/x.svg"], 0, None, ("x.svg",)),
]


@pytest.mark.parametrize("case,args,status,message,written", POLICY,
                         ids=[row[0] for row in POLICY])
def test_generate_policy_table(model_file, tmp_path, capsys, case, args, status, message,
                               written):
    args = [a.replace("{tmp}", str(tmp_path)) for a in args]
    code, _, err = cli("generate", [f"model_path={model_file}", *args], capsys)
    assert code == status, (case, err)
    errors = [ln for ln in err if ln.startswith("error:")]
    if status == 2:
        assert len(err) == 1 and len(errors) == 1, err  # one line, no traceback
    if message is not None:
        assert any(message in ln for ln in err), (case, err)
    if status == 0 and message is None:
        assert err == [], err  # honoured as asked: silent
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(written)
    for name in written:
        data = (tmp_path / name).read_bytes()
        if name.endswith(".csv"):
            traj = pd.read_csv(tmp_path / name)
            assert (traj["speed"] >= 0).all() and np.isfinite(traj.to_numpy()).all()
        else:
            magic = {".pdf": b"%PDF", ".svg": b"<?xml", ".png": b"\x89PNG"}
            assert data.startswith(magic[name[name.rindex("."):]])


def test_other_commands_refuse_bad_paths_before_work(model_file, small, tmp_path, capsys):
    code, _, err = cli("make_dataset", [f"out={tmp_path}/x.xlsx"], capsys)
    assert code == 2 and len(err) == 1 and "unsupported file type '.xlsx'" in err[0]
    assert list(tmp_path.iterdir()) == []
    demos = save_demonstrations(small[1], tmp_path / "demos.csv")
    code, _, err = cli("describe", [f"model_path={model_file}", f"trajectory={demos}",
                                    "env.box_size=2"], capsys)
    assert code == 2 and len(err) == 1 and "holds 63 demonstrations" in err[0] and \
        "demo_id=" in err[0]
    first = str(next(iter(small[1])).demo_id)
    code, _, err = cli("describe", [f"model_path={model_file}", f"trajectory={demos}",
                                    f"demo_id={first}", "env.box_size=2"], capsys)
    assert code == 0, err
    code, _, err = cli("evaluate", [f"model_path={model_file}", f"out={tmp_path}"], capsys)
    assert code == 2 and "is a directory" in err[0]
    code, _, err = cli("describe", [f"trajectory={demos}"], capsys)
    assert code == 2 and err == ["error: missing model_path=: give "
                                 "model_path=PATH/model.safetensors"]


def test_train_refuses_a_misspelt_holdout_before_fitting(tmp_path, capsys):
    import time

    from phmm_pyro.cli.train import train

    t0 = time.perf_counter()
    from phmm_pyro.cli import compose_config

    cfg = compose_config("train", ["data.n_per_primitive=3", "holdout=[go behind the box lft]"])
    with pytest.raises(SystemExit) as e:
        train(cfg, out_dir=tmp_path)
    err = capsys.readouterr().err.strip().splitlines()
    assert e.value.code == 2 and len(err) == 1
    assert "unknown primitive 'go behind the box lft'; did you mean 'go behind the box " \
           "left'?" in err[0]
    assert time.perf_counter() - t0 < 30 and not (tmp_path / "model.safetensors").exists()
    cfg = compose_config("train", ["data.n_per_primitive=3", "+data.primitives=[]"])
    with pytest.raises(SystemExit) as e:
        train(cfg, out_dir=tmp_path)
    assert e.value.code == 2 and "no demonstrations" in capsys.readouterr().err


# Library level -------------------------------------------------------------------------------


@pytest.mark.parametrize("value,match", [(True, "must be a number, got bool"),
                                         ("2", "must be a number, got str"),
                                         (None, "must be a number, got NoneType"),
                                         (np.bool_(False), "must be a number")])
def test_api_rejects_non_numeric_environment_values(small, value, match):
    with pytest.raises(TypeError, match=f"'box_size' {match}"):
        small[0].generate("turn left", {"box_size": value})


def test_extreme_boxes_are_bounded_and_flagged(small):
    system, data = small
    fastest = max(v["peak_speed"] for v in system.demo_stats.values())
    for box in (1e9, 1000.0):
        r = system.generate("turn left", {"box_size": box})
        assert r.clamped == {"box_size": (box, 5.0)} and r.theta[-1] == 5.0
        assert any(w.startswith("clamped box_size") for w in r.warnings)
        assert (r.trajectory["speed"] >= 0).all()
        assert r.trajectory["speed"].max() <= 2 * fastest
    for box in (0.0, -5.0):
        with pytest.raises(GenerationError, match="positive"):
            system.generate("turn left", {"box_size": box})
    # the paper's extrapolation queries stay unclamped
    for box in (0.8, 4.0, 5.0):
        r = system.generate("go behind the box left", {"box_size": box})
        assert r.clamped == {} and r.extrapolated == ["env:box_size"]


def test_policy_bounds_refuse_what_cannot_be_honoured(small):
    system, _ = small
    r = system.generate("go straight", {"box_size": 2.0})
    stats = system.demo_stats["go straight"]
    assert stats["duration"][0] / 3 <= r.duration <= stats["duration"][1] * 3
    peak = r.trajectory["speed"].max()

    def limited(**policy):
        """The same system with the fastest demonstration at a third of this motion's peak."""
        return MotionLanguageSystem(
            system.library, system.language_model, system.bigram, system.training_sentences,
            system.config, system.env_ranges,
            {**system.demo_stats, "go straight": {**stats, "peak_speed": peak / 3}},
            system.demos, GenerationPolicy(peak_speed_factor=1.0, **policy))

    slow = limited().generate("go straight", {"box_size": 2.0})
    assert slow.trajectory["speed"].max() <= peak / 3 * (1 + 1e-9)
    assert slow.duration == pytest.approx(3 * r.duration, rel=0.01)
    assert any("limited" in w for w in slow.warnings)
    # the path is the same, only slower
    np.testing.assert_allclose(slow.trajectory[["x", "y"]].iloc[-1],
                               r.trajectory[["x", "y"]].iloc[-1], atol=1e-3)
    assert 3 * r.duration > 1.1 * stats["duration"][1]
    with pytest.raises(GenerationError, match="would last"):
        limited(duration_factor=1.1).generate("go straight", {"box_size": 2.0})
    with pytest.raises(GenerationError, match="strict: peak speed"):
        limited(strict=True).generate("go straight", {"box_size": 2.0})
    with pytest.raises(ValueError, match="min_probability"):
        GenerationPolicy(min_probability=2.0)


def test_ambiguity(small):
    system, _ = small
    r = system.generate("turn left and go straight", {"box_size": 2.0})
    assert r.ambiguous and "more than one primitive" in r.ambiguity
    assert any(w.startswith("ambiguous") for w in r.warnings)
    with pytest.raises(AmbiguousQueryError, match="names no primitive"):
        system.generate("the", {"box_size": 2.0})
    with pytest.raises(AmbiguousQueryError, match="names no primitive"):
        system.generate("please fast", {"box_size": 2.0})
    with pytest.raises(AmbiguousQueryError, match="strict"):
        system.generate("turn left and go straight", {"box_size": 2.0}, strict=True)
    low = system.generate("box", {"box_size": 2.0})
    assert low.ambiguous and "min_probability" in low.ambiguity
    for sentence in {d.sentence for d in small[1]}:  # every training sentence is clear
        assert not system.generate(sentence, {"box_size": 2.0}).ambiguous, sentence
    # an explicit primitive is not a language question
    assert not system.generate("box", {"box_size": 2.0}, primitive="turn left").ambiguous


def test_output_columns_come_from_the_invariants(small):
    system, _ = small
    for q in ("turn left slow", "go behind the box right fast", "go straight"):
        r = system.generate(q, {"box_size": 2.0})
        tr = r.trajectory
        assert list(tr.columns) == ["t", "x", "y", "speed", "curvature"]
        assert (tr["speed"] >= 0).all() and np.isfinite(tr["curvature"]).all()
        # the path's own turning (true curvature of these paths is below ~3 1/m)
        assert np.abs(tr["curvature"]).max() < 10, q
    # heading -> curvature: a circle of radius 0.5 driven at 1 m/s has curvature 2
    t = np.linspace(0, 1, 101)
    v, k = invariant_columns(t, np.ones(101), 2.0 * t, "heading", 0.2)
    np.testing.assert_allclose(k[:-1], 2.0)
    v, k = invariant_columns(t, np.r_[0.0, np.ones(99), -0.01], 2.0 * t, "heading", 0.2)
    assert v.min() == 0 and k[0] == 0  # at rest: no spike


def test_detours_clear_the_box(small):
    from phmm_pyro.data.navigation import DETOUR_PRIMITIVES, box_rectangle

    system, _ = small
    assert [p for p in system.primitives if system.avoids_obstacles(p)] == \
        list(DETOUR_PRIMITIVES)
    for p in DETOUR_PRIMITIVES:
        for adverb in ("", " fast", " slow"):
            for box in (0.8, 1.0, 2.0, 3.0, 4.0, 5.0):
                xy = system.generate(p + adverb, {"box_size": box}).trajectory[["x", "y"]]
                cx, cy, side = box_rectangle(box)
                inside = (np.abs(xy["x"] - cx) < side / 2) & (np.abs(xy["y"] - cy) < side / 2)
                assert not inside.any(), (p + adverb, box)


def test_clear_obstacles_is_smooth_and_keeps_the_start():
    y = np.linspace(0, 2, 201)
    xy = np.column_stack([0.1 * np.sin(np.pi * y / 2), y])  # grazes a box at x in [0, 0.2]
    box = (0.0, 0.8, 0.2, 1.2)
    out, moved = clear_obstacles(xy, [box], margin=0.0)
    inside = (out[:, 0] > 0) & (out[:, 0] < 0.2) & (out[:, 1] > 0.8) & (out[:, 1] < 1.2)
    assert not inside.any() and moved > 0.09
    np.testing.assert_array_equal(out[0], xy[0])
    second = np.diff(out, 2, axis=0)
    assert np.abs(second).max() < 0.01  # no kinks
    same, moved = clear_obstacles(xy, [(1.0, 0.8, 1.2, 1.2)])
    assert moved == 0 and np.array_equal(same, xy)


def test_plot_shows_nearest_demos_in_the_format_asked(small, tmp_path):
    from phmm_pyro.plotting import plot_generated

    system, _ = small
    r = system.generate("go behind the box left slow", {"box_size": 2.0})
    demos = system.nearest_demos(r.primitive, r.theta, k=3)
    assert len(demos) == 3
    # nearest in theta: the same adverb and box size first
    own = [d for d in small[1].by_primitive(r.primitive)
           if d.sentence.endswith("slow") and d.env["box_size"] == 2.0]
    assert own and np.allclose(demos[0][0], own[0].xy[0], atol=1e-9)
    plot_generated(r, tmp_path / "p.pdf", demos=demos)
    assert (tmp_path / "p.pdf").read_bytes()[:4] == b"%PDF"
    with pytest.raises(ValueError, match="unsupported figure format"):
        plot_generated(r, tmp_path / "p.jpg")


# The model file ------------------------------------------------------------------------------


def _tensor_region(path):
    import struct

    blob = path.read_bytes()
    n = struct.unpack("<Q", blob[:8])[0]
    return blob, 8 + n


@pytest.mark.parametrize("fraction", [0.0, 0.13, 0.5, 0.77, 0.999])
def test_one_flipped_byte_in_the_tensors_is_refused(model_file, tmp_path, fraction):
    blob, start = _tensor_region(model_file)
    i = start + int(fraction * (len(blob) - start - 1))
    bad = bytearray(blob)
    bad[i] ^= 0x01
    path = tmp_path / "flipped.safetensors"
    path.write_bytes(bytes(bad))
    with pytest.raises(ModelFileError, match="fails its sha256 check"):
        MotionLanguageSystem.load(path)


def test_every_997th_byte_xored_is_refused(model_file, tmp_path):
    blob, start = _tensor_region(model_file)
    bad = bytearray(blob)
    for i in range(start, len(bad), 997):
        bad[i] ^= 0xFF
    path = tmp_path / "x.safetensors"
    path.write_bytes(bytes(bad))
    with pytest.raises(ModelFileError, match="sha256"):
        MotionLanguageSystem.load(path)


def _rewrite(src, dst, edit_arrays=None, edit_meta=None, edit_text=None, rehash=True):
    """A file with edited tensors or metadata, re-hashed consistently (what a bug or a
    careful forger would write: the semantic checks must catch it) or not (``rehash``)."""
    import hashlib

    from safetensors import safe_open
    from safetensors.numpy import save_file

    from phmm_pyro.system import tensor_digests

    with safe_open(str(src), framework="numpy") as fh:
        header = dict(fh.metadata())
        arrays = {k: fh.get_tensor(k).copy() for k in fh.keys()}
    if edit_arrays:
        edit_arrays(arrays)
    if edit_meta:
        meta = json.loads(header["meta"])
        edit_meta(meta)
        header["meta"] = json.dumps(meta)
    if edit_text:
        header["meta"] = edit_text(header["meta"])
    if rehash:
        header["sha256"] = json.dumps(tensor_digests(arrays))
        header["meta_sha256"] = hashlib.sha256(header["meta"].encode()).hexdigest()
    save_file(arrays, str(dst), metadata=header)
    return dst


def test_semantic_checks_name_the_part(model_file, tmp_path):
    def negative_transition(a):
        a["primitive/0/thmm/trans"][0, 0] = -0.2
        a["primitive/0/thmm/trans"][0, 1] = 1.2

    def row_sum(a):
        a["primitive/1/thmm/trans"][2, 2] *= 0.5

    def not_pd(a):
        a["primitive/2/thmm/covs"][0, 0] = -np.eye(a["primitive/2/thmm/covs"].shape[-1])

    def names(m):
        m["language"]["symbols"][0] = "fly"

    def stats(m):
        m["demo_stats"].pop(next(iter(m["demo_stats"])))

    def durations(m):
        st = m["demo_stats"][next(iter(m["demo_stats"]))]
        st["durations"] = st["durations"][:-1]

    cases = [
        (dict(edit_arrays=negative_transition), "transition matrix: probabilities outside"),
        (dict(edit_arrays=row_sum), "transition matrix: row"),
        (dict(edit_arrays=not_pd), "not positive definite"),
        (dict(edit_meta=names), "primitive names differ between the library"),
        (dict(edit_meta=stats), "demonstration statistics"),
        (dict(edit_meta=durations), "one positive number per stored demonstration"),
        (dict(edit_arrays=row_sum, rehash=False), "fails its sha256 check"),
        (dict(edit_text=lambda t: t.replace('"vocabulary": [', '"vocabulary": ["zz", '),
              rehash=False), "metadata fails its sha256"),
    ]
    for i, (kw, match) in enumerate(cases):
        path = _rewrite(model_file, tmp_path / f"{i}.safetensors", **kw)
        with pytest.raises(ModelFileError, match=match):
            MotionLanguageSystem.load(path)


def test_deeply_nested_metadata_is_refused(model_file, tmp_path):
    deep = '"deep": ' + '{"x": ' * 5000 + "{}" + "}" * 5000 + ", "
    path = _rewrite(model_file, tmp_path / "deep.safetensors",
                    edit_text=lambda t: t.replace('"config": {', '"config": {' + deep, 1))
    with pytest.raises(ModelFileError, match="metadata"):
        MotionLanguageSystem.load(path)


def test_cli_reports_a_corrupted_file_in_one_line(model_file, tmp_path, capsys):
    blob, start = _tensor_region(model_file)
    bad = bytearray(blob)
    bad[start + 100] ^= 0x10
    path = tmp_path / "bad.safetensors"
    path.write_bytes(bytes(bad))
    code, _, err = cli("generate", [f"model_path={path}", "query='turn left'",
                                    "env.box_size=2", f"out={tmp_path}/t.csv"], capsys)
    assert code == 2 and len(err) == 1 and "fails its sha256 check" in err[0]
    assert not (tmp_path / "t.csv").exists()


@pytest.mark.slow
def test_default_model_must_show():
    """The issue's checks on the default model (seed 0, 25 demos per primitive)."""
    from phmm_pyro.data.navigation import DETOUR_PRIMITIVES, box_rectangle
    from phmm_pyro.models import ConvergenceWarning

    data = make_navigation_dataset(seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        config = {"data": {**NAV, "n_per_primitive": 25}}
        # the scene's obstacles are injected, as the commands do (cli.common.load_system)
        system = MotionLanguageSystem.fit(data, config=config,
                                          obstacles=scenario_from_config(config).obstacles)
    for box in (1e9, 1000.0, 0.0, -5.0):
        for prim in system.primitives:
            try:
                r = system.generate(prim, {"box_size": box})
            except GenerationError:
                # Refused: a box of no size, or one so large that it covers the start, which
                # no motion can clear.
                _, cy, side = box_rectangle(box) if box > 0 else (0.0, 0.0, 0.0)
                assert box <= 0 or abs(cy) < side / 2, (prim, box)
                continue
            assert r.warnings and (r.trajectory["speed"] >= 0).all()
            assert r.trajectory["speed"].max() <= 2 * system.demo_stats[prim]["peak_speed"]
    for p in DETOUR_PRIMITIVES:
        for adverb in ("", " fast", " slow"):
            for box in (0.8, 1.0, 2.0, 3.0, 4.0, 5.0):
                r = system.generate(p + adverb, {"box_size": box})
                xy = r.trajectory[["x", "y"]].to_numpy()
                cx, cy, side = box_rectangle(box)
                assert not ((np.abs(xy[:, 0] - cx) < side / 2)
                            & (np.abs(xy[:, 1] - cy) < side / 2)).any(), (p + adverb, box)
                assert (r.trajectory["speed"] >= 0).all()
    assert system.generate("turn left and go straight", {"box_size": 2.0}).ambiguous
    with pytest.raises(AmbiguousQueryError):
        system.generate("the", {"box_size": 2.0})
