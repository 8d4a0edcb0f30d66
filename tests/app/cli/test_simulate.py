"""`stimnav simulate`: experiments, plans, bad input, and a record that survives SIGKILL."""

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from stimnav.robots.io.record import read_record
from tests.conftest import REPO, assert_one_line_error, run_cli


@pytest.mark.slow  # over a second in the quick loop
def test_force_experiment_json():
    r = run_cli("simulate", "--robot", "zorn2012", "--experiment", "zorn2012-force", "--json")
    assert r.returncode == 0, r.stderr
    d = r.json()
    assert d["experiment"] == "zorn2012-force"
    assert set(d["phases_s"]) == {"I", "II", "III", "IV", "V"}
    assert d["max_force_n"] < d["hard_limit_n"]
    assert d["settle_within_0p5n_s"] <= 3.0
    assert "events" in d["summary"]["force"]


@pytest.mark.slow
def test_kim_fig9_small_json_and_table_text():
    r = run_cli("simulate", "--robot", "kim2016", "--experiment", "kim2016-fig9", "--repetitions", "1", "--json")
    assert r.returncode == 0, r.stderr
    d = r.json()
    assert set(d["summary"]) == {"open-loop", "closed-loop"}
    for s in d["summary"].values():
        for k in ("position_error_mm", "orientation_error_deg"):
            assert {"mean", "sd", "max"} <= set(s[k])
        assert isinstance(s["events"], list)
    assert len(d["targets"]) == 8 and {"target", "strategy", "position_error_mm"} <= set(d["targets"][0])
    assert d["summary"]["closed-loop"]["position_error_mm"]["mean"] < d["summary"]["open-loop"]["position_error_mm"]["mean"]


@pytest.mark.slow
def test_table1_prints_like_the_paper():
    r = run_cli("simulate", "--robot", "zorn2012", "--experiment", "zorn2012-table1", "--targets", "1")
    assert r.returncode == 0, r.stderr
    assert "TABLE I" in r.stdout
    for line in ("Open loop ", "Closed loop", "Open loop with correction", "after head movement"):
        assert line in r.stdout


def _m1_plan(tmp_path, tool: str, angle_deg: float):
    """`stimnav plan` of one target at M1 on colin27 for `tool`; the plan file's path."""
    t = tmp_path / "targets.csv"
    t.write_text(f"name,x,y,z,angle_deg\nM1,-38,-20,58,{angle_deg:g}\n")
    plan = tmp_path / "plan.json"
    r = run_cli("plan", "--subject", "colin27", "--targets", t, "--tool", tool, "--out", plan)
    assert r.returncode == 0, r.stderr
    return plan


@pytest.mark.slow
def test_plan_file_closed_loop(tmp_path):
    plan = _m1_plan(tmp_path, "coil", angle_deg=-45)
    r = run_cli("simulate", "--robot", "zorn2012", "--plan", plan, "--strategy", "closed-loop", "--json")
    assert r.returncode == 0, r.stderr
    d = r.json()
    s = d["summary"]["closed-loop"]
    assert s["failed"] == 0
    assert s["tangential_error_mm"]["mean"] < 0.6
    assert len(d["targets"]) == 1


@pytest.mark.slow
def test_transducer_plan_on_kim_and_najafi(tmp_path):
    plan = _m1_plan(tmp_path, "transducer", angle_deg=0)
    r = run_cli("simulate", "--robot", "kim2016", "--plan", plan, "--json")
    assert r.returncode == 0, r.stderr
    s = r.json()["summary"]["closed-loop"]
    assert s["failed"] == 0 and s["position_error_mm"]["mean"] < 0.2
    r = run_cli("simulate", "--robot", "najafi2009", "--plan", plan, "--json")  # open loop by default
    assert r.returncode == 0, r.stderr
    assert r.json()["summary"]["open-loop"]["failed"] == 0
    assert_one_line_error(run_cli("simulate", "--robot", "najafi2009", "--plan", plan, "--strategy", "closed-loop"),
                          "open-loop")


def test_bad_input_is_one_line():
    assert_one_line_error(run_cli("simulate", "--robot", "kim2016", "--experiment", "zorn2012-table1"), "zorn2012")
    assert_one_line_error(run_cli("simulate", "--robot", "nosuch", "--experiment", "zorn2012-force"), "unknown robot")
    assert_one_line_error(run_cli("simulate", "--robot", "zorn2012", "--experiment", "zorn2012-table1",
                                  "--targets", "0"), "--targets")
    assert_one_line_error(run_cli("simulate", "--robot", "zorn2012", "--plan", "/nonexistent/plan.json"))


