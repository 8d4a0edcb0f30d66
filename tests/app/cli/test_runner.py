"""The tests' fast CLI runner (`run_cli`, a fork of the warm zygote `tests/cli_zygote.py`) gives
what a new `python -m stimnav` interpreter gives: the same return code, stdout and stderr."""

from __future__ import annotations

import pytest

from tests.conftest import run_cli, run_cli_subprocess

CASES = [
    ("robot", "list", "--json"),  # JSON on stdout, exit 0
    ("robot", "fk", "kim2016", "--joints", "1,2"),  # bad input: one line, exit 2
    ("robot", "--help"),  # argparse's SystemExit(0)
    ("robot", "fk"),  # argparse's usage error, exit 2
    ("nope",),  # an unknown subcommand
]


@pytest.mark.parametrize("args", CASES, ids=lambda a: " ".join(a))
def test_the_warm_runner_gives_what_a_new_interpreter_gives(args):
    fast, cold = run_cli(*args), run_cli_subprocess(*args)
    assert (fast.returncode, fast.stdout, fast.stderr) == (cold.returncode, cold.stdout, cold.stderr)


def test_each_run_is_its_own_process_in_its_own_directory(tmp_path):
    # a plan written with a relative path lands in the cwd given, and a failed run leaves no state
    t = tmp_path / "t.csv"
    t.write_text("name,x,y,z\nm1,-38,-20,60\n")
    assert run_cli("plan", "--subject", "nope", "--targets", "t.csv", "--tool", "coil", "--out", "p.json", cwd=tmp_path).returncode == 2
    r = run_cli("plan", "--subject", "colin27", "--targets", "t.csv", "--tool", "coil", "--out", "p.json", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "p.json").is_file()
