"""The trained system: Hydra configs, train/generate/describe/evaluate end to end, the
model file (round trip, determinism, refusal of bad files) and bad queries."""

import json
import subprocess
import sys
import warnings

import numpy as np
import pandas as pd
import pytest
from hydra.utils import instantiate

from phmm_pyro import ModelFileError, MotionLanguageSystem
from phmm_pyro.cli import compose_config
from phmm_pyro.cli.train import train

TINY = ["data.n_per_primitive=9", "n_states=4", "thmm.max_iter=15", "evaluate=false"]

GROUPS = {
    "model": ["generalized", "per_primitive", "thmm"],
    "dependency": ["gmm", "linear", "none"],
    "sharing": ["shared", "per_primitive"],
    "language": ["latent", "naive"],
    "data": ["navigation", "lasa", "file", "reach3d"],
    "features": ["curvature", "heading", "angular_rate", "direction3d", "position"],
    "time_axis": ["absolute", "phase"],
    "experiment": ["paper"],
}


def cfg_for(*overrides):
    return compose_config("train", overrides)


@pytest.mark.parametrize("group,option", [(g, o) for g, opts in GROUPS.items() for o in opts])
def test_every_config_group_composes_and_instantiates(group, option, tmp_path):
    overrides = [f"{group}={option}"]
    if option == "file":
        from phmm_pyro.data import make_navigation_dataset, save_demonstrations

        path = save_demonstrations(make_navigation_dataset(seed=0, n_per_primitive=2),
                                   tmp_path / "d.csv")
        overrides.append(f"data.path={path}")
    cfg = cfg_for(*overrides)
    for node in ("data", "features", "dependency", "language"):
        obj = instantiate(cfg[node])
        assert obj is not None
    if group == "data":
        data = instantiate(cfg.data).load()
        assert len(data) > 0 and data.dim == (3 if option == "reach3d" else 2)
    assert cfg.sharing.mode in ("shared", "per_primitive")
    assert cfg.time_axis.name in ("absolute", "phase")
    if group == "model":
        expected = {"generalized": ("GMMDependency", "shared"),
                    "per_primitive": ("LinearDependency", "per_primitive"),
                    "thmm": ("NoDependency", "per_primitive")}[option]
        assert cfg.dependency._target_.endswith(expected[0]) and cfg.sharing.mode == expected[1]
        if option != "thmm":  # effects with the speed pooled over the primitives
            from phmm_pyro.cli.train import _phmm_kwargs

            kw = _phmm_kwargs(cfg)
            assert kw["parametrisation"] == "effects" and kw["speed"] == "pooled"
    if option == "paper":
        assert list(cfg.holdout) == ["go behind the box left"] and cfg.paper_figures


def test_command_line_overrides_beat_the_model_preset():
    cfg = cfg_for("model=generalized", "dependency=linear")
    assert cfg.dependency._target_.endswith("LinearDependency")
    assert cfg.sharing.mode == "shared"


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = train(cfg_for("model=generalized", *TINY), out_dir=out)
    return res, out


def test_train_writes_model_and_metrics(trained):
    res, out = trained
    assert (out / "model.safetensors").is_file()
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["sentence_recognition"] == 1.0
    assert not list(out.glob(".*tmp"))


def test_save_load_generate_identical(trained, tmp_path):
    res, out = trained
    system = res["system"]
    loaded = MotionLanguageSystem.load(out / "model.safetensors", obstacles=system.obstacles)
    for q, env in [("go behind the box left fast", {"box_size": 2.0}),
                   ("turn right slow", {"box_size": 1.0}), ("go straight", {"box_size": 5.0})]:
        a, b = system.generate(q, env), loaded.generate(q, env)
        pd.testing.assert_frame_equal(a.trajectory, b.trajectory, check_exact=True)
        assert a.primitive == b.primitive and a.duration == b.duration
    # saving the loaded system reproduces the same tensors
    from safetensors.numpy import load_file

    loaded.save(tmp_path / "again.safetensors")
    first, again = load_file(out / "model.safetensors"), load_file(tmp_path / "again.safetensors")
    assert first.keys() == again.keys()
    for k in first:
        np.testing.assert_array_equal(first[k], again[k])


def _tensors(system):
    """Every tensor of the system's models (the tHMMs' parameters and the PHMMs' own)."""
    import torch

    out = []
    for p in system.library.phmms.values():
        out += list(p.thmm.params_)
        out += [v for v in vars(p).values() if isinstance(v, torch.Tensor)]
        out += [t for v in vars(p).values() if isinstance(v, tuple)
                for t in v if isinstance(t, torch.Tensor)]
    return out


