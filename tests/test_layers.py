"""The layout shows the layers: no module imports from a layer above its own, and no module
or class outgrows what one reader can hold (docs/design.md, "Layers").

Every import statement of the package is read with ``ast`` (those inside functions too: an
import made "late" is still a dependency), resolved to the module it loads - through a
package's ``_LAZY`` table where its ``__init__`` exports names on first use - and mapped to
the layer of the longest matching prefix in :data:`LAYERS`.
"""

from __future__ import annotations

import ast
from pathlib import Path

PKG = Path(__file__).resolve().parents[1] / "phmm_pyro"

# Lowest first; a module may import from its own layer and the ones before it.
LAYERS = (
    ("base", ("phmm_pyro", "phmm_pyro.errors", "phmm_pyro.io.files", "phmm_pyro._io")),
    ("ops", ("phmm_pyro.ops",)),
    ("parametrisation", ("phmm_pyro.parametrisation",)),  # theta -> lambda(theta) on ops
    ("distributions", ("phmm_pyro.distributions",)),
    ("infer", ("phmm_pyro.infer",)),
    ("models", ("phmm_pyro.models", "phmm_pyro.phmm", "phmm_pyro.dependency")),
    ("language and data", ("phmm_pyro.language", "phmm_pyro.data", "phmm_pyro.invariants",
                           "phmm_pyro.evaluation", "phmm_pyro.plotting")),
    ("io", ("phmm_pyro.io", "phmm_pyro.serialization")),
    ("system", ("phmm_pyro.system", "phmm_pyro.library", "phmm_pyro.describe",
                "phmm_pyro.online", "phmm_pyro.baselines")),
    ("scenarios", ("phmm_pyro.scenarios",)),
    ("commands", ("phmm_pyro.cli", "phmm_pyro.app")),
)

MAX_MODULE_LINES = 500
MAX_CLASS_LINES = 300

# Modules owned by other branches of the layout change (issue 18), still over the limits or
# importing upwards when this test was written: the lead empties this after the merge.
ALLOWED_UNTIL_MERGE = {
    "module lines": set(),
    "class lines": {"phmm_pyro.online.OnlineRecognizer",
                    "phmm_pyro.models.thmm.TimeBasedHMM",
                    # the same classes where the other branches move them
                    "phmm_pyro.online.recognizer.OnlineRecognizer"},
    "upward imports": set(),
}


