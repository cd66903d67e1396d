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
