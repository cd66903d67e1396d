"""Any number of environment features, with any names, from the file's env_* columns: a
user-style file with env_box_size and env_mass through every command, cross-validated."""

import json
import subprocess
import sys

import pandas as pd
import pytest

from phmm_pyro.evaluation import CV_METRICS

TINY = ["n_states=4", "thmm.max_iter=20", "cv_folds=2", "dependency=linear",
        "sharing=per_primitive"]


def command(name, *args, cwd):
    return subprocess.run([sys.executable, "-m", f"phmm_pyro.cli.{name}", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=900)


@pytest.fixture(scope="module")
def trained(two_feature_file, tmp_path_factory):
    cwd = tmp_path_factory.mktemp("two")
    proc = command("train", "data=file", f"data.path={two_feature_file}", *TINY,
                   "hydra.run.dir=run", cwd=cwd)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return cwd, proc


def test_train_file_with_two_features_cross_validated(trained):
    cwd, proc = trained
    run = cwd / "run"
    assert (run / "model.safetensors").is_file()
    metrics = json.loads((run / "metrics.json").read_text())
    assert metrics["env_names"] == ["box_size", "mass"]
    assert metrics["sentence_recognition"] == 1.0
    assert "ground_truth" not in metrics  # a file has no generator behind it
    cv = metrics["cross_validation"]
    assert cv["n_folds"] == 2 and cv["n_held_out"] == 42
    for k in CV_METRICS:
        assert isinstance(cv[k], float), k
    assert cv["sentence_recognition_pct"] == 100.0
    assert 0 < cv["position_error_pct"] < 20 and 0 < cv["duration_error_pct"] < 50
    assert set(cv["per_primitive"]) == set(metrics["primitives"])
    assert all(set(CV_METRICS) <= set(v) for v in cv["per_primitive"].values())
    table = pd.read_csv(run / "cross_validation.csv")
    assert len(table) == 42 and set(table.fold) == {0, 1}
    # the run is logged in the run directory; nothing is left in the working directory
    log = (run / "train.log").read_text()
    assert "[4/4]" in log and "fold 2/2 done" in log
    assert sorted(p.name for p in cwd.iterdir()) == ["run"]


def test_generate_with_both_features_and_describe_estimates_mass(trained):
    cwd, _ = trained
    model = cwd / "run" / "model.safetensors"
    trajectories = {}
    for mass in ("0.5", "1.5"):
        out = cwd / f"t{mass}.csv"
        proc = command("generate", f"model_path={model}", "query='go straight'",
                       "env.box_size=2", f"env.mass={mass}", f"out={out}", cwd=cwd)
        assert proc.returncode == 0, proc.stderr
        assert "'env:mass': " + mass in proc.stdout.replace(".0,", ",").replace(".0}", "}")
        trajectories[mass] = pd.read_csv(out)
    assert not trajectories["0.5"].equals(trajectories["1.5"])  # mass reaches the motion
    est = _describe(cwd, model, "env.box_size=2")
    assert est["box_size"] == 2.0 and isinstance(est["mass"], float)


def _describe(cwd, model, *env):
    proc = command("describe", f"model_path={model}", f"trajectory={cwd / 't1.5.csv'}", *env,
                   cwd=cwd)
    assert proc.returncode == 0, proc.stderr
    assert "primitive:   go straight" in proc.stdout
    env_line = next(ln for ln in proc.stdout.splitlines() if ln.startswith("environment:"))
    return eval(env_line.split(":", 1)[1])  # the printed dict of estimates


@pytest.mark.slow
def test_describe_estimates_both_features(trained):
    """Both features unknown: maximum likelihood over a 25 x 25 grid (slow on 2 cores)."""
    from phmm_pyro import MotionLanguageSystem

    cwd, _ = trained
    system = MotionLanguageSystem.load(cwd / "run" / "model.safetensors")
    r = system.generate("go straight", {"box_size": 2.0, "mass": 1.5})
    d = system.describe(r.trajectory)
    assert d.primitive == "go straight" and set(d.env) == {"box_size", "mass"}
    lo, hi = system.env_ranges["mass"]
    assert lo - 0.25 * (hi - lo) <= d.env["mass"] <= hi + 0.25 * (hi - lo)


def test_missing_feature_is_one_line_naming_it(trained):
    cwd, _ = trained
    model = cwd / "run" / "model.safetensors"
    proc = command("generate", f"model_path={model}", "query='turn left'", "env.box_size=2",
                   f"out={cwd / 'none.csv'}", cwd=cwd)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "mass" in lines[0] and lines[0].startswith("error:")
    assert not (cwd / "none.csv").exists()


def test_model_is_saved_before_a_failing_evaluation(two_feature_file, tmp_path, monkeypatch):
    import phmm_pyro.evaluation
    from phmm_pyro.cli import compose_config
    from phmm_pyro.cli.train import train

    def broken(*args, **kwargs):
        raise RuntimeError("evaluation failed")

    monkeypatch.setattr(phmm_pyro.evaluation, "cross_validate", broken)
    quick = [o for o in TINY if not o.startswith(("n_states", "thmm.max_iter"))]
    cfg = compose_config("train", ["data=file", f"data.path={two_feature_file}", *quick,
                                   "n_states=3", "thmm.max_iter=5"])
    with pytest.raises(RuntimeError, match="evaluation failed"):
        train(cfg, out_dir=tmp_path)
    assert (tmp_path / "model.safetensors").is_file()
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["sentence_recognition"] == 1.0 and "cross_validation" not in metrics
