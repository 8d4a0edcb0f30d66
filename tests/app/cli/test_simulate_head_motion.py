"""`stimnav simulate --plan P --head-motion fast|sneeze|file:PATH ...`: the contract's fields,
a recorded motion replayed, and bad options (one line, exit 2)."""

from __future__ import annotations

import numpy as np
import pytest

from stimnav.registration.frames import make_pose
from stimnav.robots.sim.head_motion_file import write_head_motion_csv
from tests.conftest import assert_one_line_error, run_cli


@pytest.fixture(scope="module")
def tus_plan(tmp_path_factory):
    d = tmp_path_factory.mktemp("plan")
    t = d / "targets.csv"
    t.write_text("name,x,y,z,angle_deg\nM1,-38,-20,58,0\n")
    plan = d / "plan.json"
    r = run_cli("plan", "--subject", "colin27", "--targets", t, "--tool", "transducer", "--out", plan)
    assert r.returncode == 0, r.stderr
    return plan


@pytest.mark.slow
def test_contract_fields_when_following_a_fast_head(tus_plan):
    r = run_cli("simulate", "--plan", tus_plan, "--strategy", "closed-loop", "--head-motion", "fast", "--tracker-hz", "335",
                "--tracker-latency-ms", "5", "--control-hz", "500", "--predict", "on", "--head-peak-mm-s", "60",
                "--duration", "3", "--json")
    assert r.returncode == 0, r.stderr
    d = r.json()
    assert {"mean", "p95", "max"} <= set(d["latency_ms"]) and d["latency_ms"]["mean"] <= 10.0
    assert d["latency_breakdown_ms"]["tracker"]["mean"] == pytest.approx(5.0, abs=0.01)
    assert d["head_speed_mm_s"]["peak"] == pytest.approx(60.0, rel=0.03) and d["head_speed_mm_s"]["p95"] > 10.0
    assert {"rms", "max", "max_while_moving"} <= set(d["tracking_error_mm"])
    assert d["tracking_error_mm"]["max_while_moving"] < 1.0  # the worn kim2016
    assert d["prediction"] == "on" and d["limited_by"] in ("loop", "servo", "speed limit")
    # today's fields are all still there
    assert d["robot"] == "kim2016" and d["summary"]["closed-loop"]["position_error_mm"]["n"] == 1
    assert d["targets"][0]["ok"] and d["targets"][0]["position_error_mm"] < 0.3


@pytest.mark.slow
def test_a_recorded_motion_is_replayed_with_prediction_off(tus_plan, tmp_path):
    t = np.arange(0.0, 3.0, 0.004)
    poses = [make_pose(p=[20.0 * np.sin(2.0 * s), 0.0, 1000.0]) for s in t]  # peak 40 mm/s
    path = write_head_motion_csv(tmp_path / "rec.csv", t, poses)
    r = run_cli("simulate", "--plan", tus_plan, "--head-motion", f"file:{path}", "--tracker-hz", "250",
                "--tracker-latency-ms", "8", "--predict", "off", "--duration", "3", "--json")
    assert r.returncode == 0, r.stderr
    d = r.json()
    assert d["prediction"] == "off" and d["head_motion"] == f"file:{path}"
    assert d["head_speed_mm_s"]["peak"] == pytest.approx(40.0, rel=0.03)  # the file's motion, at the target


@pytest.mark.parametrize("args, words", [
    (["--tracker-hz", "0"], ["--tracker-hz", "(0, 1000]"]),
    (["--control-hz", "300"], ["--control-hz", "whole number of ms"]),
    (["--head-motion", "wobble"], ["wobble", "file:PATH"]),
])
def test_bad_options_are_one_line_exit_2(args, words, tmp_path):
    r = run_cli("simulate", "--robot", "kim2016", "--plan", tmp_path / "none.json", "--head-motion", "fast", *args)
    assert_one_line_error(r, *words)
