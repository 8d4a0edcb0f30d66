"""The app's modules import each other one way: no cycles among app/ modules (module-level
imports, read with `ast`), and an import inside a function only where it defers a heavy
or optional dependency or breaks a real cycle, each saying why in a comment."""

from __future__ import annotations

import ast
from pathlib import Path

APP = Path(__file__).resolve().parents[2] / "app"


def _module(path: Path) -> str:
    parts = path.relative_to(APP.parent).with_suffix("").parts
    return "stimnav." + ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _top_level_app_imports(tree: ast.Module, name: str, modules: set[str]) -> set[str]:
    """app modules imported at module level (not under `if TYPE_CHECKING:`, not in functions)."""
    out: set[str] = set()
    for node in tree.body:
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            continue
        for n in ast.walk(node) if not isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)) else ():
            if isinstance(n, ast.Import):
                out |= {a.name for a in n.names if a.name in modules}
            elif isinstance(n, ast.ImportFrom) and n.module and n.level == 0:
                if n.module in modules:
                    out.add(n.module)
                out |= {f"{n.module}.{a.name}" for a in n.names if f"{n.module}.{a.name}" in modules}
    out.discard(name)
    return out


def app_import_graph() -> dict[str, set[str]]:
    files = {_module(p): p for p in APP.rglob("*.py")}
    modules = set(files)
    graph = {}
    for name, p in files.items():
        # A package's __init__ is partly run when its submodules load: only an explicit import
        # of the package (`from app.panels import PANELS`) is an edge to it.
        graph[name] = _top_level_app_imports(ast.parse(p.read_text()), name, modules)
    return graph


def find_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Every elementary cycle reachable by depth-first search (one per back edge)."""
    cycles, state, stack = [], {}, []

    def visit(n: str) -> None:
        state[n] = "open"
        stack.append(n)
        for m in sorted(graph.get(n, ())):
            if state.get(m) == "open":
                cycles.append(stack[stack.index(m):] + [m])
            elif m not in state:
                visit(m)
        stack.pop()
        state[n] = "done"

    for n in sorted(graph):
        if n not in state:
            visit(n)
    return cycles


def test_the_cycle_finder_finds_a_cycle():
    g = {"app.a": {"app.b"}, "app.b": {"app.c"}, "app.c": {"app.a"}, "app.d": {"app.a"}}
    assert find_cycles(g) == [["app.a", "app.b", "app.c", "app.a"]]
    assert find_cycles({"app.a": {"app.b"}, "app.b": set()}) == []


def test_no_import_cycles_among_app_modules():
    graph = app_import_graph()
    assert "stimnav.app.server" in graph
    assert "stimnav.app.panels.targets" in graph["stimnav.app.ui"] | graph["stimnav.app.panels"]
    assert find_cycles(graph) == []


def test_imports_inside_functions_say_why():
    """A function-level import of anything is allowed only with a comment on its line or the
    line above saying why (a heavy or optional dependency deferred, or a cycle broken), or in
    a module that says once why its imports are deferred (a top-level `# deferred imports:`
    comment, as the CLI's subcommand modules do: all are imported to build the parser)."""
    bare = []
    for p in sorted(APP.rglob("*.py")):
        lines = p.read_text().splitlines()
        if any(ln.startswith("# deferred imports:") for ln in lines):
            continue
        for f in ast.walk(ast.parse(p.read_text())):
            if not isinstance(f, (ast.FunctionDef, ast.AsyncFunctionDef)):
                continue
            for s in ast.walk(f):
                if isinstance(s, (ast.Import, ast.ImportFrom)):
                    here, above = lines[s.lineno - 1], lines[s.lineno - 2] if s.lineno > 1 else ""
                    if "#" not in here and not above.strip().startswith("#"):
                        bare.append(f"{p.relative_to(APP.parent)}:{s.lineno}: {here.strip()}")
    assert bare == [], "\n".join(bare)
