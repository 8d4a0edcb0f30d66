"""An import inside a function of app/ only where it defers a heavy or optional dependency
or breaks a real cycle, each saying why in a comment (cycles: tests/test_architecture.py)."""

from __future__ import annotations

import ast
from pathlib import Path

APP = Path(__file__).resolve().parents[2] / "app"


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
