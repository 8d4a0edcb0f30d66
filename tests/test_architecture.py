"""The dependency rule, read from the imports of every module (top-level and inside functions).

Rooms: registration/ <- robots/ (and planning/) <- app/. registration imports nothing of
ours; robots never imports planning or app; no room below app imports app or viser.
Inside robots/ the layers point one way, models <- control <- sim <- experiments:

  models       registration, rigid
  control      + models
  io           + models, control (it writes and streams control's data types)
  sim          + control, io        stimulation (a session's devices) is a sibling of sim
  experiments  + sim, stimulation
  teleop       models, control, sim, io (and nothing but app imports teleop)

`rigid` (the compiled rotation log) sits with models, at the bottom.
"""

from __future__ import annotations

import ast
import functools
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
ROOMS = ("app", "planning", "registration", "robots")

# what each robots/ sub-package may import of robots/ (itself always allowed)
ROBOTS_ALLOWED = {
    "rigid": set(),
    "models": {"rigid"},
    "control": {"rigid", "models"},
    "io": {"rigid", "models", "control"},
    "sim": {"rigid", "models", "control", "io"},
    "stimulation": {"rigid", "models", "control", "io"},
    "experiments": {"rigid", "models", "control", "io", "sim", "stimulation"},
    "teleop": {"rigid", "models", "control", "io", "sim"},
    "devices": {"rigid", "models", "control", "io", "stimulation"},
}


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


@functools.lru_cache(maxsize=None)
def _tree(path: Path) -> ast.Module:
    return ast.parse(path.read_text(), filename=str(path))


@functools.lru_cache(maxsize=None)
def _raw_imports(path: Path) -> frozenset[str]:
    """Absolute names of every module `path` imports, as written (relative imports resolved)."""
    tree = _tree(path)
    here = _module_name(path).split(".")
    package = here if path.name == "__init__.py" else here[:-1]
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            out.add(mod)
            out.update(f"{mod}.{a.name}" for a in node.names)  # `from robots import sim`
    return frozenset(out)


def _imports(path: Path) -> set[str]:
    """Names of every module `path` imports, rooms named as in the tree (`stimnav.` dropped)."""
    return {n.removeprefix("stimnav.") for n in _raw_imports(path)}


def _all_python() -> list[Path]:
    skip = {".git", "__pycache__", "build"}
    return sorted(p for p in ROOT.rglob("*.py") if not skip & set(p.relative_to(ROOT).parts))


def test_one_import_name():
    # the rooms are installed under stimnav.* only: a bare `from planning...` would work from the
    # checkout's root but not from an installed copy
    # a line scan, not a parse: every .py of the tree, tests and benchmarks too
    bare = re.compile(r"^\s*(?:from|import)\s+(?:app|planning|registration|robots|assets)(?:\.|\s|$)", re.M)
    bad = [f"{p.relative_to(ROOT)}: {m.group(0).strip()}" for p in _all_python() for m in bare.finditer(p.read_text())]
    assert bad == []
    assert not bare.search("from stimnav.planning import x\nimport stimnav.app\n")
    assert bare.search("def f():\n    from planning.subject import model\n")
    assert "stimnav.robots.sim.room" in _raw_imports(ROOT / "robots/experiments/papers.py")


def _modules(room: str) -> list[Path]:
    return sorted(p for p in (ROOT / room).rglob("*.py") if "__pycache__" not in p.parts)


def _robots_part(name: str) -> str | None:
    """robots.<part> of a module name (None outside robots)."""
    parts = name.split(".")
    return parts[1] if parts[0] == "robots" and len(parts) > 1 else None


def _violations(room: str, check) -> list[str]:
    bad = []
    for path in _modules(room):
        for name in sorted(_imports(path)):
            why = check(_module_name(path), name)
            if why:
                bad.append(f"{path.relative_to(ROOT)} imports {name}: {why}")
    return bad


def test_the_rule_sees_every_module_and_its_imports():
    # the reader finds imports hidden inside functions too (a broken reader passes everything)
    mods = {_module_name(p) for p in _modules("robots")}
    assert {"robots.models.base", "robots.control.controllers", "robots.sim.room",
            "robots.experiments.papers", "robots.io.record", "robots.teleop.loop"} <= mods
    assert "robots.sim.room" in _imports(ROOT / "robots/experiments/papers.py")
    assert "robots.models.base" in _imports(ROOT / "robots/models/registry.py")