def test_load_on_a_device(trained):
    import torch

    res, out = trained
    path = out / "model.safetensors"
    default = MotionLanguageSystem.load(path)
    for device in ("cpu", torch.device("cpu")):
        system = MotionLanguageSystem.load(path, device=device)
        assert system.device == torch.device("cpu")
        tensors = _tensors(system)
        assert len(tensors) > 4 * len(system.primitives)
        assert all(t.device.type == "cpu" for t in tensors)
        a = system.generate("turn right slow", {"box_size": 1.5})
        b = default.generate("turn right slow", {"box_size": 1.5})
        pd.testing.assert_frame_equal(a.trajectory, b.trajectory, check_exact=True)
    with pytest.raises(ValueError, match="not a torch device"):
        MotionLanguageSystem.load(path, device="nonsense")


def test_load_generate_and_online_set_up_create_no_tensor_on_the_default_device(trained):
    """Loading a model file, generating and setting up online recognition make every tensor
    with the model's device (the device trap of tests/test_device.py: on a GPU a factory
    call without ``device`` would land on the CPU). torch's ``meta`` device cannot hold a
    loaded model: loading checks values (Cholesky factors, f's anchor), which meta tensors
    do not have."""
    from test_device import WrongDeviceTrap

    from phmm_pyro.online import OnlineRecognizer

    with WrongDeviceTrap() as trap:
        system = MotionLanguageSystem.load(trained[1] / "model.safetensors", device="cpu")
        system.generate("turn left slow", {"box_size": 2.0})
        OnlineRecognizer(system, env={"box_size": 2.0}, sentence="turn left")
    assert trap.calls == [], sorted(set(trap.calls))
    tensors = _tensors(system)
    assert tensors and all(t.device.type == "cpu" for t in tensors)


