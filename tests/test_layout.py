"""The package layout shows the design: imports only go down the layers, no import circles, short modules.

Layers, lowest first (a module may import from its own layer and the layers below):

0. shared helpers: settings, checks, events, paths, io, protocols, plotting, parameters
1. plant   2. loop   3. data   4. models   5. control   6. study   7. pipeline, byo (the entry points)

Imports under ``if TYPE_CHECKING:`` are annotations only and do not count.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from tcu_lib import paths

LIB = paths.ROOT / "tcu_lib"
LAYERS = [{"settings", "checks", "events", "paths", "io", "protocols", "plotting", "parameters", "perf",
           "__init__"},
          {"plant"}, {"loop"}, {"data"}, {"models"}, {"control"}, {"study"},
          {"pipeline", "byo", "book", "live"}]
LAYER = {unit: i for i, units in enumerate(LAYERS) for unit in units}
#: Modules longer than this must say why at their top (a line starting with "Length:" in the docstring).
MAX_LINES = 500


def module_name(path: Path) -> str:
    rel = path.relative_to(paths.ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def runtime_imports(path: Path) -> set[str]:
    """Fully qualified tcu_lib modules (or packages) that ``path`` imports outside TYPE_CHECKING blocks."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    guarded = {id(n) for node in ast.walk(tree) if isinstance(node, ast.If)
               and "TYPE_CHECKING" in ast.unparse(node.test) for n in ast.walk(node)}
    name = module_name(path)
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    out = set()
    for node in ast.walk(tree):
        if id(node) in guarded:
            continue
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.startswith("tcu_lib")}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            if not mod.startswith("tcu_lib"):
                continue
            for a in node.names:  # "from .pkg import module" imports a module
                sub = f"{mod}.{a.name}"
                exists = (paths.ROOT / Path(*sub.split("."))).with_suffix(".py").exists() or (
                    paths.ROOT / Path(*sub.split(".")) / "__init__.py").exists()
                out.add(sub if exists else mod)
    return out


MODULES = sorted(LIB.rglob("*.py"))
GRAPH = {module_name(p): runtime_imports(p) for p in MODULES}


def unit(mod: str) -> str:
    parts = mod.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


@pytest.mark.parametrize("path", MODULES, ids=[module_name(p) for p in MODULES])
def test_imports_only_go_down(path):
    me = module_name(path)
    for imported in GRAPH[me]:
        assert LAYER[unit(imported)] <= LAYER[unit(me)], f"{me} imports {imported}, a higher layer"


def test_no_import_circles():
    def packages_of(mod, importer):
        """Importing a.b.c runs a/__init__ and a/b/__init__ first, unless the importer lives inside them
        (then they are already being imported)."""
        parts = mod.split(".")
        return {p for p in (".".join(parts[:i]) for i in range(2, len(parts)))
                if not importer.startswith(p + ".")}

    edges = {m: {i for i in deps if i in GRAPH and i != m} | {p for i in deps for p in packages_of(i, m)
                                                              if p in GRAPH and p != m}
             for m, deps in GRAPH.items()}
    state: dict[str, int] = {}
    path: list[str] = []

    def visit(m):
        state[m] = 1
        path.append(m)
        for n in edges[m]:
            if state.get(n) == 1:
                cycle = path[path.index(n):] + [n]
                pytest.fail("import circle: " + " -> ".join(cycle))
            if n not in state:
                visit(n)
        path.pop()
        state[m] = 2

    for m in sorted(edges):
        if m not in state:
            visit(m)


def test_the_layout_test_sees_imports():
    """The parser itself: the MPC imports the models (relative import two levels up) and the estimators."""
    deps = GRAPH["tcu_lib.control.mpc"]
    assert "tcu_lib.models.linear" in deps and "tcu_lib.control.estimators" in deps
    assert "tcu_lib.models.nnarx.model" not in GRAPH["tcu_lib.models.nnarx.serialization"]  # TYPE_CHECKING


@pytest.mark.parametrize("path", MODULES, ids=[module_name(p) for p in MODULES])
def test_modules_are_short_or_say_why(path):
    text = path.read_text(encoding="utf-8")
    n = text.count("\n")
    if n > MAX_LINES:
        doc = ast.get_docstring(ast.parse(text)) or ""
        assert any(ln.startswith("Length:") for ln in doc.splitlines()), \
            f"{module_name(path)} has {n} lines: split it or say why at its top ('Length: ...')"
