"""The package's shape: no import circle inside ``sb3_icopro``, dependencies that point one way, short modules.

Every import statement counts, at module level, inside functions and under ``TYPE_CHECKING`` alike: a circle that
only type checking or a late import hides is still a circle for a reader.
"""

from __future__ import annotations

import ast
import pathlib

import pytest

PACKAGE = pathlib.Path(__file__).resolve().parent.parent / "sb3_icopro"
MAX_LINES = 450
LONGER_MODULES: dict[str, str] = {}
"""Modules allowed past :data:`MAX_LINES`, each with the reason."""


def module_name(path: pathlib.Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {module_name(path): path for path in sorted(PACKAGE.rglob("*.py"))}


def imported_modules(name: str) -> set[str]:
    """The package's modules that ``name`` imports: ``from a.b import c`` names ``a.b.c`` where that is a module, and
    the packages above each (``a.b``, when ``name`` is outside it), whose ``__init__`` runs first."""
    path = MODULES[name]
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, *([base] if base else [])])
            found.add(base)
            found.update(f"{base}.{alias.name}" for alias in node.names)
    # Importing a.b.c from outside a.b runs a.b's __init__ first (the root package, the public facade, aside).
    parents = {".".join(module.split(".")[:end]) for module in found for end in range(2, module.count(".") + 1)}
    found.update(parent for parent in parents if not name.startswith(parent + "."))
    return {module for module in found if module in MODULES and module != name}


GRAPH = {name: imported_modules(name) for name in MODULES}


def reachable(start: str) -> set[str]:
    seen: set[str] = set()
    stack = [start]
    while stack:
        for module in GRAPH[stack.pop()]:
            if module not in seen:
                seen.add(module)
                stack.append(module)
    return seen


def test_no_import_circle_inside_the_package():
    circles = sorted(name for name in MODULES if name in reachable(name))
    assert not circles, f"modules on an import circle: {circles}"


@pytest.mark.parametrize(
    ("layer", "must_not_reach"),
    [
        ("sb3_icopro.common", ("sb3_icopro.labelers", "sb3_icopro.labels.store", "sb3_icopro.experts", "sb3_icopro.web")),
        ("sb3_icopro.labels", ("sb3_icopro.common", "sb3_icopro.labelers", "sb3_icopro.web", "sb3_icopro.experts")),
        ("sb3_icopro.icopro", ("sb3_icopro.labelers", "sb3_icopro.experts", "sb3_icopro.web", "sb3_icopro.zoo")),
    ],
)
def test_dependencies_point_one_way(layer, must_not_reach):
    """The algorithms' core loads no storage, labelers, experts or web app; the data layer depends on nothing above."""
    modules = [name for name in MODULES if name == layer or name.startswith(layer + ".")]
    reached = set().union(*(reachable(name) for name in modules))
    offending = sorted(m for m in reached if any(m == bad or m.startswith(bad + ".") for bad in must_not_reach))
    assert not offending, f"{layer} reaches {offending}"


def test_no_module_is_longer_than_the_limit():
    long = {name: n for name, path in MODULES.items() if (n := len(path.read_text().splitlines())) > MAX_LINES}
    assert set(long) <= set(LONGER_MODULES), f"modules over {MAX_LINES} lines: {long}"


def test_importing_the_algorithms_loads_no_store_salvage_labeler_or_expert():
    """In a fresh interpreter: the algorithms and their core load neither the label store (nor its salvage) nor any
    labeler or expert; the package's labelers still come from ``sb3_icopro`` on first use."""
    import subprocess
    import sys

    algorithms = "sb3_icopro.common.corrective, sb3_icopro.icopro, sb3_icopro.icopro_sac, sb3_icopro.pvp, sb3_icopro.rlif"
    code = (
        f"import sys, {algorithms}, sb3_icopro.dqfd\n"
        "print(sorted(m for m in sys.modules if m.startswith(('sb3_icopro.labelers', 'sb3_icopro.experts', "
        "'sb3_icopro.labels.store', 'sb3_icopro.labels.salvage'))))\n"
        "from sb3_icopro import LabelerCallback, OracleLabeler\n"
        "print(OracleLabeler.__module__, LabelerCallback.__module__)\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    loaded, lazily = result.stdout.splitlines()
    assert loaded == "[]"
    assert lazily == "sb3_icopro.labelers.oracle sb3_icopro.labelers.callback"
