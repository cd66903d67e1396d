"""The README's Python examples run as written (so they never rot)."""

import re
import warnings
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"


def python_blocks():
    return re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)


def test_readme_has_python_examples():
    assert len(python_blocks()) >= 4


def test_readme_python_examples_run(tmp_path, monkeypatch):
    from phmm_pyro.data import make_navigation_dataset, save_demonstrations

    monkeypatch.chdir(tmp_path)
    save_demonstrations(make_navigation_dataset(seed=0, n_per_primitive=9), "demos.csv")
    namespace = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for i, block in enumerate(python_blocks()):
            try:
                exec(compile(block, f"README block {i}", "exec"), namespace)
            except Exception as e:  # pragma: no cover - the failure message is the point
                pytest.fail(f"README python block {i} failed: {type(e).__name__}: {e}\n{block}")