def test_reader_catches_a_wrong_arrow(tmp_path):
    probe = tmp_path / "probe.py"
    probe.write_text("def f():\n    from robots.sim.room import Room\n    import viser\n    return Room\n")
    tree_imports = set()
    for node in ast.walk(ast.parse(probe.read_text())):
        if isinstance(node, ast.ImportFrom):
            tree_imports.add(node.module)
        elif isinstance(node, ast.Import):
            tree_imports.update(a.name for a in node.names)
    assert tree_imports == {"robots.sim.room", "viser"}
    assert _robots_check("robots.models.probe", "robots.sim.room")  # models -> sim: upward
    assert _robots_check("robots.control.probe", "robots.sim.room")
    assert _robots_check("robots.sim.probe", "robots.experiments.papers")
    assert _robots_check("robots.sim.probe", "robots.teleop.loop")
    assert _robots_check("robots.sim.probe", "viser")
    assert _robots_check("robots.sim.probe", "planning.plan.schema")
    assert _robots_check("robots.newpart.probe", "robots.models.base")  # not in the table
    assert _robots_check("robots.experiments.probe", "robots.sim.room") is None
    assert _robots_check("robots.stimulation.probe", "robots.control.supervisor") is None
    assert _robots_check("robots.control.probe", "registration.frames") is None


def _robots_check(me: str, name: str) -> str | None:
    root = name.split(".")[0]
    if root in ("app", "viser"):
        return "robots/ imports no UI"
    if root == "planning":
        return "robots/ knows nothing about plans"
    if root != "robots":
        return None
    mine, theirs = _robots_part(me), _robots_part(name)
    if theirs is None or theirs == mine:
        return None
    if theirs == "teleop":
        return "nothing but app imports teleop"
    allowed = ROBOTS_ALLOWED.get(mine)
    if allowed is None:
        return f"robots.{mine} is not in the layer table (add it to ROBOTS_ALLOWED and the architecture page)"
    if theirs not in allowed:
        return f"robots.{mine} may import only {', '.join(sorted(allowed)) or 'nothing of robots'}"
    return None


@pytest.mark.parametrize("room", ["robots"])
def test_robots_layers_point_one_way(room):
    assert _violations(room, _robots_check) == []


def test_registration_imports_nothing_of_ours():
    def check(me, name):
        root = name.split(".")[0]
        if root in ("app", "planning", "robots", "viser"):
            return "registration/ is the lowest room"
        return None

    assert _violations("registration", check) == []


def test_planning_imports_no_ui():
    def check(me, name):
        return "planning/ imports no UI" if name.split(".")[0] in ("app", "viser") else None

    assert _violations("planning", check) == []


def test_only_app_imports_teleop():
    def check(me, name):
        return "nothing but app and robots.teleop imports teleop" if name.startswith("robots.teleop") else None

    bad = []
    for room in ("planning", "registration"):
        bad += _violations(room, check)
    assert bad == []


def _robot_names() -> set[str]:
    from stimnav.robots.models.registry import list_robots

    return set(list_robots())


def _name_comparisons(path: Path, names: set[str]) -> list[str]:
    """Places in `path` that compare something with a literal robot name (==, !=, in, match)."""
    out = []
    for node in ast.walk(_tree(path)):
        consts = []
        if isinstance(node, ast.Compare):
            for side in [node.left, *node.comparators]:
                elts = side.elts if isinstance(side, (ast.Tuple, ast.List, ast.Set)) else [side]
                consts += [e.value for e in elts if isinstance(e, ast.Constant)]
        elif isinstance(node, ast.MatchValue) and isinstance(node.value, ast.Constant):
            consts.append(node.value.value)
        out += [f"{path.name}:{node.lineno} compares with {c!r}" for c in consts if c in names]
    return out


def test_no_robot_names_outside_the_models():
    # a robot says what it is through its traits (mount, mount_rule, mount_needs, tool, ...):
    # code that branches on a robot's name breaks for the next robot
    names = _robot_names()
    bad = [f"{p.parent.relative_to(ROOT)}/{hit}" for room in ROOMS + ("benchmarks",) for p in _modules(room)
           if p.relative_to(ROOT).parts[:2] != ("robots", "models") for hit in _name_comparisons(p, names)]
    assert bad == []


def test_the_name_check_sees_a_comparison(tmp_path):
    probe = tmp_path / "probe.py"
    probe.write_text("def f(r):\n    if r.name == 'zorn2012' or r in ('kim2016', 'x'):\n        return 1\n"
                     "    if r.name == 'zorn2012x':\n        return 3\n"
                     "    match r:\n        case 'najafi2009':\n            return 2\n")
    hits = _name_comparisons(probe, _robot_names())
    assert hits == ["probe.py:2 compares with 'zorn2012'", "probe.py:2 compares with 'kim2016'",
                    "probe.py:7 compares with 'najafi2009'"]


def _module_level_imports(tree: ast.Module, name: str, modules: set[str]) -> set[str]:
    """Our modules imported at module level, under `if TYPE_CHECKING:` too (a circle for the
    type checker is a circle in the design), not inside functions."""
    out: set[str] = set()
    for node in tree.body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            continue
        for n in ast.walk(node):
            if isinstance(n, ast.Import):
                out |= {a.name.removeprefix("stimnav.") for a in n.names} & modules
            elif isinstance(n, ast.ImportFrom) and n.module and n.level == 0:
                mod = n.module.removeprefix("stimnav.")
                out |= ({mod} | {f"{mod}.{a.name}" for a in n.names}) & modules
    out.discard(name)
    return out


