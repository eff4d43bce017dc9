"""The package's shape: acyclic imports, layers that point one way, short functions.

The import graph is read with ``ast`` from every module of ``mvrecon`` and counts every
import statement, function-level ones included (a lazy import that only hides a cycle is
still a cycle). ``from package import name`` is an edge to ``package.name`` when that is a
module, else to ``package``.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1] / "mvrecon"

#: Layers, lowest first: a module may import modules of its own package or of lower layers.
#: (A module's layer is that of the longest prefix listed.)
LAYERS = [
    ("mvrecon.errors", "mvrecon.versions"),
    ("mvrecon.settings",),
    ("mvrecon.memory",),
    ("mvrecon.io.atomic", "mvrecon.io.paths", "mvrecon.io.images", "mvrecon.io.masks", "mvrecon.io.mesh"),
    ("mvrecon.camera",),
    ("mvrecon.isosurface",),
    ("mvrecon.dataset", "mvrecon.volume"),
    ("mvrecon.bounds",),
    ("mvrecon.io",),  # the dataset loaders and their registry build Datasets
    ("mvrecon.kernels", "mvrecon.viewer"),
    (
        "mvrecon.carving",
        "mvrecon.stereo",
        "mvrecon.mvs",
        "mvrecon.fusion",
        "mvrecon.evaluate",
        "mvrecon.scenes",
        "mvrecon.sfm",
    ),
    ("mvrecon.distributed",),  # the depth and fusion stages as Dask tasks (methods and commands use it)
    ("mvrecon.methods",),
    ("mvrecon.report", "mvrecon.provenance"),
    ("mvrecon.pipeline",),
    ("mvrecon.demo",),
    ("mvrecon.cli",),
    ("mvrecon",),
]


def _modules() -> dict[str, Path]:
    mods = {}
    for p in ROOT.rglob("*.py"):
        parts = ["mvrecon", *p.relative_to(ROOT).with_suffix("").parts]
        if parts[-1] == "__init__":
            parts = parts[:-1]
        mods[".".join(parts)] = p
    return mods


def _edges(mods: dict[str, Path]) -> dict[str, set[str]]:
    edges = {}
    for name, path in mods.items():
        pkg = name if path.name == "__init__.py" else name.rpartition(".")[0]
        out = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                out.update(a.name for a in node.names if a.name.startswith("mvrecon"))
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = pkg.split(".")[: len(pkg.split(".")) - node.level + 1]
                    target = ".".join(base + ([node.module] if node.module else []))
                else:
                    target = node.module or ""
                if target.split(".")[0] != "mvrecon":
                    continue
                for a in node.names:
                    out.add(f"{target}.{a.name}" if f"{target}.{a.name}" in mods else target)
        edges[name] = {t for t in out if t in mods and t != name}
    return edges


def _layer(name: str) -> int:
    best, rank = -1, None
    for i, group in enumerate(LAYERS):
        for prefix in group:
            if (name == prefix or name.startswith(prefix + ".")) and len(prefix) > best:
                best, rank = len(prefix), i
    assert rank is not None, f"{name} is in no layer: add it to LAYERS in tests/test_structure.py"
    return rank


def _package(name: str) -> str:
    """The unit a module belongs to for the layer rule (its subpackage, or itself)."""
    parts = name.split(".")
    return ".".join(parts[:2]) if len(parts) > 1 else name


def _cycle(edges: dict[str, set[str]]) -> list[str] | None:
    """One import cycle of the graph, or None (depth-first search)."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(v: str) -> list[str] | None:
        state[v] = 1
        stack.append(v)
        for w in sorted(edges.get(v, ())):
            if state.get(w) == 1:
                return stack[stack.index(w) :] + [w]
            if w not in state and (found := visit(w)):
                return found
        stack.pop()
        state[v] = 2
        return None

    for v in sorted(edges):
        if v not in state and (found := visit(v)):
            return found
    return None


def _violations(edges: dict[str, set[str]]) -> list[str]:
    """Edges against the layering. Method packages may import each other (the cycle test keeps that
    acyclic); elsewhere a module imports its own package at its layer, or lower layers."""
    peers = _layer("mvrecon.carving")
    bad = []
    for a, targets in edges.items():
        for b in targets:
            la, lb = _layer(a), _layer(b)
            if lb > la or (lb == la and la != peers and _package(a) != _package(b)):
                bad.append(f"{a} -> {b}")
    return sorted(bad)


def test_import_graph_is_acyclic():
    cycle = _cycle(_edges(_modules()))
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_layers_point_one_way():
    bad = _violations(_edges(_modules()))
    assert not bad, "imports against the layering (see docs/architecture.md): " + ", ".join(bad)


def test_the_checks_can_fail():
    """A core module importing the CLI, or a loader imported by an io primitive, is caught; so is a cycle."""
    assert _violations({"mvrecon.dataset": {"mvrecon.cli.parser"}}) == ["mvrecon.dataset -> mvrecon.cli.parser"]
    assert _violations({"mvrecon.io.mesh": {"mvrecon.io.native"}})
    assert not _violations({"mvrecon.io.native": {"mvrecon.io.images"}, "mvrecon.stereo": {"mvrecon.mvs"}})
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": set()}) is None


def test_no_function_over_100_lines():
    long = []
    for name, path in _modules().items():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                body = node.body
                if body and isinstance(body[0], ast.Expr) and isinstance(getattr(body[0], "value", None), ast.Constant):
                    body = body[1:]
                if body:
                    n = body[-1].end_lineno - body[0].lineno + 1
                    if n > 100:
                        long.append(f"{name}.{node.name} ({n} lines)")
    assert not long, "functions over 100 lines (docstring excluded): " + ", ".join(long)
