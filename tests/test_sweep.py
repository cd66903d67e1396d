"""Ablation sweeps on Hydra's launchers, collected into one table."""

import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

ROOT = Path(__file__).resolve().parents[1]
TINY = ["data.n_per_primitive=9", "n_states=4", "thmm.max_iter=15",
        "holdout=[go behind the box left]"]


@pytest.mark.parametrize("launcher", ["joblib", "submitit_local"])
def test_two_job_sweep_and_collector(tmp_path, launcher):
    sweep = tmp_path / "sweep"
    extra = ["hydra.launcher.n_jobs=2"] if launcher == "joblib" else [
        "hydra.launcher.timeout_min=10", "hydra.launcher.cpus_per_task=1"]
    proc = subprocess.run(
        [sys.executable, "-m", "phmm_pyro.cli.train", "-m",
         f"hydra/launcher={launcher}", *extra, "dependency=none,linear", *TINY,
         f"hydra.sweep.dir={sweep}"],
        cwd=tmp_path, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert len(list(sweep.rglob("metrics.json"))) == 2
    out = tmp_path / "table"
    proc = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "compare.py"), str(sweep), f"out={out}",
         "baselines=false"], cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    table = pd.read_csv(out.with_suffix(".csv"))
    assert len(table) == 2 and set(table.dependency) == {"none", "linear"}
    assert (table.n_seeds == 1).all()
    assert "held_out/position_error_pct mean" in table.columns
    assert out.with_suffix(".md").read_text().count("\n| phmm") == 2
    assert out.with_suffix(".png").read_bytes()[:4] == b"\x89PNG"


def test_ablation_preset_composes():
    from hydra import compose, initialize_config_dir

    from phmm_pyro.cli import CONFIG_DIR

    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        cfg = compose("train", overrides=["experiment=ablation"], return_hydra_config=True)
    params = cfg.hydra.sweeper.params
    assert params.dependency == "none,linear,gmm" and params.seed == "0,1,2"
    assert list(cfg.holdout) == ["go behind the box left"]


def test_collector_on_cross_validated_runs_without_navigation_code(tmp_path):
    """Runs on data without ground truth (file, LASA) are collected from their
    cross_validation blocks; no navigation code is loaded for them, baselines or not."""
    import json

    cv_keys = ["position_error_pct", "duration_error_pct", "endpoint_error",
               "log_likelihood_per_sample", "sentence_recognition_pct", "motion_recognition_pct"]
    for job, (dep, seed, base) in enumerate([("none", 0, 5.0), ("none", 1, 7.0),
                                             ("linear", 0, 3.0)]):
        run = tmp_path / "sweep" / str(job)
        run.mkdir(parents=True)
        cfg = {"data": "file", "dependency": dep, "sharing": "shared", "n_states": 8,
               "features": "heading", "time_axis": "phase", "language": "MotionLanguageModel",
               "holdout": [], "seed": seed}
        cv = {k: base + i for i, k in enumerate(cv_keys)}
        (run / "metrics.json").write_text(json.dumps({"config": cfg, "cross_validation": cv}))
    out = tmp_path / "table"
    code = ("import runpy, sys\n"
            f"sys.argv = ['compare.py', {str(tmp_path / 'sweep')!r}, 'out={out}']\n"
            f"runpy.run_path({str(ROOT / 'benchmarks' / 'compare.py')!r}, run_name='__main__')\n"
            "print(sorted(m for m in sys.modules if 'navigation' in m))\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.strip().splitlines()[-1] == "[]"
    table = pd.read_csv(out.with_suffix(".csv"))
    assert len(table) == 2 and set(table.data) == {"file"}
    none = table[table.dependency == "none"].iloc[0]
    assert none["cv/position_error_pct mean"] == pytest.approx(6.0)
    assert none["cv/position_error_pct std"] == pytest.approx(1.0)
    assert none.n_seeds == 2
    md = out.with_suffix(".md").read_text()
    assert "cv: sentence recog. %" in md and md.count("\n| phmm") == 2
