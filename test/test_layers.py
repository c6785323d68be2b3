"""Imports point down only: core <- bag <- ros, tools; and no module imports itself back.

Read from the source with ``ast`` (imports inside functions count too), so a layer is kept
whatever a test happens to import.
"""

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "dwmr_stsmc"
# What each layer may import of the package (besides itself).
ALLOWED = {"core": set(), "bag": {"core"}, "ros": {"core", "bag", "rosenv"},
           "tools": {"core", "bag", "ros", "rosenv"}, "rosenv": set()}
MAX_LINES = 460   # "about 450": no module of the package much over it
# Known exceptions, each with its reason (reported as xfail, not failed); none today.
ELSEWHERE: dict[str, str] = {}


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
    outside = [m for m in cyclic if m not in ELSEWHERE]
    assert not outside, f"modules on an import cycle: {outside}"


@pytest.mark.parametrize("module", sorted(MODULES))
def test_no_module_is_much_over_450_lines(module):
    lines = len(MODULES[module].read_text(encoding="utf-8").splitlines())
    if lines > MAX_LINES and module in ELSEWHERE:
        pytest.xfail(f"{module}: {lines} lines; {ELSEWHERE[module]}")
    assert lines <= MAX_LINES, f"{module}: {lines} lines"
