"""`stimnav robot ...` through the real CLI (subprocess), checked against the Python model."""

from __future__ import annotations

import json

import numpy as np
import pytest

from stimnav.robots.models.kim2016 import Kim2016
from stimnav.robots.models.registry import ROBOTS, get_robot, list_robots
from tests.conftest import assert_one_line_error, run_cli

Q_USER = [120.0, -20.0, 3.0, 9.0, 62.0]  # deg, deg, deg, deg, mm


@pytest.fixture(scope="module")
def kim():
    return Kim2016()


def test_registry():
    assert "kim2016" in list_robots() and ROBOTS["kim2016"] is Kim2016
    assert isinstance(get_robot("kim2016"), Kim2016)
    with pytest.raises(ValueError, match="known robots: .*kim2016"):
        get_robot("nope")


def test_list():
    r = run_cli("robot", "list", "--json")
    assert r.returncode == 0, r.stderr
    names = [x["name"] for x in r.json()["robots"]]
    assert names == list_robots()
    kim = next(x for x in r.json()["robots"] if x["name"] == "kim2016")
    assert kim["task"] == "focus_beam" and kim["tool"] == "transducer"
    r = run_cli("robot", "list")
    assert r.returncode == 0 and "kim2016" in r.stdout


def test_info(kim):
    r = run_cli("robot", "info", "kim2016", "--json")
    assert r.returncode == 0, r.stderr
    out = r.json()
    assert [j["name"] for j in out["joints"]] == ["theta1", "theta2", "theta3", "theta4", "d"]
    assert [j["unit"] for j in out["joints"]] == ["deg", "deg", "deg", "deg", "mm"]
    for j, jj in zip(out["joints"], kim.joints):
        assert (j["lower"], j["upper"], j["max_speed"]) == (jj.lower, jj.upper, jj.max_speed)
    for key in ("alpha_deg", "beta_deg", "gamma_deg", "delta_deg", "eta_deg", "d1_mm", "d2_mm", "psi_deg"):
        assert out["params"][key] == pytest.approx(kim.params[key])
    assert (out["params"]["alpha_deg"], out["params"]["beta_deg"], out["params"]["eta_deg"]) == (42, 80, 20)
    assert np.allclose(out["head_from_robot"], kim.head_from_robot)
    r = run_cli("robot", "info", "kim2016")
    assert r.returncode == 0 and "psi_deg" in r.stdout and "head_from_robot" in r.stdout


def test_fk_matches_the_model(kim):
    r = run_cli("robot", "fk", "kim2016", "--joints", ",".join(map(str, Q_USER)), "--json")
    assert r.returncode == 0, r.stderr
    out = r.json()
    T = kim.fk(kim.to_internal(Q_USER))
    assert np.abs(np.array(out["robot_from_tool"]) - T).max() < 1e-9
    assert np.allclose(out["focus_mm"], T[:3, 3]) and np.allclose(out["beam_direction"], T[:3, 2])
    assert abs(np.linalg.norm(out["beam_direction"]) - 1.0) < 1e-12
    r = run_cli("robot", "fk", "kim2016", "--joints", ",".join(map(str, Q_USER)))
    assert r.returncode == 0 and "focus_mm" in r.stdout and "beam_direction" in r.stdout


def test_ik_from_focus_and_direction_round_trips(kim, tmp_path):
    T = kim.fk(kim.to_internal(Q_USER))
    f = ",".join(f"{v:.12f}" for v in T[:3, 3])
    d = ",".join(f"{v:.12f}" for v in T[:3, 2])
    assert T[0, 2] < 0  # a leading minus sign after an option must work
    r = run_cli("robot", "ik", "kim2016", "--focus", f, "--direction", d,
                "--near", ",".join(map(str, Q_USER)), "--json")
    assert r.returncode == 0, r.stderr
    out = r.json()
    assert out["status"] == "ok"
    assert np.allclose(out["joints"], Q_USER, atol=1e-6)  # the seed picks the generating branch
    T2 = kim.fk(kim.to_internal(out["joints"]))
    assert np.linalg.norm(T2[:3, 3] - T[:3, 3]) < 1e-6

    # fk --json output is a valid --pose-json
    pose = tmp_path / "pose.json"
    pose.write_text(run_cli("robot", "fk", "kim2016", "--joints", ",".join(map(str, Q_USER)), "--json").stdout)
    r = run_cli("robot", "ik", "kim2016", "--pose-json", pose)
    assert r.returncode == 0, r.stderr
    assert "status: ok" in r.stdout and "joints:" in r.stdout


