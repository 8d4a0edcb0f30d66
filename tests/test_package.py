"""One import name: `import stimnav` works from any folder, its public API resolves, a checkout
runs its own code, and the rooms are not installed as top-level names."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np

import stimnav

REPO = Path(__file__).resolve().parents[1]


def test_public_api_resolves_and_runs():
    for name in stimnav.__all__:
        assert getattr(stimnav, name) is not None, name
    subject = stimnav.load_subject("colin27")
    hand = stimnav.preset_target(subject, "m1-hand")
    dose = stimnav.plan_efield(subject, hand.cortex_mm, stimnav.get_coil("fig8-70"))
    e = np.asarray(dose.e_at_target)
    assert e.shape == (3,) and np.all(np.isfinite(e)) and np.linalg.norm(e) > 0


def test_from_another_folder_only_stimnav_is_importable(tmp_path):
    code = (
        "import importlib.util, stimnav, stimnav.planning.subject.model as s, stimnav.app.cli as c\n"
        "print(stimnav.__file__); print(s.__file__); print(c.__file__)\n"
        "print([n for n in ('app', 'planning', 'registration', 'robots', 'assets')"
        " if importlib.util.find_spec(n) is not None])\n"
    )
    p = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    top, sub, cli, bare = p.stdout.splitlines()
    # the rooms come from the installed checkout's own folders (the one `pip install -e` named)
    root = Path(top).parents[1]
    assert Path(sub) == root / "planning" / "subject" / "model.py"
    assert Path(cli) == root / "app" / "cli" / "__init__.py"
    assert bare == "[]"


def test_a_checkout_runs_its_own_code():
    import stimnav.planning.subject.model as model

    assert Path(model.__file__).resolve() == REPO / "planning" / "subject" / "model.py"


def test_python_dash_m_stimnav_is_the_cli(tmp_path):
    p = subprocess.run([sys.executable, "-m", "stimnav", "robot", "list"], cwd=tmp_path, capture_output=True,
                       text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert "kim2016" in p.stdout and "zorn2012" in p.stdout


def test_the_readme_python_example_runs(capsys):
    text = (REPO / "README.md").read_text()
    block = text.split("```python\n", 1)[1].split("```", 1)[0]
    exec(compile(block, "README.md", "exec"), {})
    depth, angle = map(float, capsys.readouterr().out.split())
    assert 15.0 < depth < 40.0 and -180.0 <= angle <= 180.0


def test_every_package_of_the_rooms_is_installed():
    """pyproject lists the packages by hand (the rooms map onto `stimnav.`): a folder with an
    __init__.py missing from the list is left out of a wheel, and only an editable install
    (which reads the checkout) would hide it."""
    import tomllib

    cfg = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]
    listed, dirs = set(cfg["packages"]), cfg["package-dir"]
    found = set()
    for name, folder in dirs.items():
        for init in (REPO / folder).rglob("__init__.py"):
            rel = init.parent.relative_to(REPO / folder)
            if "__pycache__" not in rel.parts:
                found.add(".".join((name, *rel.parts)))
    assert found - listed == set(), f"packages missing from pyproject's [tool.setuptools] packages: {sorted(found - listed)}"
