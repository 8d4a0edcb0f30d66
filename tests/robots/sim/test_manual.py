"""The scripted manual operator: its error split agrees with the navigator's, it corrects the
largest error first, converges without noise, and respects its time limit."""

from __future__ import annotations

import math

import numpy as np
import pytest

from stimnav.planning.placement.aiming import aiming_errors
from stimnav.robots.sim.manual import ASSUMPTIONS, Operator, OperatorModel, mean_errors, run_manual, split_errors
from stimnav.registration.frames import exp_so3, invert, make_pose
from stimnav.robots.sim.tracker_sim import SimulatedTracker, TrackerConfig

NOISELESS = dict(gain_sd=0.0, direction_sd_deg=0.0, floor_mm=0.0, floor_deg=0.0, slide_tilt_deg_per_mm=0.0,
                 tremor_mm=0.0, tremor_deg=0.0, lock_shift_mm=0.0, lock_shift_deg=0.0, reaction_log_sd=0.0)


def _pose(rng):
    return make_pose(exp_so3(rng.standard_normal(3)), rng.uniform(-60, 60, 3))


def _quiet_tracker():
    return SimulatedTracker(TrackerConfig(position_rms_mm=0.0, rotation_rms_deg=0.0, drift_mm_per_30min=0.0, occlusion={}))


def test_split_matches_the_navigator_errors():
    rng = np.random.default_rng(4)
    for _ in range(20):
        P, L = _pose(rng), _pose(rng)
        e = split_errors(invert(P) @ L)
        a = aiming_errors(P, L)
        assert e["x"] == pytest.approx(a.scalp_x_mm) and e["y"] == pytest.approx(a.scalp_y_mm)
        assert e["depth"] == pytest.approx(a.depth_mm)
        assert math.degrees(e["tilt"]) == pytest.approx(a.tilt_deg, abs=1e-7)
        assert math.degrees(e["twist"]) == pytest.approx(a.twist_deg, abs=1e-6)


def test_noiseless_operator_reaches_tolerance_and_stops():
    P = _pose(np.random.default_rng(0))
    op = Operator(OperatorModel(**NOISELESS), tracker=_quiet_tracker(), seed=1)
    tr = op.run(P, time_limit_s=60.0)
    assert tr.reached and tr.time_to_tolerance_s is not None and tr.time_to_tolerance_s <= tr.duration_s <= 60.0
    a = aiming_errors(P, P)  # on target means inside the default tolerances
    assert tr.scalp_mm <= 2.0 and abs(tr.depth_mm) <= 2.0 and tr.angle_deg <= 3.0 and a.on_target
    assert tr.moves >= 2


def test_largest_error_first_and_the_grip_couples_tilt_to_position():
    P = _pose(np.random.default_rng(2))
    tilt = math.radians(12.0)  # 4x the 3 deg tolerance; scalp 3 mm = 1.5x its tolerance
    start = P @ make_pose(exp_so3(np.array([tilt, 0.0, 0.0])), np.array([3.0, 0.0, 0.0]))
    m = OperatorModel(**NOISELESS, give_up_moves=1000)
    op = Operator(m, tracker=_quiet_tracker(), seed=0)
    e0 = split_errors(invert(P) @ start)
    D, _, _ = op._move("tilt", e0, invert(P) @ start)
    e1 = split_errors(D)
    assert e1["tilt"] == pytest.approx(0.0, abs=1e-9)  # the tilt is fixed ...
    # ... but the tool turned about the grip 60 mm behind its origin, which slid the origin
    slide = np.linalg.norm(D[:3, 3] - (invert(P) @ start)[:3, 3])
    assert slide == pytest.approx(2 * m.pivot_mm * math.sin(tilt / 2), rel=1e-9)
    tr = op.run(P, start=start, time_limit_s=60.0)
    # first look: tilt is the worst; the second look sees it fixed
    assert tr.trace[0][3] == pytest.approx(12.0, abs=1e-6)
    assert tr.trace[1][3] == pytest.approx(0.0, abs=1e-6)
    assert tr.reached


def test_time_limit_is_respected():
    P = _pose(np.random.default_rng(3))
    tr = Operator(seed=5).run(P, time_limit_s=3.0)
    assert tr.duration_s <= 3.0 and not tr.reached
    assert tr.position_mm > 5.0  # a few seconds are not enough to fix a 15-30 mm start
    with pytest.raises(ValueError, match="time limit"):
        Operator().run(P, time_limit_s=0.0)
    with pytest.raises(ValueError, match="gain_sd"):
        OperatorModel(gain_sd=-1.0)


def test_run_manual_is_seeded_and_summarised():
    rng = np.random.default_rng(7)
    targets = {f"T{i}": _pose(rng) for i in range(3)}
    a = run_manual(targets, 60.0, seed=3, operators=2)
    b = run_manual(targets, 60.0, seed=3, operators=2)
    assert [t.position_mm for t in a] == [t.position_mm for t in b]
    assert len(a) == 6
    s = mean_errors(a)
    assert s["position_mm"] == pytest.approx(np.mean([t.position_mm for t in a]))
    assert "fixing arm" in ASSUMPTIONS and "Fitts" in ASSUMPTIONS
    with pytest.raises(ValueError, match="no targets"):
        run_manual({}, 60.0)


@pytest.mark.slow
def test_cli_prints_manual_vs_open_and_closed_loop_with_assumptions():
    from tests.conftest import assert_one_line_error, run_cli

    r = run_cli("simulate", "--robot", "kim2016", "--experiment", "kim2016-manual-vs-robot", "--repetitions", "1", "--json")
    assert r.returncode == 0, r.stderr
    out = r.json()
    assert out["experiment"] == "kim2016-manual-vs-robot"
    conds = {c["condition"]: c for c in out["conditions"]}
    assert set(conds) == {"manual-60s", "manual-no-limit", "open-loop", "closed-loop"}
    for c in conds.values():
        assert c["position_mm"] >= 0 and c["angle_deg"] >= 0 and c["n"] >= 4
    # the manual means are the means of the manual trials listed
    for key in ("manual-60s", "manual-no-limit"):
        trials = out["manual_trials"][key]
        assert conds[key]["position_mm"] == pytest.approx(np.mean([t["position_mm"] for t in trials]))
        assert conds[key]["angle_deg"] == pytest.approx(np.mean([t["angle_deg"] for t in trials]))
        assert all(t["duration_s"] <= 60.0 for t in trials) if key == "manual-60s" else True
    # the robot rows are the robot experiment's visits of the same four targets
    for key in ("open-loop", "closed-loop"):
        rows = [t for t in out["robot_targets"] if t["strategy"] == key]
        assert conds[key]["position_mm"] == pytest.approx(np.mean([t["position_error_mm"] for t in rows]))
    assert conds["closed-loop"]["paper_position_mm"] == 0.1 and conds["manual-60s"]["paper_position_mm"] == 7.1
    assert "operator model" in out["assumptions"].lower() and "time limit" in out["assumptions"]
    assert out["sensitivity"] and {"lock_shift_mm_deg", "limit_position_mm"} <= set(out["sensitivity"][0])
    bad = run_cli("simulate", "--robot", "zorn2012", "--experiment", "kim2016-manual-vs-robot", "--json")
    assert_one_line_error(bad, "kim2016")
