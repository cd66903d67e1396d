"""Issue 20, the defects of the files, the command line and the system layer: one test per
defect, named after it (each failed on the code before the fix).

The model is one small navigation system shared by the module (9 demos per primitive, 3
states); tampered model files are rewritten here with their digests recomputed by hand
(sha256 of dtype, shape and bytes, as the format documents), as whoever edits a file would.
"""

import hashlib
import importlib
import json
import os
import subprocess
import sys
import warnings

import numpy as np
import pandas as pd
import pytest

from phmm_pyro import MotionLanguageSystem
from phmm_pyro.data import Demonstration, DemonstrationSet, make_navigation_dataset
from phmm_pyro.errors import ModelFileError, PhmmError, QueryError

NAV = {"_target_": "phmm_pyro.scenarios.NavigationScenario", "seed": 0, "n_per_primitive": 9}
TINY_TRAIN = ["n_states=3", "thmm.max_iter=5", "evaluate=false"]


@pytest.fixture(scope="module")
def tiny():
    from phmm_pyro.models import ConvergenceWarning
    from phmm_pyro.scenarios import scenario_from_config

    data = make_navigation_dataset(seed=0, n_per_primitive=9)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        return MotionLanguageSystem.fit(data, n_states=3, thmm_kwargs={"max_iter": 10},
                                        config={"data": NAV},
                                        obstacles=scenario_from_config({"data": NAV}).obstacles)


@pytest.fixture(scope="module")
def model(tiny, tmp_path_factory):
    return tiny.save(tmp_path_factory.mktemp("io_model") / "model.safetensors")


def rewrite(src, dst, meta=None, arrays=None):
    """``src`` with its metadata / tensors edited by ``meta(dict)`` / ``arrays(dict)`` and
    every digest recomputed: a file that passes the checksums."""
    from safetensors import safe_open
    from safetensors.numpy import save

    with safe_open(str(src), framework="numpy") as fh:
        header = dict(fh.metadata())
        tensors = {k: fh.get_tensor(k) for k in fh.keys()}
    m = json.loads(header["meta"])
    if meta is not None:
        meta(m)
    if arrays is not None:
        arrays(tensors)
    text = json.dumps(m)

    def digest(a):
        a = np.ascontiguousarray(a)
        return hashlib.sha256(f"{a.dtype.str}{a.shape}".encode() + a.tobytes()).hexdigest()

    header.update(meta=text, meta_sha256=hashlib.sha256(text.encode()).hexdigest(),
                  sha256=json.dumps({k: digest(v) for k, v in tensors.items()}))
    dst.write_bytes(save({k: np.ascontiguousarray(v) for k, v in tensors.items()},
                         metadata=header))
    return dst


def cli(name, overrides, capsys):
    """``phmm-NAME OVERRIDES`` in-process: (exit status, stderr lines)."""
    from phmm_pyro.cli import compose_config
    from phmm_pyro.cli.common import one_line_errors

    module = importlib.import_module(f"phmm_pyro.cli.{name}")
    capsys.readouterr()
    status = 0
    try:
        cfg = compose_config(name, overrides)
        with one_line_errors():
            getattr(module, name)(cfg)
    except SystemExit as e:
        status = e.code
    return status, [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]


def trajectory_file(tiny, path, sentence="turn left"):
    res = tiny.generate(sentence, {"box_size": 2.0})
    res.trajectory[["t", "x", "y"]].to_csv(path, index=False)
    return path


# 1. No successful run writes what cannot be read ---------------------------------------------

def test_a_stationary_demonstration_is_refused_before_fitting(tmp_path, capsys, monkeypatch):
    from phmm_pyro.data import save_demonstrations

    data = make_navigation_dataset(seed=0, n_per_primitive=3)
    d = data[0]
    still = Demonstration(d.demo_id, d.sentence, d.primitive, d.t, np.zeros_like(d.pos), d.env)
    path = save_demonstrations(DemonstrationSet([still, *list(data)[1:]]), tmp_path / "d.csv")
    fitted = []
    monkeypatch.setattr(MotionLanguageSystem, "fit",
                        classmethod(lambda cls, *a, **k: fitted.append(1)))
    from phmm_pyro.cli import compose_config
    from phmm_pyro.cli.train import train

    with pytest.raises(SystemExit) as e:
        train(compose_config("train", ["data=file", f"data.path={path}", *TINY_TRAIN]),
              out_dir=tmp_path / "run")
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert e.value.code == 2 and len(err) == 1 and d.demo_id in err[0], err
    assert not fitted and not (tmp_path / "run" / "model.safetensors").exists()