def test_ik_unreachable_reports_status():
    r = run_cli("robot", "ik", "kim2016", "--focus", "0,0,400", "--direction", "1,0,0", "--json")
    assert r.returncode == 1
    out = r.json()
    assert out["status"] == "out_of_reach" and out["joints"] is None and out["message"]


@pytest.mark.parametrize(
    "args, words",
    [
        (("robot", "fk", "kim2016", "--joints", "1,2,3"), ("5 joints", "got 3")),
        (("robot", "fk", "kim2016", "--joints", "120,nan,0,9,62"), ("finite",)),
        (("robot", "fk", "kim2016", "--joints", "120,abc,0,9,62"), ("numbers",)),
        (("robot", "fk", "kim2016", "--joints", "-10,-20,0,9,62"), ("limits", "theta1")),
        (("robot", "fk", "nope", "--joints", "1"), ("unknown robot", "kim2016")),
        (("robot", "info", "nope"), ("unknown robot",)),
        (("robot", "ik", "nope", "--focus", "0,0,0", "--direction", "0,0,1"), ("unknown robot",)),
        (("robot", "ik", "kim2016", "--focus", "0,0", "--direction", "0,0,1"), ("--focus", "3")),
        (("robot", "ik", "kim2016", "--focus", "0,0,nan", "--direction", "0,0,1"), ("finite",)),
        (("robot", "ik", "kim2016", "--focus", "0,0,1", "--direction", "0,0,0"), ("non-zero",)),
        (("robot", "ik", "kim2016", "--focus", "0,0,1"), ("--direction",)),
        (("robot", "ik", "kim2016"), ("--pose-json",)),
        (("robot", "ik", "kim2016", "--focus", "0,0,1", "--direction", "0,0,1", "--near", "1,2"), ("5 joints",)),
    ],
)
def test_bad_input_is_one_line_exit_2(args, words):
    assert_one_line_error(run_cli(*args), *words)


def test_bad_pose_json(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    assert_one_line_error(run_cli("robot", "ik", "kim2016", "--pose-json", bad), "not valid JSON")
    bad.write_text(json.dumps({"robot_from_tool": [[1, 0], [0, 1]]}))
    assert_one_line_error(run_cli("robot", "ik", "kim2016", "--pose-json", bad), "4x4")
    assert_one_line_error(run_cli("robot", "ik", "kim2016", "--pose-json", tmp_path / "missing.json"), "missing.json")


@pytest.mark.parametrize("name", list_robots())
def test_every_registered_robot_round_trips_through_the_cli(name, tmp_path):
    """The CLI is generic over the registry: info, fk at home, ik of that pose."""
    robot = get_robot(name)
    info = run_cli("robot", "info", name, "--json")
    assert info.returncode == 0, info.stderr
    assert [j["name"] for j in info.json()["joints"]] == [j.name for j in robot.joints]
    q_user = robot.to_user(robot.home())
    fk = run_cli("robot", "fk", name, "--joints", ",".join(f"{v:.12g}" for v in q_user), "--json")
    assert fk.returncode == 0, fk.stderr
    T = np.array(fk.json()["robot_from_tool"])
    assert np.abs(T - robot.fk(robot.home())).max() < 1e-9
    pose = tmp_path / "pose.json"
    pose.write_text(fk.stdout)
    ik = run_cli("robot", "ik", name, "--pose-json", pose, "--json")
    assert ik.returncode == 0, ik.stdout + ik.stderr
    T2 = robot.fk(robot.to_internal(ik.json()["joints"]))
    if robot.task == "pose":
        assert np.abs(T2 - T).max() < 1e-6
    else:
        assert np.linalg.norm(T2[:3, 3] - T[:3, 3]) < 1e-6 and np.allclose(T2[:3, 2], T[:3, 2], atol=1e-9)
