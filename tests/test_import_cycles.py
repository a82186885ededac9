"""No import cycle among the modules of ``cosim`` and ``controllers``.

The graph is built from the source with ``ast``: every ``import`` and ``from ... import`` statement, at module
level and inside functions (a function-level import that only breaks a cycle is still a cycle: the two
modules cannot be understood, tested or loaded apart). An edge goes to the module a statement names: to
``a.b.c`` for ``from a.b import c`` when ``c`` is a module, else to ``a.b``. A package's ``__init__`` is the
package's node; importing a submodule does not add an edge to its parent package (Python loads the parent
first, but the parent's own imports are its edges). ``if TYPE_CHECKING:`` blocks are skipped: they are
never executed.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("cosim", "controllers")


def _modules() -> dict[str, Path]:
    out: dict[str, Path] = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            out[".".join(parts)] = path
    return out


def _is_type_checking(node: ast.If) -> bool:
    t = node.test
    return (isinstance(t, ast.Name) and t.id == "TYPE_CHECKING") or (
        isinstance(t, ast.Attribute) and t.attr == "TYPE_CHECKING")


def _imports(tree: ast.AST):
    """Every Import/ImportFrom node, outside ``if TYPE_CHECKING:`` blocks."""
    stack = [tree]
    while stack:
        node = stack.pop()
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and _is_type_checking(child):
                stack.extend(child.orelse)
                continue
            if isinstance(child, (ast.Import, ast.ImportFrom)):
                yield child
            stack.append(child)


def _targets(node: ast.Import | ast.ImportFrom, here: str, is_pkg: bool, modules: dict[str, Path]) -> set[str]:
    if isinstance(node, ast.Import):
        names = [a.name for a in node.names]
    else:
        base = node.module or ""
        if node.level:
            anchor = here.split(".") if is_pkg else here.split(".")[:-1]
            anchor = anchor[:len(anchor) - (node.level - 1)]
            base = ".".join(anchor + ([base] if base else []))
        names = [f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base for a in node.names]
    out = set()
    for name in names:
        while name and name not in modules:  # `import a.b.c` of a non-module attribute: its module
            name = name.rpartition(".")[0]
        if name:
            out.add(name)
    return out


def import_graph() -> dict[str, set[str]]:
    modules = _modules()
    graph: dict[str, set[str]] = {}
    for mod, path in modules.items():
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        edges: set[str] = set()
        for node in _imports(tree):
            edges |= _targets(node, mod, path.name == "__init__.py", modules)
        edges.discard(mod)
        graph[mod] = edges
    return graph


def find_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan), each as one cycle through it."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    comps: list[list[str]] = []
    counter = [0]

    def visit(v: str) -> None:  # recursion depth is bounded by the module count (a few hundred)
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                comps.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return [_cycle_through(graph, set(c)) for c in comps]


def _cycle_through(graph: dict[str, set[str]], comp: set[str]) -> list[str]:
    """One shortest cycle inside a strongly connected component, from its first module (breadth first)."""
    start = min(comp)
    prev: dict[str, str] = {}
    frontier = [start]
    while frontier:
        nxt = []
        for v in frontier:
            for w in sorted(graph[v] & comp):
                if w == start:
                    path = [v]
                    while path[-1] != start:
                        path.append(prev[path[-1]])
                    return [start] + path[::-1][1:] + [start]
                if w not in prev:
                    prev[w] = v
                    nxt.append(w)
        frontier = nxt
    return sorted(comp)


def test_the_graph_sees_function_level_and_relative_imports():
    """The checker itself: a known module-level edge and a known function-level edge are in the graph."""
    graph = import_graph()
    assert "cosim.errors" in graph["cosim.plants.base"]
    assert graph["cosim.scenario"], "cosim.scenario imports something"
    tree = ast.parse("def f():\n    from .b import c\n")
    assert _targets(next(_imports(tree)), "cosim.x.a", False, {"cosim.x.b": Path(), "cosim.x.b.c": Path()}) \
        == {"cosim.x.b.c"}
    assert find_cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c", "a"]]


def test_no_import_cycles():
    graph = import_graph()
    cycles = find_cycles(graph)
    lines = []
    for c in cycles:
        edges = ", ".join(f"{a} imports {b} ({_where(a, b)})" for a, b in zip(c, c[1:], strict=False))
        lines.append(f"{' -> '.join(c)}: {edges}")
    assert not cycles, "import cycles (module-level or function-level imports):\n  " + "\n  ".join(lines)


def _where(a: str, b: str) -> str:
    """``line N`` of the first statement of module ``a`` importing ``b`` (for the failure message)."""
    modules = _modules()
    path = modules[a]
    for node in _imports(ast.parse(path.read_text(encoding="utf-8"))):
        if b in _targets(node, a, path.name == "__init__.py", modules):
            return f"{path.relative_to(ROOT)} line {node.lineno}"
    return "?"
