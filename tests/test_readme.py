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


def cli_lines():
    """The command lines of the README's "Command line" section."""
    text = README.read_text()
    section = text.split("## Command line", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"```bash\n(.*?)```", section, flags=re.S)
    return [ln for b in blocks for ln in b.splitlines() if ln.startswith("phmm-")]


def test_readme_cli_lines_are_known_commands():
    lines = cli_lines()
    assert len(lines) >= 6
    commands = {ln.split()[0] for ln in lines}
    assert commands <= {"phmm-train", "phmm-generate", "phmm-describe", "phmm-evaluate",
                        "phmm-make-dataset"}, commands


@pytest.fixture(scope="module")
def cli_run(tmp_path_factory):
    """Run the README's command lines in order, in a fresh directory."""
    import shlex
    import subprocess
    import sys

    cwd = tmp_path_factory.mktemp("readme")
    results = []
    for line in cli_lines():
        args = shlex.split(line)
        command = args[0].removeprefix("phmm-").replace("-", "_")
        args[:1] = [sys.executable, "-m", f"phmm_pyro.cli.{command}"]
        proc = subprocess.run(args, cwd=cwd, capture_output=True, text=True, timeout=600)
        results.append((line, proc))
    return cwd, results


@pytest.mark.slow
def test_readme_cli_examples_run(cli_run):
    cwd, results = cli_run
    assert len(results) >= 6
    for line, proc in results:
        assert proc.returncode == 0, f"{line}\n{proc.stderr[-2000:]}"
    import pandas as pd

    paper = pd.read_csv(cwd / "runs" / "paper" / "paper_results.csv")
    assert len(paper) == 3 and paper["holds"].all(), paper.to_string()  # DESIGN.md s. 8
    for fig in ("fig5_dataset", "fig6_adverbs", "fig7_box_sizes", "fig8_marginal"):
        assert (cwd / "runs" / "paper" / f"{fig}.png").is_file()
        assert (cwd / "runs" / "paper" / f"{fig}.csv").is_file()
    assert (cwd / "traj.csv").is_file() and (cwd / "metrics.csv").is_file()


@pytest.mark.slow
def test_readme_python_examples_run(cli_run, monkeypatch):
    from phmm_pyro.data import make_navigation_dataset, save_demonstrations

    cwd, _ = cli_run
    monkeypatch.chdir(cwd)
    save_demonstrations(make_navigation_dataset(seed=0, n_per_primitive=9), "demos.csv")
    namespace = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for i, block in enumerate(python_blocks()):
            try:
                exec(compile(block, f"README block {i}", "exec"), namespace)
            except Exception as e:  # pragma: no cover - the failure message is the point
                pytest.fail(f"README python block {i} failed: {type(e).__name__}: {e}\n{block}")
