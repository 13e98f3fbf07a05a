"""The package's layers: imports point downwards only, and no module imports itself back.

Every module of mpc4wis belongs to one layer; a module may import its own layer and the
ones below, never one above, and the import graph has no cycle. Imports inside functions
count (they run); imports under ``if TYPE_CHECKING:`` do not (they never run).
"""

from __future__ import annotations

import ast
from pathlib import Path

import numpy as np
import pytest
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

PACKAGE = Path(__file__).resolve().parents[1] / "mpc4wis"

#: The layers, bottom first, and the modules (or packages) each holds.
LAYERS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("core", ("errors", "geometry", "footprint", "schema", "paper", "model", "constraints")),
    ("control", ("flip_manager",)),
    ("tracker", ("tracker", "mpc")),
    ("planning", ("planning", "dwa_reference", "velocity_filter")),
    ("stack", ("stack", "navigator", "executors", "pose")),
    (
        "edges",
        ("io", "sim", "can", "ros2", "experiments", "robustness", "table_iii", "bench", "cli"),
    ),
)
#: The design card's public faces, importable under these names.
PUBLIC_FACES = ("model", "constraints", "dwa_reference", "mpc", "flip_manager", "can")


def module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def layer_of(module: str) -> int | None:
    """Return the layer index of a module (None for the package root, the API on top)."""
    if module == "mpc4wis":
        return None
    first = module.split(".")[1]
    for index, (_, members) in enumerate(LAYERS):
        if first in members:
            return index
    raise AssertionError(f"{module}: in no layer; add it to LAYERS in {__file__}")


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _resolve(module: str, node: ast.ImportFrom) -> str:
    if node.level == 0:
        return node.module or ""
    base = module.split(".")
    is_package = MODULES[module].name == "__init__.py"
    keep = len(base) - node.level + (1 if is_package else 0)
    prefix = ".".join(base[:keep])
    return f"{prefix}.{node.module}" if node.module else prefix


def _target(name: str) -> str | None:
    """The mpc4wis module an imported name refers to (the longest known prefix)."""
    parts = name.split(".")
    while parts:
        candidate = ".".join(parts)
        if candidate in MODULES:
            return candidate
        parts.pop()
    return None


def imports_of(module: str) -> set[str]:
    """The mpc4wis modules ``module`` imports at run time."""
    tree = ast.parse(MODULES[module].read_text(encoding="utf-8"))
    found: set[str] = set()

    def visit(node: ast.AST) -> None:
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            for child in node.orelse:
                visit(child)
            return
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = _resolve(module, node)
            names = [f"{base}.{alias.name}" for alias in node.names] + [base]
        else:
            names = []
        for name in names:
            target = _target(name) if name.startswith("mpc4wis") else None
            if target is not None and target != module:
                found.add(target)
        for child in ast.iter_child_nodes(node):
            visit(child)

    visit(tree)
    # "from mpc4wis.x import y" also names the package mpc4wis.x when y is a module
    return {t for t in found if t != "mpc4wis" or module == "mpc4wis"}


GRAPH = {m: imports_of(m) for m in MODULES}


def test_every_module_has_a_layer() -> None:
    for module in MODULES:
        layer_of(module)


@pytest.mark.parametrize("module", sorted(MODULES))
def test_no_import_points_upwards(module: str) -> None:
    own = layer_of(module)
    if own is None:
        return
    for target in sorted(GRAPH[module]):
        other = layer_of(target)
        assert other is not None and other <= own, (
            f"{module} ({LAYERS[own][0]}) imports {target} "
            f"({'the package root' if other is None else LAYERS[other][0]}), a higher layer"
        )


def test_the_import_graph_has_no_cycle() -> None:
    names = sorted(MODULES)
    index = {m: i for i, m in enumerate(names)}
    rows = [index[a] for a in names for b in GRAPH[a]]
    cols = [index[b] for a in names for b in GRAPH[a]]
    graph = coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(len(names), len(names)))
    _, labels = connected_components(graph, directed=True, connection="strong")
    groups: dict[int, list[str]] = {}
    for name, label in zip(names, labels, strict=True):
        groups.setdefault(int(label), []).append(name)
    cycles = [g for g in groups.values() if len(g) > 1]
    assert not cycles, f"modules that import each other (directly or round about): {cycles}"


def test_the_walker_sees_lazy_imports_and_skips_type_checking_ones() -> None:
    # mpc4wis.sim.result draws with io.plotting inside a method; the planner interfaces
    # name Robot for type checking only.
    assert "mpc4wis.io.plotting" in GRAPH["mpc4wis.sim.result"]
    assert "mpc4wis.model" not in GRAPH["mpc4wis.planning.interfaces"]


@pytest.mark.parametrize("face", PUBLIC_FACES)
def test_public_faces_import(face: str) -> None:
    import importlib

    assert importlib.import_module(f"mpc4wis.{face}").__doc__
