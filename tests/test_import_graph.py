"""The layout's rules, read from the source (imports inside functions count too; imports for
type checkers only are not imports): no circle of imports, nothing below the command line
imports it, the prompting layer does not import the harness, and a task does not know how it
is asked."""

from __future__ import annotations

import ast
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src"


def _modules() -> dict[str, Path]:
    out = {}
    for p in SRC.rglob("*.py"):
        name = ".".join(p.relative_to(SRC).with_suffix("").parts)
        out[name.removesuffix(".__init__")] = p
    return out


def _targets(mods: dict[str, Path], cur: str, node: ast.Import | ast.ImportFrom) -> list[str]:
    if isinstance(node, ast.Import):
        names = [a.name for a in node.names]
    else:
        base = node.module or ""
        if node.level:
            pkg = cur.split(".") if mods[cur].name == "__init__.py" else cur.split(".")[:-1]
            pkg = pkg[: len(pkg) - (node.level - 1)]
            base = ".".join(pkg + ([base] if base else []))
        names = [f"{base}.{a.name}" if f"{base}.{a.name}" in mods else base for a in node.names]
    out = []
    for name in names:
        while name and name not in mods:
            name = name.rpartition(".")[0]
        if name.startswith("recovlm") and name != cur:
            out.append(name)
    return out


def import_graph() -> dict[str, set[str]]:
    mods = _modules()
    graph: dict[str, set[str]] = {m: set() for m in mods}
    for m, path in mods.items():
        tree = ast.parse(path.read_text(encoding="utf-8"))
        typing_only = {id(x) for n in ast.walk(tree)
                       if isinstance(n, ast.If) and "TYPE_CHECKING" in ast.unparse(n.test)
                       for x in ast.walk(n)}
        for node in ast.walk(tree):
            if isinstance(node, (ast.Import, ast.ImportFrom)) and id(node) not in typing_only:
                graph[m].update(_targets(mods, m, node))
    return graph


def circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan's algorithm)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                found.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_the_imports_form_no_circle():
    assert circles(import_graph()) == []


def test_circles_are_found():
    """The check itself: a made-up graph with a circle has it."""
    assert circles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_the_layers_import_downwards_only():
    graph = import_graph()
    above = {m: deps for m, deps in graph.items()}
    assert [m for m, deps in above.items()
            if any(d == "recovlm.cli" or d.startswith("recovlm.cli.") for d in deps)
            and m != "recovlm.__main__" and not m.startswith("recovlm.cli")] == []
    # the harness's core imports no task level: the kinds' table names their modules
    core = ("recovlm.eval.bench", "recovlm.eval.cellrun", "recovlm.eval.kinds",
            "recovlm.eval.executors", "recovlm.eval.estimate", "recovlm.eval.tables",
            "recovlm.eval.report", "recovlm.eval.compare")
    assert [(m, d) for m, deps in above.items() if m.startswith(core)
            for d in deps if d.startswith("recovlm.tasklevel")] == []
    assert [(m, d) for m, deps in above.items() if m.startswith("recovlm.prompting")
            for d in deps if d.startswith(("recovlm.eval", "recovlm.cli"))] == []
    assert [(m, d) for m, deps in above.items() if m.startswith("recovlm.tasks.")
            for d in deps if d.startswith(("recovlm.prompting", "recovlm.eval", "recovlm.policies"))] == []


def test_library_code_logs_and_never_prints():
    """Only the command line prints; the library uses logging (``recovlm.*`` loggers), and
    no function takes ``print`` as its default logger."""
    found = []
    for path in SRC.rglob("*.py"):
        if path.name in ("cli.py", "__main__.py") or "cli" in path.relative_to(SRC).parts[1:-1]:
            continue  # the command line (the package recovlm/cli, the glue modules cli.py)
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            if isinstance(node, ast.Name) and node.id == "print":
                found.append(f"{path.relative_to(SRC)}:{node.lineno}")
    assert found == []
