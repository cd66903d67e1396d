"""The console commands: every one runs end to end with tiny settings (so they never rot),
imports lazily, logs through ``logging`` and leaves nothing behind but what it was asked for."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def run_command(name, *overrides, cwd, umask=None):
    """``phmm-NAME OVERRIDES`` as ``python -m phmm_pyro.cli.NAME`` (no PATH needed)."""
    return subprocess.run(
        [sys.executable, "-m", f"phmm_pyro.cli.{name}", *overrides],
        cwd=cwd, capture_output=True, text=True, timeout=600,
        preexec_fn=(lambda: os.umask(umask)) if umask is not None else None,
    )


@pytest.mark.parametrize("suffix", ["csv", "parquet"])
def test_make_dataset_command(tmp_path, suffix):
    from phmm_pyro.data import load_demonstrations, make_navigation_dataset

    out = tmp_path / f"demos.{suffix}"
    proc = run_command("make_dataset", f"out={out}", "seed=0", "n_per_primitive=3",
                       f"plot={tmp_path / 'fig5.png'}", cwd=tmp_path, umask=0o027)
    assert proc.returncode == 0, proc.stderr
    assert "wrote 21 demonstrations" in proc.stdout
    ds = load_demonstrations(out)
    ref = make_navigation_dataset(seed=0, n_per_primitive=3)
    assert [d.demo_id for d in ds] == [d.demo_id for d in ref]
    assert (tmp_path / "fig5.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # the user's umask, not mkstemp's 0600; no Hydra outputs/ and no empty make_dataset.log
    assert out.stat().st_mode & 0o777 == 0o640
    assert (tmp_path / "fig5.png").stat().st_mode & 0o777 == 0o640
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([out.name, "fig5.png"])


def test_scripts_are_thin_wrappers_of_the_package(tmp_path):
    for script in ("train", "generate", "describe", "evaluate", "make_dataset"):
        text = (ROOT / "scripts" / f"{script}.py").read_text()
        assert f"from phmm_pyro.cli.{script} import main" in text
        assert len(text.strip().splitlines()) <= 4
    proc = subprocess.run([sys.executable, str(ROOT / "scripts" / "make_dataset.py"),
                           f"out={tmp_path / 'd.csv'}", "n_per_primitive=2"], cwd=tmp_path,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    assert "wrote 14 demonstrations" in proc.stdout


def test_console_scripts_declared():
    import tomllib

    scripts = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
    assert scripts == {f"phmm-{c.replace('_', '-')}": f"phmm_pyro.cli.{c}:main" for c in
                       ("train", "generate", "describe", "evaluate", "make_dataset", "recognize",
                        "app")}


def test_commands_import_without_torch():
    """The commands print (and answer --help) before torch and Pyro are loaded."""
    code = ("import sys\n"
            "import phmm_pyro, phmm_pyro.cli.train, phmm_pyro.cli.generate, "
            "phmm_pyro.cli.describe, phmm_pyro.cli.evaluate, phmm_pyro.cli.make_dataset\n"
            "heavy = sorted(m for m in ('torch', 'pyro', 'scipy', 'matplotlib') "
            "if m in sys.modules)\n"
            "print(heavy)\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "[]"
    proc = subprocess.run([sys.executable, "-m", "phmm_pyro.cli.train", "--help"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0 and "data: file, lasa, navigation" in proc.stdout, proc.stdout


def test_configs_at_the_top_level_of_a_checkout():
    from phmm_pyro.cli import CONFIG_DIR

    conf = Path(CONFIG_DIR)
    assert conf == ROOT / "conf"  # the design card's layout: conf/ beside phmm_pyro/
    for name in ("train", "generate", "describe", "evaluate", "make_dataset", "recognize"):
        assert (conf / f"{name}.yaml").is_file()
    assert not (ROOT / "phmm_pyro" / "conf").exists()


def test_the_wheel_ships_the_configs_as_phmm_pyro_conf(tmp_path):
    """``pip install .`` gets every config as ``phmm_pyro/conf``, and the installed package
    uses that copy (the wheel unpacked on ``PYTHONPATH``: what an install puts in
    site-packages)."""
    import zipfile

    proc = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps",
                           "--no-build-isolation", "-q", "-w", str(tmp_path), str(ROOT)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    (wheel,) = tmp_path.glob("phmm_pyro-*.whl")
    with zipfile.ZipFile(wheel) as z:
        shipped = sorted(n[len("phmm_pyro/conf/"):] for n in z.namelist()
                         if n.startswith("phmm_pyro/conf/"))
        z.extractall(tmp_path / "site")
    expected = sorted(str(f.relative_to(ROOT / "conf")) for f in (ROOT / "conf").rglob("*.yaml"))
    assert shipped == expected
    code = ("from phmm_pyro.cli import CONFIG_DIR, compose_config\n"
            "print(CONFIG_DIR)\n"
            "print(compose_config('train', ['model=generalized']).phmm.parametrisation)\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120, cwd=tmp_path,
                          env={**os.environ, "PYTHONPATH": str(tmp_path / "site")})
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.split() == [str(tmp_path / "site" / "phmm_pyro" / "conf"), "effects"]


def test_env_overrides_need_no_plus():
    from phmm_pyro.cli import compose_config, env_from

    cfg = compose_config("generate", ["model_path=m", "query=q", "env.box_size=2",
                                      "env.mass=1.5"])
    assert env_from(cfg) == {"box_size": 2.0, "mass": 1.5}
    assert env_from(compose_config("generate", ["model_path=m", "query=q"])) == {}


@pytest.mark.filterwarnings("ignore::phmm_pyro.models.ConvergenceWarning")
def test_verbose_shows_em_progress(capsys):
    import numpy as np

    from phmm_pyro.models import fit_thmms

    rng = np.random.default_rng(0)
    seqs = {"a": [np.column_stack([np.linspace(0, 1, 30), rng.standard_normal((30, 2))])
                  for _ in range(3)]}
    fit_thmms(seqs, n_states=3, max_iter=4, verbose=True)
    err = capsys.readouterr().err
    assert "EM (1 tHMMs)" in err and "log_posterior" in err
    fit_thmms(seqs, n_states=3, max_iter=4)
    assert capsys.readouterr().err == ""


def test_train_passes_verbose_to_em():
    from phmm_pyro.cli import compose_config

    assert compose_config("train", ["verbose=true"]).verbose is True
    assert compose_config("train").verbose is False


@pytest.mark.parametrize("query", ["go behind the box left, slow", "go left, it's slow",
                                   "turn left"])
def test_sentences_with_commas_and_quotes_are_text(query):
    """A sentence is text: Hydra would read ``query=a, b`` as a sweep (it did, with the
    README's own example) and choke on an apostrophe."""
    from phmm_pyro.cli.common import compose_config

    assert compose_config("generate", [f"query={query}"]).query == query
    assert compose_config("recognize", [f"sentence={query}"]).sentence == query
