"""`stimnav teleop` as a user runs it."""

from __future__ import annotations

import pytest

from tests.conftest import assert_one_line_error, run_cli


@pytest.mark.slow
def test_teleop_cli_json_reports_tracking_force_and_stability():
    r = run_cli("teleop", "--master", "step", "--delay-ms", "100", "--jitter-ms", "5", "--loss", "0.05", "--json")
    assert r.returncode == 0, r.stderr
    m = r.json()
    assert set(m["tracking_error"]) == {"yaw", "pitch", "roll", "palpation"}
    assert m["tracking_error"]["yaw"]["steady_state_deg"] < 0.2
    assert m["tracking_error"]["yaw"]["max_deg"] > 1.5
    assert m["stable"] is True and m["max_force_n"] < m["force_limit_n"]
    assert m["delay_ms"] == 100 and m["loss"] == 0.05 and m["link"]["dropped"][0] > 0


@pytest.mark.slow
def test_teleop_cli_text():
    r = run_cli("teleop", "--master", "step")
    assert r.returncode == 0, r.stderr
    assert "stable: yes" in r.stdout and "palpation" in r.stdout


def test_teleop_cli_bad_input():
    assert_one_line_error(run_cli("teleop", "--master", "liver"), "unknown --master", "kidney-scan")
    assert_one_line_error(run_cli("teleop", "--master", "step", "--loss", "5"), "--loss", "0.05")
    assert_one_line_error(run_cli("teleop", "--master", "step", "--delay-ms", "-3"), "delay-ms")
    assert_one_line_error(run_cli("teleop", "--master", "step", "--delay-ms", "abc"), "delay-ms")
    assert_one_line_error(run_cli("teleop"), "--master")
