"""Aiming errors recover known offsets and rotations built into constructed poses."""

from __future__ import annotations

import math

import numpy as np
import pytest

from stimnav.planning.placement.aiming import AimingTolerance, aiming_errors, swing_twist_z, tolerance_ratios
from stimnav.registration.frames import exp_so3, make_pose


def _rz(a):
    return exp_so3(np.array([0.0, 0.0, a]))


def _planned(seed=0):
    rng = np.random.default_rng(seed)
    w = rng.standard_normal(3)
    return make_pose(exp_so3(w), rng.uniform(-80, 80, 3))


@pytest.mark.parametrize("seed", range(5))
def test_known_offsets_and_rotations_recover_exactly(seed):
    rng = np.random.default_rng(100 + seed)
    P = _planned(seed)
    dx, dy, dz = rng.uniform(-10, 10, 3)
    tilt = math.radians(rng.uniform(0.5, 40))
    twist = math.radians(rng.uniform(-170, 170))
    phi = rng.uniform(-math.pi, math.pi)  # direction of the tilt axis in the tangent plane
    swing = exp_so3(tilt * np.array([math.cos(phi), math.sin(phi), 0.0]))
    # live = planned, moved by (dx, dy, dz) in the planned tool frame, rotated by swing . twist
    L = P @ make_pose(np.eye(3), np.array([dx, dy, dz])) @ make_pose(swing @ _rz(twist))
    e = aiming_errors(P, L)
    assert e.scalp_x_mm == pytest.approx(dx, abs=1e-9)
    assert e.scalp_y_mm == pytest.approx(dy, abs=1e-9)
    assert e.scalp_mm == pytest.approx(math.hypot(dx, dy), abs=1e-9)
    assert e.depth_mm == pytest.approx(dz, abs=1e-9)
    assert e.tilt_deg == pytest.approx(math.degrees(tilt), abs=1e-7)
    assert e.twist_deg == pytest.approx(math.degrees(twist), abs=1e-7)
    assert e.position_mm == pytest.approx(math.sqrt(dx * dx + dy * dy + dz * dz), abs=1e-9)
    R_rel = swing @ _rz(twist)
    assert e.angle_deg == pytest.approx(math.degrees(math.acos((np.trace(R_rel) - 1) / 2)), abs=1e-6)


def test_twist_sign_follows_right_hand_about_the_tool_axis():
    P = _planned(3)
    assert aiming_errors(P, P @ make_pose(_rz(math.radians(7)))).twist_deg == pytest.approx(7.0)
    assert aiming_errors(P, P @ make_pose(_rz(math.radians(-7)))).twist_deg == pytest.approx(-7.0)
    s, t = swing_twist_z(_rz(math.radians(179.0)))
    assert s == pytest.approx(0.0, abs=1e-9) and math.degrees(t) == pytest.approx(179.0)


def test_line_of_stimulation_distance_to_the_live_axis():
    P = _planned(1)
    # Target 40 mm deep along the planned axis (a cortical target under a coil).
    target = P[:3, 3] + 40.0 * P[:3, 2]
    # Pure tilt about the tool origin by a: the target lies 40 sin(a) from the live axis.
    a = math.radians(10.0)
    L = P @ make_pose(exp_so3(np.array([a, 0.0, 0.0])))
    e = aiming_errors(P, L, target_mm=target)
    assert e.line_mm == pytest.approx(40.0 * math.sin(a), abs=1e-9)
    assert e.target_depth_mm == pytest.approx(40.0 * math.cos(a), abs=1e-9)
    # Sliding along the axis does not move the line.
    e2 = aiming_errors(P, P @ make_pose(np.eye(3), np.array([0, 0, 5.0])), target_mm=target)
    assert e2.line_mm == pytest.approx(0.0, abs=1e-9) and e2.target_depth_mm == pytest.approx(35.0)


def test_on_target_gate_each_tolerance():
    P = _planned(2)
    tol = AimingTolerance(scalp_mm=2.0, depth_mm=2.0, tilt_deg=3.0, twist_deg=5.0)
    assert aiming_errors(P, P, tolerance=tol).on_target
    cases = {
        "scalp_mm": make_pose(np.eye(3), np.array([1.5, 1.5, 0.0])),  # 2.12 mm
        "depth_mm": make_pose(np.eye(3), np.array([0.0, 0.0, -2.1])),
        "tilt_deg": make_pose(exp_so3(np.array([0.0, math.radians(3.1), 0.0]))),
        "twist_deg": make_pose(_rz(math.radians(-5.2))),
    }
    for name, D in cases.items():
        e = aiming_errors(P, P @ D, tolerance=tol)
        assert not e.on_target, name
        assert [k for k, ok in e.within.items() if not ok] == [name]
        assert e.worst(tol) == name
        assert tolerance_ratios(e, tol)[name] > 1.0
    # just inside every tolerance at once: on target
    D = make_pose(exp_so3(np.array([math.radians(2.9), 0, 0])) @ _rz(math.radians(4.9)), np.array([1.4, 1.4, 1.9]))
    assert aiming_errors(P, P @ D, tolerance=tol).on_target
    # a transducer ignores self-rotation
    e = aiming_errors(P, P @ make_pose(_rz(math.radians(60))), tolerance=AimingTolerance(twist_deg=None))
    assert e.on_target and "twist_deg" not in e.within


def test_bad_input_is_refused():
    P = _planned(0)
    with pytest.raises(ValueError, match="4x4"):
        aiming_errors(P[:3], P)
    bad = P.copy()
    bad[0, 0] = 3.0
    with pytest.raises(ValueError, match="rigid"):
        aiming_errors(P, bad)
    nan = P.copy()
    nan[0, 3] = np.nan
    with pytest.raises(ValueError, match="finite"):
        aiming_errors(nan, P)
    with pytest.raises(ValueError, match="target_mm"):
        aiming_errors(P, P, target_mm=[1.0, 2.0])
    with pytest.raises(ValueError, match="tilt_deg"):
        AimingTolerance(tilt_deg=0.0)
