"""linmpc's modules import one way: no import cycle, counting imports inside functions too (a
function-level import that closes a cycle only hides it until the function runs)."""
import ast
from pathlib import Path

import linmpc

PACKAGE = "linmpc"


def modules() -> dict[str, Path]:
    """Every module of the linmpc package, by dotted name (subpackages may live outside its folder,
    as codegen/ and runtime/ do in a checkout)."""
    found = {}

    def walk(name: str, folders):
        for folder in map(Path, folders):
            for path in sorted(folder.glob("*.py")):
                found[name if path.stem == "__init__" else f"{name}.{path.stem}"] = path
            for sub in sorted(p for p in folder.iterdir() if (p / "__init__.py").is_file()):
                walk(f"{name}.{sub.name}", [sub])

    walk(PACKAGE, linmpc.__path__)
    for sub in ("codegen", "runtime"):
        package = __import__(f"{PACKAGE}.{sub}", fromlist=["_"])
        walk(f"{PACKAGE}.{sub}", package.__path__)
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
            if node.level:
                base = package.split(".")
                base = base[:len(base) - node.level + 1]
                source = ".".join(base + ([node.module] if node.module else []))
            else:
                source = node.module or ""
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