def test_train_loads_its_model_file_back_before_exiting_0(tmp_path, capsys, monkeypatch):
    """A model the loader refuses (here: a semantic check made to fail) is not left behind
    by a run that says it succeeded."""
    import phmm_pyro.io.model_file as model_file
    from phmm_pyro.cli import compose_config
    from phmm_pyro.cli.train import train

    def refuse(system):
        raise ModelFileError("demonstration statistics of 'go straight': not positive numbers")

    monkeypatch.setattr(model_file, "check_semantics", refuse)
    with pytest.raises(SystemExit) as e:
        train(compose_config("train", ["data.n_per_primitive=3", *TINY_TRAIN]),
              out_dir=tmp_path)
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert e.value.code == 2 and "does not load back" in err[-1], err
    assert not (tmp_path / "model.safetensors").exists()


def test_a_primitive_never_varied_warns_at_training_and_generation(tmp_path, capsys):
    from phmm_pyro.models import ConvergenceWarning
    data = DemonstrationSet([d for d in make_navigation_dataset(seed=0, n_per_primitive=9)
                             if d.primitive != "go behind the box left"
                             or d.env["box_size"] == 2.0])
    from phmm_pyro.cli.train import _check_trainable

    _check_trainable(data)
    err = capsys.readouterr().err
    assert "warning: primitive 'go behind the box left': the box_size was never varied" in err
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        system = MotionLanguageSystem.fit(data, n_states=3, thmm_kwargs={"max_iter": 5})
    at_3 = system.generate("go behind the box left", {"box_size": 3.0}).warnings
    assert any("never varied for this primitive" in w for w in at_3), at_3
    at_2 = system.generate("go behind the box left", {"box_size": 2.0}).warnings
    assert not any("never varied" in w for w in at_2)


# 2. Loading runs nothing ---------------------------------------------------------------------

HOSTILE = [
    {"_target_": "phmm_pyro.scenarios.navigation_figures._csv", "path": "x/y/z.csv"},
    {"_target_": "phmm_pyro.scenarios.NavigationScenario", "n_per_primitive": 3000},
    {"_target_": "phmm_pyro.data.make_navigation_dataset", "n_per_primitive": 3000},
    {"_target_": "os.system", "command": "touch pwned"},
]


@pytest.mark.parametrize("data_node", HOSTILE, ids=lambda n: n["_target_"].rsplit(".", 1)[-1])
def test_loading_a_model_file_imports_and_calls_nothing_it_names(model, tmp_path, monkeypatch,
                                                                 data_node):
    from phmm_pyro.cli.common import load_system

    def edit(m):
        m["config"] = {**m["config"], "data": data_node,
                       "hook": {"_target_": "phmm_pyro.cli.train.train", "cfg": None}}
        m["unknown_key"] = {"_target_": "phmm_pyro.cli.train.train", "function": "os.system"}

    path = rewrite(model, tmp_path / "edited.safetensors", meta=edit)
    load_system(model)  # everything the loader itself needs is imported already
    calls = []
    monkeypatch.setattr(importlib, "import_module",
                        lambda *a, **k: calls.append(("import_module", a)))
    import hydra.utils

    monkeypatch.setattr(hydra.utils, "instantiate", lambda *a, **k: calls.append(("inst", a)))
    import phmm_pyro.scenarios.navigation as nav

    monkeypatch.setattr(nav, "make_navigation_dataset",
                        lambda *a, **k: calls.append(("dataset", k)))
    imported, active = [], [True]

    def hook(event, args):  # an audit hook cannot be removed: it goes quiet after the test
        if active and event == "import" and args[0] not in sys.modules:
            imported.append(args[0])

    sys.addaudithook(hook)
    cwd = os.getcwd()
    os.chdir(tmp_path)
    try:
        try:
            system, scenario = load_system(path)
        except PhmmError as e:  # refused in one line is fine too
            assert "\n" not in str(e)
        else:
            assert scenario is None or scenario.__class__.__name__ == "NavigationScenario"
            system.generate("turn left", {"box_size": 2.0})
    finally:
        os.chdir(cwd)
        active.clear()
    assert calls == [] and imported == [], (calls, imported)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["edited.safetensors"]


# 3. Writers that keep data -------------------------------------------------------------------

