"""The import graph of lidarbench's own modules, built statically from every import statement anywhere in a
file (function-level and TYPE_CHECKING imports count: they are cycles a refactor trips over all the same)."""

from __future__ import annotations

import ast
from pathlib import Path

from repo import REPO_ROOT

# folder -> the package it installs as (setup.py's mapping)
PACKAGES = {"lidarbench": "lidarbench", "pipeline": "lidarbench.pipeline", "server": "lidarbench.server",
            "web": "lidarbench.web"}
# The viewer's app <-> views cycle (gone since the views talk to their tab through web/viewer/host.py) has a
# test of its own, so a regression names it.
KNOWN_CYCLES = {frozenset({"lidarbench.web.viewer.app"}): "web/viewer/app.py <-> the views (issue 17, viewer part)"}


def module_files() -> dict[str, Path]:
    """Every project module name -> its file."""
    found: dict[str, Path] = {}
    for folder, package in PACKAGES.items():
        for path in sorted((REPO_ROOT / folder).rglob("*.py")):
            parts = path.relative_to(REPO_ROOT / folder).with_suffix("").parts
            if parts[-1] == "__init__":
                parts = parts[:-1]
            found[".".join((package, *parts))] = path
    return found


def _resolve(module: str, path: Path, node: ast.ImportFrom) -> str:
    if not node.level:
        return node.module or ""
    base = module.split(".") if path.name == "__init__.py" else module.split(".")[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join([*base, node.module] if node.module else base)


def imports_of(module: str, path: Path, known: set[str]) -> set[str]:
    """The project modules `module` imports (a `from package import name` counts the submodule when
    `name` is one, else the package)."""
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = _resolve(module, path, node)
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in known else base for a in node.names]
        else:
            continue
        for target in targets:
            while target and target not in known:  # `import a.b.c` of a non-module attribute path
                target = target.rpartition(".")[0]
            if target and target != module:
                out.add(target)
    return out


def import_graph() -> dict[str, set[str]]:
    files = module_files()
    known = set(files)
    return {m: imports_of(m, p, known) for m, p in files.items()}


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """One cycle per strongly connected component of more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components: list[list[str]] = []
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = len(index)
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph.get(child, ())))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                component = []
                while True:
                    top = stack.pop()
                    on_stack.discard(top)
                    component.append(top)
                    if top == node:
                        break
                if len(component) > 1:
                    components.append(_one_cycle(graph, set(component)))
    return components


def _one_cycle(graph: dict[str, set[str]], component: set[str]) -> list[str]:
    """A concrete path a -> b -> ... -> a inside one strongly connected component (breadth-first)."""
    start = min(component)
    parents: dict[str, str] = {}
    frontier = [start]
    while frontier:
        nxt = []
        for node in frontier:
            for child in sorted(graph[node] & component):
                if child == start:
                    path = [node]
                    while path[-1] != start:
                        path.append(parents[path[-1]])
                    return [start, *reversed(path[:-1]), start] if len(path) > 1 else [start, node, start]
                if child not in parents:
                    parents[child] = node
                    nxt.append(child)
        frontier = nxt
    return sorted(component)


def _split(found: list[list[str]]) -> tuple[list[list[str]], list[list[str]]]:
    known, other = [], []
    for cycle in found:
        (known if any(k <= set(cycle) for k in KNOWN_CYCLES) else other).append(cycle)
    return known, other


def test_graph_sees_function_level_and_relative_imports(tmp_path: Path) -> None:
    """The parser itself: a function-level, a TYPE_CHECKING and a relative import each make an edge."""
    pkg = tmp_path / "pkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("def f():\n    from pkg.b import x\n")
    (pkg / "b.py").write_text("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from . import c\n")
    (pkg / "c.py").write_text("from .a import f\n")
    known = {"pkg", "pkg.a", "pkg.b", "pkg.c"}
    graph = {m: imports_of(m, pkg / f"{m.split('.')[-1]}.py", known) for m in ("pkg.a", "pkg.b", "pkg.c")}
    graph["pkg"] = set()
    assert graph == {"pkg.a": {"pkg.b"}, "pkg.b": {"pkg.c"}, "pkg.c": {"pkg.a"}, "pkg": set()}
    assert cycles(graph) == [["pkg.a", "pkg.b", "pkg.c", "pkg.a"]]


def test_no_import_cycles_outside_the_viewer() -> None:
    _, other = _split(cycles(import_graph()))
    assert not other, "import cycles:\n" + "\n".join(" -> ".join(c) for c in other)


def test_no_import_cycle_in_the_viewer() -> None:
    known, _ = _split(cycles(import_graph()))
    assert not known, "import cycles:\n" + "\n".join(" -> ".join(c) for c in known)


def test_pipeline_imports_nothing_from_server_or_web() -> None:
    bad = sorted(f"{m} imports {t}" for m, targets in import_graph().items() if m.startswith("lidarbench.pipeline")
                 for t in targets if t.startswith(("lidarbench.server", "lidarbench.web")))
    assert not bad, "\n".join(bad)
