"""Every script runs end to end with tiny settings (so they never rot)."""

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def run_script(name, *overrides, cwd):
    proc = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / name), *overrides],
        cwd=cwd, capture_output=True, text=True, timeout=600,
    )
    return proc


@pytest.mark.parametrize("suffix", ["csv", "parquet"])
def test_make_dataset_script(tmp_path, suffix):
    from phmm_pyro.data import load_demonstrations, make_navigation_dataset

    out = tmp_path / f"demos.{suffix}"
    proc = run_script("make_dataset.py", f"out={out}", "seed=0", "n_per_primitive=3",
                      f"plot={tmp_path / 'fig5.png'}", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "wrote 21 demonstrations" in proc.stdout
    ds = load_demonstrations(out)
    ref = make_navigation_dataset(seed=0, n_per_primitive=3)
    assert [d.demo_id for d in ds] == [d.demo_id for d in ref]
    assert (tmp_path / "fig5.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not (tmp_path / "outputs").exists()