def _no_load(monkeypatch):
    """Loading the model means work started: make it fail loudly."""
    import phmm_pyro.cli.common as common

    commands = [importlib.import_module(f"phmm_pyro.cli.{n}") for n in ("generate", "evaluate")]

    def boom(*a, **k):
        raise AssertionError("the model was loaded before the output path was checked")

    monkeypatch.setattr(common, "load_system", boom)
    monkeypatch.setattr(MotionLanguageSystem, "load", classmethod(boom))
    for module in commands:
        monkeypatch.setattr(module, "load_system", boom)


@pytest.mark.parametrize("kind", ["read-only directory", "missing parent", "read-only file"])
@pytest.mark.parametrize("command", ["generate", "recognize", "make_dataset", "evaluate"])
def test_every_output_path_is_checked_before_the_work_starts(model, tiny, tmp_path, capsys,
                                                             monkeypatch, kind, command):
    locked = tmp_path / "locked"
    locked.mkdir()
    out = {"read-only directory": locked / "o.csv", "missing parent": tmp_path / "no" / "o.csv",
           "read-only file": locked / "o.csv"}[kind]
    if kind == "read-only file":
        out.write_text("keep me\n")
        out.chmod(0o444)
    else:
        locked.chmod(0o555)
    traj = trajectory_file(tiny, tmp_path / "traj.csv")
    _no_load(monkeypatch)
    import phmm_pyro.data as data_layer

    monkeypatch.setattr(data_layer, "make_navigation_dataset",
                        lambda *a, **k: pytest.fail("generated before the path was checked"))
    args = {"generate": [f"model_path={model}", "query='turn left'", "env.box_size=2"],
            "recognize": [f"model_path={model}", f"trajectory={traj}", "env.box_size=2"],
            "make_dataset": ["n_per_primitive=2"], "evaluate": [f"model_path={model}"]}[command]
    try:
        code, err = cli(command, [*args, f"out={out}"], capsys)
    finally:
        locked.chmod(0o755)
    assert code == 2 and len(err) == 1 and str(out.parent) in err[0], err
    if kind == "read-only file":
        assert out.read_text() == "keep me\n" and out.stat().st_mode & 0o777 == 0o444


def test_train_run_dir_that_is_a_file_or_read_only_is_one_line(tmp_path, capsys):
    from phmm_pyro.cli import compose_config
    from phmm_pyro.cli.train import train

    (tmp_path / "file").write_text("")
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        for run_dir in (tmp_path / "file", ro / "run"):
            with pytest.raises(SystemExit) as e:
                train(compose_config("train", TINY_TRAIN), out_dir=run_dir)
            err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
            assert e.value.code == 2 and len(err) == 1 and "run directory" in err[0], err
    finally:
        ro.chmod(0o755)


def test_plot_and_csv_are_written_together_or_not_at_all(model, tmp_path, capsys, monkeypatch):
    import phmm_pyro.plotting as plotting

    def broken(result, path, *a, **k):
        raise RuntimeError("the plotting library failed")

    monkeypatch.setattr(plotting, "plot_generated", broken)
    with pytest.raises(RuntimeError, match="plotting library failed"):
        cli("generate", [f"model_path={model}", "query='turn left'", "env.box_size=2",
                         f"out={tmp_path / 't.csv'}", f"plot={tmp_path / 't.png'}"], capsys)
    assert list(tmp_path.iterdir()) == []  # no CSV, no plot, no temporary file


def test_out_a_symlink_is_written_through_not_replaced(model, tmp_path, capsys):
    target = tmp_path / "real.csv"
    target.write_text("old\n")
    link = tmp_path / "link.csv"
    link.symlink_to(target)
    code, err = cli("generate", [f"model_path={model}", "query='turn left'", "env.box_size=2",
                                 f"out={link}"], capsys)
    assert code == 0, err
    assert link.is_symlink() and os.readlink(link) == str(target)
    assert list(pd.read_csv(target).columns)[:3] == ["t", "x", "y"]


