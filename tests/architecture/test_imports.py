"""The package's import graph: no cycles, and imports at module top outside the CLI layer."""

from __future__ import annotations

import ast
from pathlib import Path

import networkx as nx

import vizcraft

PACKAGE = Path(vizcraft.__file__).resolve().parent


def _modules() -> dict[str, Path]:
    out = {}
    for p in PACKAGE.rglob("*.py"):
        parts = ("vizcraft",) + p.relative_to(PACKAGE).with_suffix("").parts
        out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = p
    return out


def _imports(name: str, path: Path, modules: dict) -> list[tuple[str, bool]]:
    """(imported vizcraft module, whether the import is at module top) for each import."""
    tree = ast.parse(path.read_text())
    top = {id(n) for n in tree.body}
    package = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
    found = []
    for node in ast.walk(tree):
        targets = []
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = package[:len(package) - node.level + 1] if node.level else []
            mod = ".".join(base + ([node.module] if node.module else []))
            targets = [f"{mod}.{a.name}" if f"{mod}.{a.name}" in modules else mod for a in node.names]
        for t in targets:
            while t not in modules and "." in t:
                t = t.rsplit(".", 1)[0]
            if t in modules and t != name:
                found.append((t, id(node) in top))
    return found


def import_graph(top_level_only: bool = False) -> nx.DiGraph:
    """vizcraft's modules and who imports whom (function-level imports too, unless told)."""
    modules = _modules()
    g = nx.DiGraph()
    g.add_nodes_from(modules)
    for name, path in modules.items():
        for target, at_top in _imports(name, path, modules):
            if at_top or not top_level_only:
                g.add_edge(name, target)
    return g


def test_no_import_cycles():
    cycles = list(nx.simple_cycles(import_graph()))
    assert not cycles, "import cycles: " + "; ".join(" -> ".join(c + [c[0]]) for c in cycles[:10])


def test_the_cycle_check_sees_a_cycle():
    g = import_graph()
    g.add_edge("vizcraft.geometry.camera", "vizcraft.reshape.track")     # a foundation reaching up
    assert list(nx.simple_cycles(g))


def test_the_foundations_never_import_the_tools():
    """geometry, video and the file containers sit below every tool."""
    g = import_graph()
    tools = ("vizcraft.reshape", "vizcraft.augment", "vizcraft.blend", "vizcraft.materials", "vizcraft.ui", "vizcraft.live",
             "vizcraft.cli", "vizcraft.demo")
    for base in ("vizcraft.geometry", "vizcraft.video", "vizcraft.npzfile", "vizcraft.fileio", "vizcraft.body"):
        for mod in [m for m in g if m == base or m.startswith(base + ".")]:
            reached = nx.descendants(g, mod)
            up = sorted(r for r in reached if r.startswith(tools))
            assert not up, f"{mod} imports (directly or not) {', '.join(up)}"


def test_every_package_names_its_public_api_and_every_name_resolves():
    import importlib

    packages = sorted(n for n, p in _modules().items() if p.name == "__init__.py" and n != "vizcraft")
    for name in packages:
        pkg = importlib.import_module(name)
        assert getattr(pkg, "__doc__", None), f"{name}: no docstring"
        public = getattr(pkg, "__all__", None)
        assert public, f"{name}: no __all__ naming its public API"
        for attr in public:
            assert getattr(pkg, attr) is not None, f"{name}.{attr}"


def test_the_command_line_starts_without_the_heavy_libraries():
    """`vizcraft --help` imports every tool's cli module; none may pull in torch, mediapipe,
    Anny or OpenGL (they take seconds: benchmarks/cli_startup.py)."""
    import subprocess
    import sys

    code = ("import sys, vizcraft.cli; "
            "print(' '.join(m for m in ('torch', 'mediapipe', 'anny', 'moderngl', 'trimesh') if m in sys.modules))")
    loaded = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert loaded == "", f"importing vizcraft.cli loads {loaded}"


def test_the_blender_addon_stands_alone():
    """vizcraft.blender.addon runs inside Blender's Python, which has no vizcraft: it imports no
    vizcraft module, and none imports it (it imports bpy)."""
    g = import_graph()
    addon = "vizcraft.blender.addon"
    assert addon in g
    assert not list(g.successors(addon)), f"{addon} imports {sorted(g.successors(addon))}"
    assert not list(g.predecessors(addon)), f"{addon} is imported by {sorted(g.predecessors(addon))}"