def import_graph(rooms=ROOMS) -> dict[str, set[str]]:
    files = {_module_name(p): p for room in rooms for p in _modules(room)}
    # A package's __init__ is partly run when its submodules load: only an explicit import of
    # the package (`from app.panels import PANELS`) is an edge to it.
    return {name: _module_level_imports(_tree(p), name, set(files)) for name, p in files.items()}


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


def test_no_import_cycle_in_any_package():
    graph = import_graph()
    assert "app.server" in graph and "planning.plan.schema" in graph["planning.plan.planner"]
    assert "app.panels.targets" in graph["app.ui"] | graph["app.panels"]
    assert find_cycles(graph) == []


# Setting a private attribute of a library's module, where the library offers no other way:
# ANTsPy reads its registration seed only from `ants.config._random_seed`, and its public
# `set_ants_deterministic` also forces one thread and seeds numpy's global generator: set in one
# place, `planning/subject/mni.py`'s `ants_seed`.
PRIVATE_ALLOWED = {("planning/subject/mni.py", "ants.config._random_seed")}


def _private_sets(path: Path) -> list[str]:
    """Assignments to `x._name` where x is not self/cls, and setattr(x, "_name", ...)."""
    out = []
    for node in ast.walk(_tree(path)):
        targets = node.targets if isinstance(node, ast.Assign) else [node.target] if isinstance(node, (ast.AugAssign, ast.AnnAssign)) else []
        for t in targets:
            for e in t.elts if isinstance(t, (ast.Tuple, ast.List)) else [t]:
                if (isinstance(e, ast.Attribute) and e.attr.startswith("_") and not e.attr.startswith("__")
                        and not (isinstance(e.value, ast.Name) and e.value.id in ("self", "cls"))):
                    out.append((node.lineno, ast.unparse(e)))
        if (isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "setattr"
                and len(node.args) > 1 and isinstance(node.args[1], ast.Constant) and str(node.args[1].value).startswith("_")):
            out.append((node.lineno, f"setattr({ast.unparse(node.args[0])}, {node.args[1].value!r})"))
    return [f"{line}: {what}" for line, what in out]


def test_nothing_sets_a_private_attribute_of_another_object():
    # an object that attaches itself to another (app._efield_view = ...) is state nobody owns
    bad = [f"{p.relative_to(ROOT)}:{hit}" for room in ROOMS for p in _modules(room) for hit in _private_sets(p)
           if (str(p.relative_to(ROOT)), hit.split(": ", 1)[1]) not in PRIVATE_ALLOWED]
    assert bad == []


def test_the_private_check_sees_an_attachment(tmp_path):
    probe = tmp_path / "probe.py"
    probe.write_text("def f(app, self):\n    app._view = 1\n    self._ok = 2\n    a.b, c._d = 3, 4\n"
                     "    setattr(app, '_x', 5)\n    app.__dict__\n")
    assert _private_sets(probe) == ["2: app._view", "4: c._d", "5: setattr(app, '_x')"]


def _one_letter_apart(a: str, b: str) -> bool:
    """a and b differ by one inserted, deleted or changed letter (coil / coils)."""
    if a == b or abs(len(a) - len(b)) > 1:
        return False
    if len(a) == len(b):
        return sum(x != y for x, y in zip(a, b)) == 1
    short, long_ = sorted((a, b), key=len)
    return any(long_[:i] + long_[i + 1:] == short for i in range(len(long_)))


def test_no_two_modules_of_a_package_differ_by_a_letter():
    bad = []
    for room in ROOMS + ("assets",):
        for folder in {p.parent for p in _modules(room)}:
            names = sorted(p.stem for p in folder.glob("*.py") if p.stem != "__init__")
            names += sorted(p.name for p in folder.iterdir() if (p / "__init__.py").is_file())
            bad += [f"{folder.relative_to(ROOT)}: {a} / {b}" for i, a in enumerate(names) for b in names[i + 1:]
                    if _one_letter_apart(a, b)]
    assert bad == []
    assert _one_letter_apart("coil", "coils") and _one_letter_apart("skin", "skim") and not _one_letter_apart("skin", "scalp")


def test_the_product_never_imports_the_digitisation_simulator():
    # registration.digitisation_model simulates what a pointer meets on a head, with known
    # truth: for tests and benchmarks; the product must not depend on a simulator
    bad = [str(p.relative_to(ROOT)) for room in ROOMS for p in _modules(room)
           if p.name != "digitisation_model.py" and "registration.digitisation_model" in _imports(p)]
    assert bad == []