def test_a_second_training_into_a_locked_run_dir_is_refused(tmp_path, capsys):
    """Another process holds the run directory's lock (as a running phmm-train does)."""
    from phmm_pyro.cli import compose_config
    from phmm_pyro.cli.train import train

    holder = subprocess.Popen(
        [sys.executable, "-c", "import fcntl, os, sys, time\n"
         f"fd = os.open({str(tmp_path / '.phmm-train.lock')!r}, os.O_RDWR | os.O_CREAT)\n"
         "fcntl.flock(fd, fcntl.LOCK_EX); os.write(fd, b'4242'); print('held', flush=True)\n"
         "time.sleep(60)"], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(SystemExit) as e:
            train(compose_config("train", TINY_TRAIN), out_dir=tmp_path)
    finally:
        holder.kill()
        holder.wait()
        holder.stdout.close()
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert e.value.code == 2 and len(err) == 1 and "in use by another training" in err[0]
    assert "4242" in err[0] and not (tmp_path / "model.safetensors").exists()


def test_temporary_files_are_removed_on_failure_and_stale_orphans_cleaned(tmp_path):
    from phmm_pyro.io.files import STALE_TMP_SECONDS, atomic_write

    out = tmp_path / "m.bin"
    orphan = tmp_path / ".m.bin.kill9.tmp"  # what a kill -9 during a save leaves
    orphan.write_bytes(b"half")
    old = os.path.getmtime(orphan) - 2 * STALE_TMP_SECONDS
    os.utime(orphan, (old, old))
    with pytest.raises(OSError, match="disk full"), atomic_write(out) as fh:
        fh.write(b"partial")
        raise OSError("disk full")
    assert list(tmp_path.iterdir()) == []
    fresh = tmp_path / ".m.bin.live.tmp"  # a write in progress elsewhere is left alone
    fresh.write_bytes(b"x")
    with atomic_write(out) as fh:
        fh.write(b"done")
    assert sorted(p.name for p in tmp_path.iterdir()) == [fresh.name, "m.bin"]


# 4. Errors that do not hide bugs ---------------------------------------------------------------

@pytest.mark.parametrize("bug", [KeyError("k"), TypeError("t"), ValueError("v"),
                                 IndexError("i")])
def test_a_bug_of_a_builtin_type_keeps_its_traceback(bug):
    from phmm_pyro.cli.common import error_message, one_line_errors

    assert error_message(bug) is None
    with pytest.raises(type(bug)), one_line_errors():
        raise bug


def test_the_library_errors_are_one_line(capsys):
    from phmm_pyro.cli.common import error_message, one_line_errors

    for exc in (QueryError("bad query\nmore"), ModelFileError("bad file"),
                FileNotFoundError("no file at x")):
        assert error_message(exc) == str(exc).splitlines()[0]
        with pytest.raises(SystemExit) as e, one_line_errors():
            raise exc
        assert e.value.code == 2
        assert capsys.readouterr().err == f"error: {str(exc).splitlines()[0]}\n"


def test_a_bug_inside_generate_is_a_traceback_not_an_error_line(model, tmp_path, capsys,
                                                                 monkeypatch):
    def bug(self, *a, **k):
        raise KeyError("internal table")

    monkeypatch.setattr(MotionLanguageSystem, "generate", bug)
    with pytest.raises(KeyError, match="internal table"):
        cli("generate", [f"model_path={model}", "query='turn left'", "env.box_size=2"], capsys)


# 5. Edited files are checked for meaning -------------------------------------------------------

def _ranges(value):
    def edit(m):
        m["env_ranges"] = value
    return edit


def _dtype(dtype):
    def edit(a):
        k = next(k for k in a if k.startswith("primitive/0/") and a[k].dtype == np.float64)
        a[k] = a[k].astype(dtype)
    return edit


@pytest.mark.parametrize("case,meta,arrays,match", [
    ("ranges [3, 1]", _ranges({"box_size": [3.0, 1.0]}), None, "not ordered"),
    ("NaN range", _ranges({"box_size": [float("nan"), 3.0]}), None, "finite"),
    ("empty ranges", _ranges({}), None, "do not match"),
    ("one-sided range", _ranges({"box_size": [1.0]}), None, "two finite numbers"),
    ("int64 tensor", None, _dtype(np.int64), "expected float64"),
    ("float16 tensor", None, _dtype(np.float16), "expected float64"),
    ("durations [5, 1]", lambda m: m["demo_stats"]["turn left"].update(duration=[5.0, 1.0]),
     None, "not ordered"),
])
def test_edited_files_with_recomputed_digests_are_checked_for_meaning(model, tmp_path, case,
                                                                      meta, arrays, match):
    path = rewrite(model, tmp_path / "edited.safetensors", meta=meta, arrays=arrays)
    with pytest.raises(ModelFileError, match=match) as e:
        MotionLanguageSystem.load(path)
    assert "\n" not in str(e.value)


# 6. The smaller items --------------------------------------------------------------------------

def test_recognize_a_header_only_csv_is_one_line(model, tmp_path, capsys):
    (tmp_path / "h.csv").write_text("t,x,y\n")
    code, err = cli("recognize", [f"model_path={model}", f"trajectory={tmp_path / 'h.csv'}",
                                  "env.box_size=2", f"out={tmp_path / 'r.csv'}"], capsys)
    assert code == 2 and err == [f"error: trajectory={tmp_path / 'h.csv'} has no samples "
                                 "(a header only?)"]


def test_recognize_requires_out_and_writes_nothing_unasked(model, tiny, tmp_path, capsys,
                                                           monkeypatch):
    traj = trajectory_file(tiny, tmp_path / "traj.csv")
    monkeypatch.chdir(tmp_path)
    code, err = cli("recognize", [f"model_path={model}", f"trajectory={traj}",
                                  "env.box_size=2"], capsys)
    assert code == 2 and err == ["error: missing out=: give out=recognized.csv"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["traj.csv"]


@pytest.mark.parametrize("command", ["generate", "describe", "recognize"])
def test_a_box_of_minus_5_is_refused_by_generate_describe_and_recognize(model, tiny, tmp_path,
                                                                        capsys, command):
    traj = trajectory_file(tiny, tmp_path / "traj.csv")
    args = {"generate": ["query='turn left'"], "describe": [f"trajectory={traj}"],
            "recognize": [f"trajectory={traj}", f"out={tmp_path / 'r.csv'}"]}[command]
    code, err = cli(command, [f"model_path={model}", *args, "env.box_size=-5"], capsys)
    assert code == 2 and err == ["error: environment feature 'box_size' = -5: every "
                                 "demonstration had it positive (1 to 3); a value <= 0 is not "
                                 "a scene the system was taught"]


def test_a_box_of_1e_17_leaks_no_obstacle_message(model, tmp_path, capsys):
    code, err = cli("generate", [f"model_path={model}", "query='go behind the box left'",
                                 "env.box_size=1e-17", f"out={tmp_path / 't.csv'}"], capsys)
    assert code == 0 and not any("obstacle (" in ln for ln in err), err
    assert np.isfinite(pd.read_csv(tmp_path / "t.csv")[["x", "y"]].to_numpy()).all()


def test_describe_with_a_box_of_1e308_is_a_clean_error(model, tiny, tmp_path, capsys):
    traj = trajectory_file(tiny, tmp_path / "traj.csv")
    code, err = cli("describe", [f"model_path={model}", f"trajectory={traj}",
                                 "env.box_size=1e308"], capsys)
    assert code == 2 and len(err) == 1 and "outside what describe can judge" in err[0], err


def test_api_describe_of_a_3_column_trajectory_on_a_2d_model_is_a_query_error(tiny):
    t = np.linspace(0, 1, 20)
    with pytest.raises(QueryError, match=r"2-D and needs \(N, 2\)"):
        tiny.describe((t, np.column_stack([t, t, t])), env={"box_size": 2.0})


@pytest.mark.parametrize("key", ["query", "sentence"])
def test_query_and_sentence_text_are_not_interpolated(key):
    from phmm_pyro.cli import compose_config

    name = "generate" if key == "query" else "recognize"
    for text in ("${oc.env:HOME}", "turn left ${oc.env:HOME}, fast"):
        assert compose_config(name, [f"{key}={text}"])[key] == text
        assert compose_config(name, [f"{key}='{text}'"])[key] == text


def test_contradictory_adverbs_are_flagged_as_ambiguous(tiny):
    from phmm_pyro.system import AmbiguousQueryError

    assert "never said together" in tiny.ambiguity("turn left fast slow")
    assert tiny.ambiguity("turn left fast") is None
    with pytest.raises(AmbiguousQueryError):
        tiny.generate("turn left fast slow", {"box_size": 2.0}, strict=True)


@pytest.mark.parametrize("overrides,match", [
    (["data=file", "data.path=demos.csv", "data.min_samples=1"], "data.min_samples=1"),
    (["data=file"], "missing data.path="),
])
def test_bad_data_settings_are_one_line_errors(tmp_path, capsys, overrides, match):
    from phmm_pyro.cli import compose_config
    from phmm_pyro.cli.train import train

    with pytest.raises(SystemExit) as e:
        train(compose_config("train", [*overrides, *TINY_TRAIN]), out_dir=tmp_path)
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert e.value.code == 2 and len(err) == 1 and match in err[0], err