@pytest.mark.slow
def test_record_survives_sigkill(tmp_path):
    rec = tmp_path / "session.jsonl"
    env = dict(os.environ, PYTHONPATH=str(REPO))
    p = subprocess.Popen([sys.executable, "-m", "stimnav", "simulate", "--robot", "zorn2012", "--experiment",
                          "zorn2012-table1", "--targets", "5", "--record", str(rec)],
                         cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.time() + 120
        while time.time() < deadline:
            if rec.exists() and rec.stat().st_size > 400_000:
                break
            if p.poll() is not None:
                break
            time.sleep(0.05)
        assert p.poll() is None, "the session ended before it could be killed"
        p.send_signal(signal.SIGKILL)
        p.wait(10)
    finally:
        if p.poll() is None:
            p.kill()
    r = read_record(rec)  # readable: at most the line being written is cut
    assert len(r.entries) > 100
    kinds = r.kinds()
    assert {"session_start", "command", "measurement", "state"} <= kinds
    assert "session_end" not in kinds
    assert [e["seq"] for e in r.entries] == list(range(len(r.entries)))
    cmds = [e for e in r.entries if e["kind"] == "command"]
    assert np.asarray(cmds[-1]["data"]["q"]).shape == (7,)
    ts = [e["t"] for e in r.entries if e["kind"] == "state"]
    assert ts == sorted(ts)


@pytest.mark.slow
def test_robot_defaults_to_the_experiments_or_the_plans(tmp_path):
    # The experiment names its robot; a plan's tool picks the robot that suits it.
    r = run_cli("simulate", "--experiment", "zorn2012-table1", "--targets", "1", "--json")
    assert r.returncode == 0, r.stderr
    assert r.json()["robot"] == "zorn2012"
    t = tmp_path / "targets.csv"
    t.write_text("name,x,y,z\nM1,-38,-20,58\n")
    plan = tmp_path / "plan.json"
    assert run_cli("plan", "--subject", "colin27", "--targets", t, "--tool", "transducer", "--out", plan).returncode == 0
    r = run_cli("simulate", "--plan", plan, "--json")
    assert r.returncode == 0, r.stderr
    assert r.json()["robot"] == "kim2016"


# --- a plan runs on its own subject's mount, as the app mounts it (issue 29) --------------------
def _json(*args):
    r = run_cli(*map(str, args), "--json")
    assert r.returncode == 0, r.stderr
    return r.json()


@pytest.mark.slow
def test_a_plan_runs_on_its_subjects_mount(tmp_path):
    """fsaverage's plan: the robot stands where mount_for_plan puts it for that subject (read
    from the plan file), not on Colin 27's default base."""
    from stimnav.planning.placement.mounting import mount_for_plan
    from stimnav.planning.plan.schema import load_plan
    from stimnav.robots.models.registry import get_robot

    plan = tmp_path / "plan.json"
    _json("plan", "--subject", "fsaverage", "--position", "C3", "--tool", "coil", "--out", plan)
    d = _json("simulate", "--plan", plan, "--robot", "zorn2012")
    want = mount_for_plan("zorn2012", load_plan(plan)).image_from_robot
    assert np.allclose(d["mount"]["image_from_robot"], want, atol=1e-9)
    assert np.linalg.norm(want[:3, 3] - get_robot("zorn2012").head_from_robot[:3, 3]) > 10.0
    assert [t["ok"] for t in d["targets"]] == [True]


@pytest.mark.slow
def test_plans_on_a_real_head_reach_the_target_headless(real_head_builds, tmp_path):
    """The hand knob planned on a real head (IXI012, built as a user builds it) and run headless
    over several seeds, for the coil robot and the worn transducer robot: every run reaches it.
    On Colin 27's default mount (before issue 29) zorn2012 ended "no contact (force loop slow)"
    in 5 of 20 seeds here and kim2016 could not reach the pose in any
    (benchmarks/bench_real_head_plans.py)."""
    _, subject = real_head_builds("IXI012-HH-1211")
    for robot, tool, rule in (("zorn2012", "coil", "arm centre"), ("kim2016", "transducer", "least-spread")):
        plan = tmp_path / f"{robot}.json"
        _json("plan", "--subject", subject.folder, "--preset", "m1-hand", "--tool", tool, "--out", plan)
        for seed in range(4):
            d = _json("simulate", "--plan", plan, "--robot", robot, "--seed", seed)
            assert rule in d["mount"]["rule"], d["mount"]
            assert all(t["ok"] for t in d["targets"]), (robot, seed, d["targets"])