def test_every_command_takes_a_device(trained, tmp_path):
    for name in ("train", "generate", "describe", "evaluate", "recognize"):
        assert "device" in compose_config(name), name
    model = trained[1] / "model.safetensors"
    proc = run("generate", f"model_path={model}", "query='turn left'", "env.box_size=2",
               f"out={tmp_path / 'a.csv'}", "device=cpu", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    proc = run("generate", f"model_path={model}", "query='turn left'", "env.box_size=2",
               f"out={tmp_path / 'b.csv'}", "device=abacus", cwd=tmp_path)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1 and "not a torch device" in lines[0], \
        proc.stderr
    assert not (tmp_path / "b.csv").exists()


def test_same_seed_same_model_tensors(trained, tmp_path):
    from safetensors.numpy import load_file

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        train(cfg_for("model=generalized", *TINY), out_dir=tmp_path)
    a = load_file(trained[1] / "model.safetensors")
    b = load_file(tmp_path / "model.safetensors")
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def test_python_api_results(trained):
    system = trained[0]["system"]
    r = system.generate("please go behind the box left, slow", env={"box_size": 2.0})
    assert r.primitive == "go behind the box left" and 0.5 < r.probability <= 1
    assert r.unknown_words == ("please",)
    assert list(r.trajectory.columns) == ["t", "x", "y", "speed", "curvature"]
    assert r.duration == pytest.approx(r.trajectory["t"].iloc[-1])
    assert r.extrapolated == []
    assert system.generate("turn left", env={"box_size": 7.0}).extrapolated == ["env:box_size"]
    batch = system.generate_batch([("turn left fast", {"box_size": 1.0}),
                                   ("go straight slow", {"box_size": 2.0})])
    single = system.generate("go straight slow", {"box_size": 2.0})
    pd.testing.assert_frame_equal(batch[1].trajectory, single.trajectory)
    d = system.describe(single.trajectory, env={"box_size": 2.0})
    assert d.primitive == "go straight"


@pytest.mark.parametrize("query,env,match", [
    ("turn left", {"box_size": 1.0, "height": 2.0}, "unknown environment feature"),
    ("turn left", {}, "missing environment feature"),
    ("turn left", {"box_size": float("inf")}, "finite"),
    ("", {"box_size": 1.0}, "empty sentence"),
    ("fly away", {"box_size": 1.0}, "no known word"),
])
def test_bad_queries_raise(trained, query, env, match):
    with pytest.raises(ValueError, match=match):
        trained[0]["system"].generate(query, env)


def run(command, *args, cwd):
    """``phmm-COMMAND ARGS`` (as ``python -m phmm_pyro.cli.COMMAND``: no PATH needed)."""
    return subprocess.run([sys.executable, "-m", f"phmm_pyro.cli.{command}", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=600)


@pytest.mark.parametrize("args,match", [
    (["env.box_size=1", "env.height=2"], "unknown environment feature"),
    ([], "missing environment feature"),
    (["env.box_size=nan"], "finite"),
    (["query=''", "env.box_size=1"], "empty sentence"),
    (["query='fly away'", "env.box_size=1"], "no known word"),
])
def test_cli_bad_queries_exit_nonzero_and_write_nothing(trained, tmp_path, args, match):
    model = trained[1] / "model.safetensors"
    out = tmp_path / "traj.csv"
    base = [f"model_path={model}", f"out={out}", f"plot={tmp_path / 'p.png'}"]
    if not any(a.startswith("query=") for a in args):
        base.append("query='turn left'")
    proc = run("generate", *base, *args, cwd=tmp_path)
    assert proc.returncode != 0
    lines = [ln for ln in proc.stderr.strip().splitlines() if ln]
    assert len(lines) == 1 and lines[0].startswith("error:") and match in lines[0], proc.stderr
    assert not out.exists() and not (tmp_path / "p.png").exists()


def test_cli_generate_describe_evaluate(trained, tmp_path):
    model = trained[1] / "model.safetensors"
    proc = run("generate", f"model_path={model}", "query='go behind the box left fast'",
               "env.box_size=2", f"out={tmp_path / 'traj.csv'}", f"plot={tmp_path / 't.png'}",
               cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "go behind the box left" in proc.stdout and "duration" in proc.stdout
    traj = pd.read_csv(tmp_path / "traj.csv")
    assert list(traj.columns) == ["t", "x", "y", "speed", "curvature"]
    assert (tmp_path / "t.png").read_bytes()[:4] == b"\x89PNG"
    proc = run("describe", f"model_path={model}", f"trajectory={tmp_path / 'traj.csv'}",
               "env.box_size=2", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "sentence:" in proc.stdout and "go behind the box left" in proc.stdout
    proc = run("evaluate", f"model_path={model}", f"out={tmp_path / 'm.csv'}", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    table = pd.read_csv(tmp_path / "m.csv")
    assert {"position_error_pct", "duration_error_pct", "group"} <= set(table.columns)


def test_cli_train_runs(tmp_path):
    proc = run("train", "model=thmm", *TINY, f"hydra.run.dir={tmp_path / 'run'}",
               cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert (tmp_path / "run" / "model.safetensors").is_file()
    assert "[4/4]" in proc.stdout


def test_truncated_and_corrupted_files_refused(trained, tmp_path):
    good = (trained[1] / "model.safetensors").read_bytes()
    for name, blob in {"truncated": good[: len(good) // 2], "garbage": b"\x00" * 100,
                       "empty": b""}.items():
        path = tmp_path / f"{name}.safetensors"
        path.write_bytes(blob)
        with pytest.raises(ModelFileError):
            MotionLanguageSystem.load(path)
    with pytest.raises(FileNotFoundError):
        MotionLanguageSystem.load(tmp_path / "missing.safetensors")


def _rewrite_meta(src, dst, edit):
    """Edit a file and store consistent checksums, so the checks behind them are tested."""
    import hashlib

    from safetensors import safe_open
    from safetensors.numpy import save_file

    from phmm_pyro.system import tensor_digests

    with safe_open(str(src), framework="numpy") as fh:
        header = dict(fh.metadata())
        arrays = {k: fh.get_tensor(k) for k in fh.keys()}
    header = edit(header, arrays)
    header["sha256"] = json.dumps(tensor_digests(arrays))
    header["meta_sha256"] = hashlib.sha256(header["meta"].encode()).hexdigest()
    save_file(arrays, str(dst), metadata=header)


def test_foreign_target_and_mismatches_refused(trained, tmp_path):
    src = trained[1] / "model.safetensors"

    def target(header, arrays):
        meta = json.loads(header["meta"])
        meta["config"]["dependency"]["_target_"] = "os.system"
        header["meta"] = json.dumps(meta)
        return header

    _rewrite_meta(src, tmp_path / "t.safetensors", target)
    with pytest.raises(ModelFileError, match="refusing _target_ 'os.system'"):
        MotionLanguageSystem.load(tmp_path / "t.safetensors")

    def version(header, arrays):
        header["format_version"] = "99"
        return header

    _rewrite_meta(src, tmp_path / "v.safetensors", version)
    with pytest.raises(ModelFileError, match="version"):
        MotionLanguageSystem.load(tmp_path / "v.safetensors")

    def shape(header, arrays):
        arrays["primitive/0/thmm/means"] = arrays["primitive/0/thmm/means"][:, :, :2].copy()
        return header

    _rewrite_meta(src, tmp_path / "s.safetensors", shape)
    with pytest.raises(ModelFileError, match="expected shape"):
        MotionLanguageSystem.load(tmp_path / "s.safetensors")
