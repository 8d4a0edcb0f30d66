"""The papers' experiments (Kim & Lee 2016, Zorn et al. 2012, Najafi 2009) at small sizes (the CLI runs the full ones)."""

import numpy as np
import pytest

from stimnav.robots.experiments import papers as X
from stimnav.robots.models.registry import get_robot
from stimnav.robots.control.supervisor import StopReason


@pytest.mark.slow
def test_kim2016_fig9_open_vs_closed():
    out = X.kim2016_fig9(get_robot("kim2016"), repetitions=1, seed=0)
    o, c = out["summary"]["open-loop"], out["summary"]["closed-loop"]
    assert o["position_error_mm"]["n"] == 4 and c["failed"] == 0
    # open loop: millimetres and degrees (paper 6.3 mm / 6.9 deg)
    assert o["position_error_mm"]["mean"] > 2.0 and o["orientation_error_deg"]["mean"] > 1.0
    # closed loop: the paper's 0.1 mm / 0.1 deg
    assert c["position_error_mm"]["mean"] <= 0.1 and c["orientation_error_deg"]["mean"] <= 0.1
    assert not [e for e in c["events"] if e["kind"] == "stop"]


@pytest.mark.slow
def test_zorn2012_table1_order_of_strategies():
    poses, skins = X.sphere_targets(3)
    out = X.zorn2012_table1(get_robot("zorn2012"), poses, skins, seed=0)
    s = {k: v["tangential_error_mm"]["mean"] for k, v in out["summary"].items()}
    assert all(v["failed"] == 0 for v in out["summary"].values())
    assert s["closed-loop"] <= 0.6
    assert s["closed-loop"] < s["corrected"] < s["open-loop"]
    # the normal error is the scalp's compression under the 4 N contact (k = 2 N/mm), for all
    for v in out["summary"].values():
        assert v["normal_error_mm"]["mean"] == pytest.approx(2.0, abs=0.3)
    rows = [r for r in out["targets"] if r["strategy"] == "closed-loop"]
    assert all(abs(r["force_n"] - 4.0) < 0.5 for r in rows)


@pytest.mark.parametrize("motion", ["drift", "shift", "oscillation"])
def test_compensation_keeps_the_error_below_1mm(motion):
    poses, _ = X.sphere_targets(1)
    out = X.zorn2012_compensation(get_robot("zorn2012"), poses[0], head_motion=motion, duration_s=12.0, seed=1)
    s = out["summary"]["compensation"]
    assert s["position_error_mm"]["max"] <= 1.0
    assert out["head_displacement_max_mm"] > (1.0 if motion == "drift" else 5.0)
    assert not [e for e in s["events"] if e["kind"] == "stop"]


def test_jump_stops_within_one_control_cycle():
    poses, _ = X.sphere_targets(1)
    out = X.zorn2012_compensation(get_robot("zorn2012"), poses[0], head_motion="jump", duration_s=7.0, seed=0)
    st = out["stop"]
    assert st["reason"] in (StopReason.HEAD_JUMP.value, StopReason.HEAD_SPEED.value, StopReason.HEAD_UNPREDICTABLE.value)
    assert st["message"]
    assert st["hold_reached_joints_after_s"] <= st["control_period_s"]
    assert st["after_jump_start_s"] < 0.2  # seen within a few frames (60 Hz, 20 ms latency)


def test_force_phases():
    poses, skins = X.sphere_targets(1)
    out = X.zorn2012_force(get_robot("zorn2012"), poses[0], skins[0], seed=0)
    assert out["settle_within_0p5n_s"] is not None and out["settle_within_0p5n_s"] <= 3.0
    assert out["max_abs_error_n"]["IV"] <= 0.5 and out["max_abs_error_n"]["V"] <= 0.5
    assert out["max_force_n"] < out["hard_limit_n"]
    assert out["j4_travel_in_IV_mm"] == pytest.approx(5.0, abs=0.5)  # J4 gave way to the head


@pytest.mark.slow
def test_repeatability_small_grid():
    poses, _ = X.sphere_targets(3)
    out = X.zorn2012_repeatability(get_robot("zorn2012"), poses, rounds=3, seed=0)
    sd = out["summary"]["open-loop"]["repeatability_sd_mm"]
    assert sd["n"] == 3 and sd["max"] < 0.7


def test_fault_injection_sample():
    poses, skins = X.sphere_targets(1)
    out = X.fault_injection(get_robot("zorn2012"), poses[0], skins[0], runs=4, seed=0, duration_s=4.0)
    assert out["commands"] > 1000
    assert out["violations"] == 0
    assert out["unexplained_stops"] == 0
    assert out["missed_hazards"] == 0
    assert out["runs_not_ok"] == []
    assert sum(out["stops_by_reason"].values()) > 0  # faults were injected and caught
    assert out["injected"].get("out_of_limit_command", 0) > 0


def test_sphere_targets_are_tangent():
    poses, skins = X.sphere_targets(10)
    for T, s in zip(poses, skins):
        assert np.allclose(-T[:3, 2], s.normal)
        assert s.depth(T[:3, 3])[0] == pytest.approx(0.0, abs=1e-9)


def test_self_rotation_mid_range_puts_j7_at_zero():
    r = get_robot("zorn2012")
    poses, _ = X.sphere_targets(5)
    turned = X.self_rotation_mid_range(r, poses)
    for T, T2 in zip(poses, turned):
        np.testing.assert_allclose(T2[:3, 3], T[:3, 3])  # same place, same normal
        np.testing.assert_allclose(T2[:3, 2], T[:3, 2], atol=1e-12)
        q = r.ik(np.linalg.inv(r.head_from_robot) @ T2).q
        assert abs(q[6]) < 1e-6
