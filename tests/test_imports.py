"""linmpc's modules import one way: no import cycle, counting imports inside functions too (a
function-level import that closes a cycle only hides it until the function runs)."""
import ast
import importlib
import importlib.util
import pkgutil
from pathlib import Path


def modules() -> dict[str, Path]:
    """Every module of the linmpc package, by dotted name, with its file (codegen/ and runtime/
    live outside linmpc/'s folder in a checkout, so each package is walked from its own path)."""
    found = {}
    for package in ("linmpc", "linmpc.codegen", "linmpc.runtime"):
        path = importlib.import_module(package).__path__
        names = [package] + [m.name for m in pkgutil.walk_packages(path, f"{package}.")]
        for name in names:
            found[name] = Path(importlib.util.find_spec(name).origin)
    return found


def imported(name: str, path: Path, known: set[str]) -> set[str]:
    """The linmpc modules ``name`` imports anywhere in its file (``from x import y``: the
    submodule x.y where y is one, else x)."""
    package = name if path.stem == "__init__" else name.rpartition(".")[0]
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            source = importlib.util.resolve_name("." * node.level + (node.module or ""), package) \
                if node.level else node.module
            subs = {f"{source}.{alias.name}" for alias in node.names} & known
            out.update(subs if subs else {source})
    # a module's own package's __init__ is imported before it: not an edge of a cycle
    return {m for m in out if m in known and m != name and not name.startswith(m + ".")}


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on_stack, found = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_the_cycle_finder_finds_a_cycle_through_a_function_level_import(tmp_path):
    a, b = tmp_path / "a.py", tmp_path / "b.py"
    a.write_text("from . import b\n")
    b.write_text("def f():\n    from .a import g\n")
    known = {"p.a", "p.b"}
    graph = {"p.a": imported("p.a", a, known), "p.b": imported("p.b", b, known)}
    assert cycles(graph) == [["p.a", "p.b"]]


def test_linmpc_has_no_import_cycle():
    found = modules()
    known = set(found)
    graph = {name: imported(name, path, known) for name, path in found.items()}
    assert len(graph) > 40
    assert cycles(graph) == []
