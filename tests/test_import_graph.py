"""The import graph of the ``hierloc`` package has no cycle.

Every ``import`` statement of every module under ``hierloc/`` is read with :mod:`ast`, those
inside functions included (an import inside a function hides a cycle from Python but not from a
reader), and resolved to the ``hierloc`` module it names: ``from hierloc.a import b`` is an edge
to ``hierloc.a.b`` when that is a module and to ``hierloc.a`` otherwise; relative imports are
resolved against the importing module's package.  A package's ``__init__`` is the node of the
package's name.  Edges from a module to the packages that contain it are left out: Python
initializes a parent package before its sub-module, so ``hierloc.cli.data`` importing
``hierloc.cli.args`` is not a cycle through ``hierloc.cli``.
"""

from __future__ import annotations

import ast
from pathlib import Path

import hierloc

SRC = Path(hierloc.__file__).parent


def _modules() -> dict[str, Path]:
    out = {}
    for path in sorted(SRC.rglob("*.py")):
        rel = path.relative_to(SRC.parent).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = path
    return out


def _resolve(name: str, modules: dict[str, Path]) -> str | None:
    """The longest prefix of the dotted ``name`` that is a ``hierloc`` module."""
    parts = name.split(".")
    while parts:
        cand = ".".join(parts)
        if cand in modules:
            return cand
        parts.pop()
    return None


def import_graph() -> dict[str, set[str]]:
    modules = _modules()
    graph: dict[str, set[str]] = {m: set() for m in modules}
    for mod, path in modules.items():
        package = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                    base = ".".join(anchor + ([base] if base else []))
                names = [f"{base}.{a.name}" for a in node.names] or [base]
            for n in names:
                target = _resolve(n, modules)
                if target is None or target == mod or mod.startswith(target + "."):
                    continue
                graph[mod].add(target)
    return graph


def _find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                return stack[stack.index(nxt):] + [nxt]
            if nxt not in state:
                found = visit(nxt)
                if found:
                    return found
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state:
            found = visit(node)
            if found:
                return found
    return None


def test_cycle_finder_finds_a_planted_cycle():
    g = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    cyc = _find_cycle(g)
    assert cyc is not None and cyc[0] == cyc[-1] and set(cyc) == {"a", "b", "c"}
    assert _find_cycle({"a": {"b"}, "b": set(), "c": {"a", "b"}}) is None


def test_graph_sees_imports_inside_functions_and_relative_imports():
    g = import_graph()
    assert "hierloc.cli.common" in g["hierloc.cli.online"]
    assert len(g) > 40 and sum(map(len, g.values())) > 100


def test_no_import_cycle_among_hierloc_modules():
    cycle = _find_cycle(import_graph())
    assert cycle is None, "import cycle: " + " -> ".join(cycle)
