"""Scenario-specific code stays behind its scenario object: generic modules neither name the
navigation scenario's box nor import its generator."""

import subprocess
import sys
from pathlib import Path

import pytest

from phmm_pyro.cli import compose_config

PKG = Path(__file__).resolve().parents[1] / "phmm_pyro"
NAVIGATION_OWN = {"data/navigation.py", "scenarios/navigation.py",
                  "scenarios/navigation_figures.py", "conf/data/navigation.yaml",
                  "conf/experiment/paper.yaml", "conf/experiment/ablation.yaml",
                  "conf/data/navigation_new_primitive.yaml"}


def test_box_size_only_in_the_navigation_scenario():
    found = sorted(str(p.relative_to(PKG)) for p in PKG.rglob("*")
                   if p.suffix in (".py", ".yaml") and "box_size" in p.read_text())
    assert found and set(found) <= NAVIGATION_OWN, found


def test_generic_modules_do_not_load_the_navigation_generator():
    code = ("import sys\n"
            "import phmm_pyro.system, phmm_pyro.library, phmm_pyro.evaluation, "
            "phmm_pyro.plotting, phmm_pyro.describe, phmm_pyro.cli.train, "
            "phmm_pyro.scenarios\n"
            "from phmm_pyro.scenarios import FileScenario, LasaScenario\n"
            "print(sorted(m for m in sys.modules if 'navigation' in m))\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "[]"


@pytest.mark.parametrize("data,name,cv", [("navigation", "navigation", False),
                                          ("lasa", "lasa", True), ("reach3d", "reach3d", True),
                                          ("file", "file", True)])
def test_data_group_selects_a_scenario(data, name, cv):
    from hydra.utils import instantiate

    extra = ["data.path=x.csv"] if data == "file" else []
    scenario = instantiate(compose_config("train", [f"data={data}", *extra]).data)
    assert scenario.name == name and scenario.cross_validate is cv


def test_scenario_from_a_model_config():
    from phmm_pyro.scenarios import NavigationScenario, scenario_from_config

    cfg = {"data": {"_target_": "phmm_pyro.scenarios.NavigationScenario", "seed": 1,
                    "n_per_primitive": 3}}
    assert isinstance(scenario_from_config(cfg), NavigationScenario)
    assert scenario_from_config({"data": {"_target_": "os.system"}}) is None
    assert scenario_from_config({}) is None


def test_design_document_sections_cited_exist():
    import re

    doc = (PKG.parent / "docs" / "design.md").read_text()
    sections = set(re.findall(r"^## (\d+)\.", doc, flags=re.M))
    cited = set()
    for p in PKG.rglob("*.py"):
        text = p.read_text()
        assert "DESIGN.md" not in text, p
        cited |= set(re.findall(r"docs/design\.md,?\s+(?:section|s\.)\s+(\d+)", text))
    assert cited and cited <= sections, (cited, sections)
