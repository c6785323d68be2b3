"""Imports point down only: core <- bag, plants <- ros <- analysis, testing <- cli; no module
imports itself back; and no module imports a private name of a module outside its own
subpackage.

Read from the source with ``ast`` (imports inside functions count too), so a layer is kept
whatever a test happens to import.
"""

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "dwmr_stsmc"
# What each layer may import of the package (besides itself).
ALLOWED = {"core": set(), "bag": {"core"}, "plants": {"core"}, "ros": {"core", "bag", "plants"},
           "analysis": {"core", "bag", "plants", "ros"},
           "testing": {"core", "bag", "plants", "ros"},
           "cli": {"core", "bag", "plants", "ros", "analysis", "testing"}}


def _module(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path) -> set[str]:
    """The package's modules that ``path`` imports (relative imports resolved)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    here = _module(path).split(".")
    package = here if path.name == "__init__.py" else here[:-1]
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                base = ".".join([*package[:len(package) - node.level + 1], *filter(None, [base])])
            found.add(base)
            found.update(f"{base}.{a.name}" for a in node.names)
    return {m for m in found if m.split(".")[0] == "dwmr_stsmc"}


MODULES = {_module(p): p for p in sorted(PACKAGE.rglob("*.py"))}
GRAPH = {m: {i for i in _imports(p) if i in MODULES and i != m} for m, p in MODULES.items()}


def _layer(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else None


@pytest.mark.parametrize("module", sorted(m for m in MODULES if _layer(m) in ALLOWED))
def test_a_module_imports_only_its_own_layer_and_those_below(module):
    layer = _layer(module)
    up = sorted(i for i in GRAPH[module]
                if _layer(i) not in (layer, None) and _layer(i) not in ALLOWED[layer])
    assert not up, f"{module} imports {up}"


def _reachable(start: str, edges: dict) -> set[str]:
    seen, todo = set(), list(edges[start])
    while todo:
        m = todo.pop()
        if m not in seen:
            seen.add(m)
            todo.extend(edges[m])
    return seen


def test_no_import_cycle():
    """No module reaches itself through the package's imports (a package's ``__init__``
    re-exporting its own modules is no cycle)."""
    edges = {m: {i for i in deps if not m.startswith(i + ".")} for m, deps in GRAPH.items()}
    cyclic = sorted(m for m in edges if m in _reachable(m, edges))
    assert not cyclic, f"modules on an import cycle: {cyclic}"


def _private_imports(path: Path) -> set[str]:
    """``module.name`` for each private name (``_x``) that ``path`` imports from a module."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    return {f"{node.module}.{a.name}" for node in ast.walk(tree)
            if isinstance(node, ast.ImportFrom) and node.module and not node.level
            and node.module.split(".")[0] == "dwmr_stsmc"
            for a in node.names if a.name.startswith("_") and not a.name.startswith("__")}


def _subpackage(module: str, path: Path) -> str:
    return module if path.name == "__init__.py" else module.rpartition(".")[0]


@pytest.mark.parametrize("module", sorted(MODULES))
def test_no_module_imports_a_private_name_from_outside_its_subpackage(module):
    """A private name is the business of the subpackage that holds it: the time-
    parameterisation's and the batch engine's stay inside ``core/timeparam/`` and
    ``core/batch/``."""
    own = _subpackage(module, MODULES[module])
    source = {name.rpartition(".")[0] for name in _private_imports(MODULES[module])}
    outside = sorted(m for m in source if m != own and not m.startswith(own + "."))
    assert not outside, f"{module} imports private names of {outside}"
