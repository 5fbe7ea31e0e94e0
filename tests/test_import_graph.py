"""The package's import graph, read from the sources with ``ast`` (every import, function-local ones included,
since a deferred import is still a dependency): no cycle, and no module importing a layer above its own.

Layers, lowest first, following the pipeline (house style): base (errors, fileio, folderio, assets, version) ->
data (with the file formats and drawing of motions: gltf, render with render_figure and render_write) -> model ->
diffusion -> config (the presets, which assemble the model's and the schedule's settings) -> training -> sampling
-> evaluation -> interface (the public API ``kinetween``/``api``, the CLI, the server, the demo and the bench
commands). A module may import its own layer or any layer below.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"
PACKAGE = SRC / "kinetween"
LAYERS = ["base", "data", "model", "diffusion", "training", "sampling", "evaluation", "interface"]
# Every other top-level module is the interface.
TOP_LEVEL = {"errors": "base", "fileio": "base", "folderio": "base", "jsonio": "base", "assets": "base",
             "version": "base", "config": "base", "gltf": "data", "render": "data",
             "render_figure": "data", "render_write": "data"}


def modules() -> dict[str, Path]:
    """Dotted name -> file, for every module of the package (not the shipped add-on or static files)."""
    out = {}
    for path in PACKAGE.rglob("*.py"):
        rel = path.relative_to(PACKAGE).parts
        if rel[:1] == ("assets",) and len(rel) > 1 or rel[:2] == ("server", "static"):
            continue  # package data: the Blender add-on (run inside Blender) and the editor's files
        name = ".".join(("kinetween",) + rel).removesuffix(".py").removesuffix(".__init__")
        out[name] = path
    return out


def layer(name: str) -> str:
    parts = name.split(".")
    if len(parts) == 1:
        return "interface"  # the package itself: kinetween/__init__.py is the public API
    if parts[1] in ("data", "model", "diffusion", "training", "sampling", "evaluation"):
        return parts[1]
    return TOP_LEVEL.get(parts[1], "interface")


def _type_checking_only(tree: ast.AST) -> set[int]:
    """Ids of the import nodes under ``if TYPE_CHECKING:`` (never run)."""
    skip = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            skip |= {id(n) for n in ast.walk(node)}
    return skip


def imports(path: Path, known: dict) -> dict[str, int]:
    """The package modules ``path`` imports -> the line of the first such import."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    skip = _type_checking_only(tree)
    found: dict[str, int] = {}

    def add(target: str, line: int):
        while target not in known and "." in target:
            target = target.rsplit(".", 1)[0]
        if target in known:
            found.setdefault(target, line)

    for node in ast.walk(tree):
        if id(node) in skip:
            continue
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name.startswith("kinetween"):
                    add(a.name, node.lineno)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and (node.module or "").startswith("kinetween"):
            for a in node.names:  # `from pkg import submodule` imports the submodule; anything else, the module
                sub = f"{node.module}.{a.name}"
                add(sub if sub in known else node.module, node.lineno)
    return found


@pytest.fixture(scope="module")
def graph() -> dict[str, dict[str, int]]:
    known = modules()
    return {name: {t: line for t, line in imports(path, known).items() if t != name} for name, path in known.items()}


def test_the_graph_is_read_from_the_sources(graph):
    # Guards the parser itself: a few edges every reader of the code can see.
    assert "kinetween.data.rotations" in graph["kinetween.data.bvh_channels"]
    assert "kinetween.sampling.inbetween" in graph["kinetween.evaluation.benchmark"]
    assert "kinetween.evaluation.evaluate" in graph["kinetween.cli.training"]  # a function-local import counts
    assert len(graph) > 40


def test_no_module_imports_a_higher_layer(graph):
    rank = {name: i for i, name in enumerate(LAYERS)}
    upward = [f"{src} ({layer(src)}) imports {dst} ({layer(dst)}) at line {line}"
              for src, targets in sorted(graph.items()) for dst, line in sorted(targets.items())
              if rank[layer(dst)] > rank[layer(src)]]
    assert not upward, "\n".join(upward)


def test_no_import_cycle(graph):
    state: dict[str, int] = {}  # 1 on the current path, 2 done
    stack: list[str] = []
    cycles = []

    def visit(node: str):
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                cycles.append(" -> ".join(stack[stack.index(nxt):] + [nxt]))
            elif nxt not in state:
                visit(nxt)
        stack.pop()
        state[node] = 2

    for name in sorted(graph):
        if name not in state:
            visit(name)
    assert not cycles, "\n".join(cycles)


def test_a_cycle_and_an_upward_import_would_be_found(tmp_path):
    # The checks on a made-up package: data imports sampling (upward), and two modules import each other.
    pkg = tmp_path / "kinetween"
    (pkg / "data").mkdir(parents=True)
    (pkg / "sampling").mkdir()
    (pkg / "data" / "a.py").write_text("def f():\n    from kinetween.sampling import b\n")
    (pkg / "sampling" / "b.py").write_text("from kinetween.data.a import f\n")
    known = {"kinetween.data.a": pkg / "data" / "a.py", "kinetween.sampling.b": pkg / "sampling" / "b.py"}
    a, b = imports(known["kinetween.data.a"], known), imports(known["kinetween.sampling.b"], known)
    assert a == {"kinetween.sampling.b": 2} and b == {"kinetween.data.a": 1}
    assert LAYERS.index(layer("kinetween.sampling.b")) > LAYERS.index(layer("kinetween.data.a"))