def module_name(path: Path) -> str:
    parts = list(path.relative_to(PKG.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def modules() -> dict[str, Path]:
    return {module_name(p): p for p in sorted(PKG.rglob("*.py"))}


def layer_of(name: str) -> int | None:
    best, rank = -1, None
    for i, (_, prefixes) in enumerate(LAYERS):
        for p in prefixes:
            if (name == p or name.startswith(p + ".")) and len(p) > best:
                best, rank = len(p), i
    return rank


def lazy_table(package: str, mods: dict[str, Path]) -> dict:
    """A package ``__init__``'s ``_LAZY`` name -> module table, module names absolute."""
    path = mods.get(package)
    if path is None or path.name != "__init__.py":
        return {}
    for node in ast.parse(path.read_text()).body:
        if (isinstance(node, ast.Assign) and any(isinstance(t, ast.Name) and t.id == "_LAZY"
                                                 for t in node.targets)):
            table = {}
            for key, value in zip(node.value.keys, node.value.values, strict=True):
                if isinstance(key, ast.Constant) and isinstance(value, ast.Constant):
                    table[key.value] = package + value.value if value.value.startswith(
                        ".") else value.value
                elif key is None:  # ``**{k: ".x" for k in (...)}``
                    comp = value
                    if isinstance(comp, ast.DictComp) and isinstance(comp.value, ast.Constant):
                        target = package + comp.value.value
                        for elt in comp.generators[0].iter.elts:
                            table[elt.value] = target
            return table
    return {}


def imports(name: str, path: Path, mods: dict[str, Path]) -> list[tuple[int, str]]:
    """(line, module loaded) for every import of the package in ``path``."""
    is_pkg = path.name == "__init__.py"
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names if a.name.startswith("phmm_pyro")]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = name.split(".") if is_pkg else name.split(".")[:-1]
                base = base[:len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if not target.startswith("phmm_pyro"):
                continue
            lazy = lazy_table(target, mods)
            for a in node.names:
                sub = f"{target}.{a.name}"
                out.append((node.lineno, sub if sub in mods else lazy.get(a.name, target)))
    return out


def test_every_module_has_a_layer():
    unassigned = sorted(n for n in modules() if layer_of(n) is None)
    assert not unassigned, f"give these modules a layer in LAYERS: {unassigned}"


def test_no_import_from_a_higher_layer():
    mods = modules()
    offenders = []
    for name, path in mods.items():
        own = layer_of(name)
        for line, target in imports(name, path, mods):
            dep = layer_of(target)
            if own is not None and dep is not None and dep > own:
                offenders.append(f"{name}:{line} ({LAYERS[own][0]}) imports {target} "
                                 f"({LAYERS[dep][0]})")
    allowed = ALLOWED_UNTIL_MERGE["upward imports"]
    bad = [o for o in offenders if o.split(":")[0] not in allowed]
    assert not bad, "imports from a higher layer:\n" + "\n".join(bad)


def test_the_resolver_sees_late_and_lazy_imports():
    mods = modules()
    cli = {t for _, t in imports("phmm_pyro.cli.common", mods["phmm_pyro.cli.common"], mods)}
    assert {"phmm_pyro.system", "phmm_pyro.scenarios"} <= cli, cli  # late, through _LAZY
    assert lazy_table("phmm_pyro.io", mods)["load_system"] == "phmm_pyro.io.model_file"
    assert layer_of("phmm_pyro.cli.generate") > layer_of("phmm_pyro.scenarios") > \
        layer_of("phmm_pyro.system.facade") > layer_of("phmm_pyro.io.model_file") > \
        layer_of("phmm_pyro.data.format") > layer_of("phmm_pyro.ops.hmm") > \
        layer_of("phmm_pyro.io.files")


def test_module_and_class_sizes():
    too_long = []
    for name, path in modules().items():
        text = path.read_text()
        n = len(text.splitlines())
        if n > MAX_MODULE_LINES and name not in ALLOWED_UNTIL_MERGE["module lines"]:
            too_long.append(f"module {name}: {n} lines (> {MAX_MODULE_LINES})")
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, ast.ClassDef):
                lines = node.end_lineno - node.lineno + 1
                qual = f"{name}.{node.name}"
                if lines > MAX_CLASS_LINES and qual not in ALLOWED_UNTIL_MERGE["class lines"]:
                    too_long.append(f"class {qual}: {lines} lines (> {MAX_CLASS_LINES})")
    assert not too_long, "\n".join(too_long)


def test_an_upward_import_is_caught(tmp_path):
    """The check on a module that imports the layer above, late (as system.py once imported
    the scenarios), and through a lazy package name."""
    mods = modules()
    fake = tmp_path / "facade.py"
    fake.write_text("def f():\n    from ..scenarios import scenario_from_config\n"
                    "    from phmm_pyro import MotionLanguageSystem\n"
                    "    import phmm_pyro.cli.train\n")
    found = imports("phmm_pyro.io.model_file", fake, mods)
    assert found == [(2, "phmm_pyro.scenarios"), (3, "phmm_pyro.system"),
                     (4, "phmm_pyro.cli.train")]
    assert all(layer_of(t) > layer_of("phmm_pyro.io.model_file") for _, t in found)


def test_allow_list_names_only_real_offenders():
    """An entry that no longer offends is dropped from the allow-list, so it shrinks."""
    mods = modules()
    stale = [m for m in ALLOWED_UNTIL_MERGE["module lines"]
             if m not in mods or len(mods[m].read_text().splitlines()) <= MAX_MODULE_LINES]
    assert not stale, f"no longer over {MAX_MODULE_LINES} lines: drop {stale}"
