"""The package's layout: folders import only from the stages below them, never a private name.

The order is the pipeline's (docs/method/pipeline.md): shared plumbing, data, predictor,
unpredictability, reward, planning, IRL, evaluation, the cached pipeline, the experiments built
on it, and the jobs the two entry points run. An import from a later folder is a cycle waiting
to happen and hides which stage a module belongs to; an import of another module's private
name couples two modules through an implementation detail.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "unpred"

LAYERS = (
    "utils",
    "data",
    "predictor",
    "unpredictability",
    "reward",
    "planning",
    "irl",
    "evaluation",
    "pipeline",
    "experiments",
    "schema",
    "jobs",
)
"""Top-level subpackages and modules of unpred, lowest first."""


def _modules() -> list[Path]:
    return sorted(p for p in PACKAGE.rglob("*.py") if "__pycache__" not in p.parts)


def _layer(dotted: str) -> str | None:
    """The top-level part of ``unpred.<layer>...``, or None for ``unpred`` itself."""
    parts = dotted.split(".")
    return parts[1] if len(parts) > 1 else None


def _module_name(path: Path) -> str:
    rel = path.relative_to(PACKAGE.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _imports(tree: ast.AST) -> list[tuple[ast.ImportFrom | ast.Import, str, list[str]]]:
    """(node, imported module, imported names) for every unpred import in ``tree``."""
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("unpred"):
            found.append((node, node.module, [a.name for a in node.names]))
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.startswith("unpred"):
                    found.append((node, alias.name, []))
    return found


def layer_violations(paths: list[Path]) -> list[str]:
    """Imports from a layer above the importing module's own, as readable lines."""
    rank = {name: i for i, name in enumerate(LAYERS)}
    problems = []
    for path in paths:
        name = _module_name(path)
        own = _layer(name)
        if own is None:
            continue
        for node, module, _ in _imports(ast.parse(path.read_text())):
            target = _layer(module)
            if target is None or target == own:
                continue
            if target not in rank or own not in rank:
                problems.append(f"{name}: {module} is not in a known layer {LAYERS}")
            elif rank[target] > rank[own]:
                problems.append(f"{name}:{node.lineno} imports {module} from a later stage")
    return problems


def private_imports(paths: list[Path]) -> list[str]:
    """``from unpred.x import _name`` of a name private to another module."""
    problems = []
    for path in paths:
        name = _module_name(path)
        for node, module, names in _imports(ast.parse(path.read_text())):
            if module == name:
                continue
            for imported in names:
                if imported.startswith("_") and not imported.startswith("__"):
                    problems.append(f"{name}:{node.lineno} imports private {module}.{imported}")
    return problems


def function_imports(paths: list[Path]) -> list[str]:
    """unpred imports inside function bodies: the usual way of hiding an import cycle."""
    problems = []
    for path in paths:
        tree = ast.parse(path.read_text())
        for func in ast.walk(tree):
            if not isinstance(func, ast.FunctionDef | ast.AsyncFunctionDef):
                continue
            for node, module, _ in _imports(func):
                where = f"{_module_name(path)}:{node.lineno}"
                problems.append(f"{where} imports {module} in a function")
    return problems


def test_every_top_level_part_of_the_package_has_a_layer():
    parts = {p.name if p.is_dir() else p.stem for p in PACKAGE.iterdir()}
    parts -= {"__init__", "__pycache__", "__main__"}
    assert parts <= set(LAYERS), sorted(parts - set(LAYERS))


def test_folders_import_only_from_the_stages_below_them():
    assert layer_violations(_modules()) == []


def test_no_module_imports_a_private_name_of_another():
    assert private_imports(_modules()) == []


def test_no_unpred_import_hides_in_a_function():
    assert function_imports(_modules()) == []


@pytest.mark.parametrize(
    ("source", "check", "expected"),
    [
        ("from unpred.pipeline.run import run_stages\n", layer_violations, "later stage"),
        ("from unpred.irl.solver import _factor\n", private_imports, "private"),
        ("def f():\n    from unpred.utils import errors\n", function_imports, "in a function"),
    ],
)
def test_the_checks_catch_what_they_look_for(tmp_path, source, check, expected):
    """Each check finds its own kind of problem in a module of the reward folder."""
    module = tmp_path / "unpred" / "reward" / "probe.py"
    module.parent.mkdir(parents=True)
    module.write_text(source)
    global PACKAGE
    saved, PACKAGE = PACKAGE, tmp_path / "unpred"
    try:
        problems = check([module])
    finally:
        PACKAGE = saved
    assert len(problems) == 1 and expected in problems[0]
