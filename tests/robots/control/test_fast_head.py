"""Heads that move as people move: the scenarios, recorded motion from a file, the head
prediction and its trust, the gate that tightens with it, and following (slow)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from stimnav.registration.frames import exp_so3, make_pose
from stimnav.robots.control.prediction import HeadPredictor
from stimnav.robots.control.supervisor import StopReason
from stimnav.robots.experiments import papers as X
from stimnav.robots.experiments.moving_head import FollowConfig, follow_target, summarise_follow
from stimnav.robots.models.registry import get_robot
from stimnav.robots.sim.head_motion import HeadMotion, Jump, Movements, Recorded, Shift, standard_motion
from stimnav.robots.sim.head_motion_file import read_head_motion_csv, write_head_motion_csv
from stimnav.robots.stimulation.gate import PulseGate, StimulationTolerance

T0 = make_pose(exp_so3([0.1, -0.2, 0.05]), [30.0, -20.0, 1100.0])
SIGMA = 0.25 / math.sqrt(3.0)  # the tracker's per-axis noise


def _positions(m, ts):
    return m.tracker_from_head_many(ts)[:, :3, 3]


def test_movements_peak_at_the_speed_asked_and_stay_near_rest():
    m = HeadMotion(T0, Movements(seed=3, peak_mm_s=50.0, radius_mm=10.0))
    ts = np.arange(0.0, 20.0, 2e-4)
    P = _positions(m, ts)
    v = np.linalg.norm(np.diff(P, axis=0), axis=1) / 2e-4
    assert v.max() == pytest.approx(50.0, rel=2e-3)  # the first move peaks at the full speed
    assert np.linalg.norm(P - T0[:3, 3], axis=1).max() <= 10.0 + 1e-9
    assert np.mean(v > 5.0) > 0.2  # moving a good part of the time
    assert np.array_equal(P, _positions(HeadMotion(T0, Movements(seed=3, peak_mm_s=50.0, radius_mm=10.0)), ts))


@pytest.mark.slow
@pytest.mark.parametrize("name, disp_mm, peak_mm_s", [("still", 18.0, 32.0), ("free", 63.0, 86.0)])
def test_scenarios_are_at_least_as_rough_as_real_sessions(name, disp_mm, peak_mm_s):
    """Richter et al.: over 30 min, 18 mm (still) to 63 mm (free), peaks of 32-86 mm/s."""
    ts = np.arange(0.0, 1800.0, 2e-3)
    for seed in (0, 1, 2):
        m = standard_motion(name, T0, seed, start_s=0.0)
        P = np.concatenate([_positions(m, ts[i:i + 100_000]) for i in range(0, len(ts), 100_000)])
        assert np.linalg.norm(P - P[0], axis=1).max() >= disp_mm
        assert (np.linalg.norm(np.diff(P, axis=0), axis=1) / 2e-3).max() >= peak_mm_s


def test_recorded_motion_replays_the_file(tmp_path):
    t = np.arange(0.0, 2.0, 0.01) + 37.0  # the recording's own clock
    poses = np.array([make_pose(exp_so3([0.0, 0.0, 0.2 * math.sin(3 * s)]) @ T0[:3, :3],
                                T0[:3, 3] + [15.0 * math.sin(2 * s), 0.0, 5.0 * s]) for s in t - 37.0])
    path = write_head_motion_csv(tmp_path / "rec.csv", t, poses)
    tt, pp = read_head_motion_csv(path)
    assert np.allclose(tt, t) and np.allclose(pp, poses, atol=1e-4)
    room_T0 = make_pose(p=[0.0, 0.0, 1000.0])
    m = standard_motion(f"file:{path}", room_T0, start_s=1.0)
    # from 1 s on, the head marker moves as recorded, the rotation changes as recorded
    got = m.tracker_from_head_many(1.0 + (t[:50] - 37.0))
    assert np.allclose(got[:, :3, 3] - room_T0[:3, 3], poses[:50, :3, 3] - poses[0, :3, 3], atol=1e-4)
    assert np.allclose(got[:, :3, :3], poses[:50, :3, :3] @ poses[0, :3, :3].T, atol=1e-6)
    mid = m.tracker_from_head(1.0 + 0.005)[:3, 3] - room_T0[:3, 3]  # halfway between two samples: linear
    assert np.allclose(mid, 0.5 * (poses[0, :3, 3] + poses[1, :3, 3]) - poses[0, :3, 3], atol=1e-4)
    assert np.allclose(m.tracker_from_head(100.0), m.tracker_from_head(1.0 + 1.99))  # holds after the end
    assert Recorded(tt, pp).duration_s == pytest.approx(1.99)


@pytest.mark.parametrize("text, words", [
    ("t,x,y\n0,1,2\n", "header"),
    ("t_s,x_mm,y_mm,z_mm,qw,qx,qy,qz\n0,0,0,0,1,0,0,0\n", "at least 2"),
    ("t_s,x_mm,y_mm,z_mm,qw,qx,qy,qz\n0,0,0,0,1,0,0,0\n0,1,0,0,1,0,0,0\n", "increase strictly"),
    ("t_s,x_mm,y_mm,z_mm,qw,qx,qy,qz\n0,0,0,0,1,0,0,0\n1,0,0,0,0,0,0,0\n", "zero quaternion"),
    ("t_s,x_mm,y_mm,z_mm,qw,qx,qy,qz\n0,0,0,0,1,0,0,0\n1,a,0,0,1,0,0,0\n", "not 8 numbers"),
    ("t_s,x_mm,y_mm,z_mm,qw,qx,qy,qz\n0,0,0,0,1,0,0\n", "give 8"),
])
def test_bad_motion_files_say_what_is_wrong(tmp_path, text, words):
    p = tmp_path / "m.csv"
    p.write_text(text)
    with pytest.raises(ValueError, match=words) as e:
        read_head_motion_csv(p)
    assert "\n" not in str(e.value)


def _feed(motion, seconds, rate=335.0, seed=0, horizon=0.005):
    """Noisy frames of `motion` into a predictor; (prediction errors `horizon` ahead, innovations)."""
    rng = np.random.default_rng(seed)
    p = HeadPredictor()
    errs, inns = [], []
    for k in range(int(seconds * rate)):
        t = k / rate
        M = motion(t).copy()
        M[:3, 3] += rng.normal(0.0, SIGMA, 3)
        inn = p.update(t, M)
        if inn is not None:
            inns.append(inn)
        pr = p.predict(t + horizon)
        if t > 0.3:
            errs.append((t, float(np.linalg.norm(pr[0][:3, 3] - motion(t + horizon)[:3, 3])), pr[1]))
    return np.array(errs), inns, p


def test_prediction_over_the_latency_beats_the_raw_frame_on_a_fast_move():
    m = HeadMotion(T0, Shift(1.0, 10.0, (1.0, 0.0, 0.0), 86.0 / 1.875))  # 10 mm at a peak of 86 mm/s
    E, inns, p = _feed(m, 2.0)
    lag = 86.0 * 0.005  # the raw frame is this far behind at the peak, before its noise
    moving = (E[:, 0] > 1.0) & (E[:, 0] < 1.0 + 10.0 / (86.0 / 1.875))
    assert E[moving, 1].max() < lag + 4 * SIGMA * math.sqrt(3)  # ahead of the motion
    assert np.sqrt(np.mean(E[:, 1] ** 2)) < 0.25  # and not noisier than a frame (0.25 mm RMS)
    assert all(i.trusted for i in inns[-300:]) and not any(i.alarm for i in inns)
    # the 1-sigma it reports is of the size of its errors when still
    still = E[:, 0] > 1.5
    assert 0.5 < np.sqrt(np.mean(E[still, 1] ** 2)) / np.mean(E[still, 2]) < 2.0


def test_a_jump_makes_the_prediction_untrusted_within_frames():
    m = HeadMotion(T0, Jump(1.0, 15.0, (0.0, 1.0, 0.0), 0.06))
    _, inns, p = _feed(m, 1.5)
    alarms = [i for i in inns if i.alarm]
    assert alarms and 1.0 < alarms[0].t < 1.035  # within a dozen frames at 335 Hz, 3-4 mm into the 15 mm
    assert not any(i.trusted for i in inns if alarms[0].t <= i.t < 1.06)  # from the alarm to the jump's end
    assert p.trusted  # and trusted again once the head is still


class _Sup:
    stopped = False
    stop_reason = None

    def __init__(self, trusted, sigma, off=0.0, moved=0.0, unseen_s=0.0):
        self.value = (trusted, sigma, off, moved, unseen_s)

    def head_prediction(self, t):
        return self.value


def test_the_gate_tightens_with_the_prediction_and_refuses_an_untrusted_one():
    target = make_pose(p=[0.0, 0.0, 50.0])
    tool = make_pose(p=[1.5, 0.0, 50.0])  # 1.5 mm off: inside the 2 mm tolerance
    assert PulseGate(_Sup(True, 0.1)).decide(tool, target, 1.0).allowed  # 2 - 2 x 0.1 mm
    held = PulseGate(_Sup(True, 0.3)).decide(tool, target, 1.0)  # 2 - 2 x 0.3 = 1.4 mm
    assert not held.allowed and "1.4 mm" in held.reason
    no = PulseGate(_Sup(False, 0.1)).decide(tool, target, 1.0)
    assert not no.allowed and "not predictable" in no.reason
    moved = PulseGate(_Sup(True, 0.1, 0.0, 0.4)).decide(tool, target, 1.0)  # 2 - 0.2 - 0.4 mm: the head went on
    assert not moved.allowed and "1.4 mm" in moved.reason
    # a frame 6 ms old: what a jump begun since could have moved the head unseen, 1/2 a t^2
    a = StimulationTolerance().head_accel_mm_s2
    blind = PulseGate(_Sup(True, 0.1, 0.0, 0.0, 0.006)).decide(tool, target, 1.0)
    assert not blind.allowed and f"{2.0 - 0.2 - 0.5 * a * 0.006**2:.3g} mm" in blind.reason
    assert PulseGate(_Sup(True, 0.1, 0.0, 0.0, 0.002)).decide(tool, target, 1.0).allowed  # 2 - 0.2 - 0.07 mm
    # a worn robot moves with the head: neither the head's motion nor the reserve counts
    assert PulseGate(_Sup(True, 0.1, 0.0, 0.4, 0.006), worn=True).decide(tool, target, 1.0).allowed
    off = PulseGate(_Sup(True, 0.1, 5.0)).decide(tool, target, 1.0)  # the newest frame 5 sigmas off
    assert not off.allowed and "5.0 sigmas" in off.reason
    assert PulseGate(_Sup(False, 0.1)).decide(tool, target).allowed  # without a time: as before
    # a transducer's roll about its beam does not count
    rolled = target @ make_pose(exp_so3([0.0, 0.0, 1.0]))
    assert not PulseGate().decide(rolled, target).allowed and PulseGate(free_roll=True).decide(rolled, target).allowed


def _zorn_target():
    robot = get_robot("zorn2012")
    poses, _ = X.sphere_targets(1)
    robot.choose_j3([np.linalg.inv(robot.head_from_robot) @ poses[0]], apply=True)
    return robot, poses[0]


@pytest.mark.slow
def test_a_worn_robot_follows_fast_heads_within_a_millimetre():
    robot = get_robot("kim2016")
    cfg = FollowConfig(head_motion="fast", peak_mm_s=86.0, duration_s=6.0)
    out = summarise_follow([follow_target(robot, X.kim_targets(robot)[0], cfg)], cfg)
    assert out["head_speed_mm_s"]["peak"] == pytest.approx(86.0, rel=0.02)
    assert out["tracking_error_mm"]["max_while_moving"] < 1.0
    assert out["latency_ms"]["mean"] <= 10.0
    p = out["pulses"]
    assert p["fired"] > 0.9 * p["requested"] and p["fired_true_position_max_mm"] <= 2.0


@pytest.mark.slow
def test_a_floor_robot_too_slow_for_the_head_names_its_speed_limit_and_the_gate_holds():
    robot, T = _zorn_target()
    cfg = FollowConfig(head_motion="fast", peak_mm_s=86.0, duration_s=6.0)
    out = summarise_follow([follow_target(robot, T, cfg)], cfg)
    assert out["limited_by"] == "speed limit"
    assert out["tracking_error_mm"]["max_while_moving"] > 2.0  # it cannot follow
    p = out["pulses"]
    assert p["held"].get("off target", 0) > 0
    # every pulse that fired was truly within the gate's tolerance of the target
    assert p["fired_true_position_max_mm"] is None or p["fired_true_position_max_mm"] <= cfg.tolerance.position_mm + 0.5


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 3])  # seeds whose pulses fell between the onset and the detection
def test_a_15mm_jump_stops_the_robot_at_the_frame_that_shows_it_and_no_pulse_fires_off_target(seed):
    robot, T = _zorn_target()
    # a pulse asked for every 5 ms, so that some fall between the onset and the detection
    cfg = FollowConfig(head_motion="sneeze", peak_mm_s=20.0, duration_s=11.0, pulse_hz=200.0)
    run = follow_target(robot, T, cfg, seed=seed)
    j = run.jump
    assert j["distance_mm"] == 15.0 and j["stop_reason"] == StopReason.HEAD_UNPREDICTABLE.value
    # the stop reached the joints when the detecting frame arrived: its latency after its sample
    assert j["stop_after_its_frame_sampled_s"] == pytest.approx(0.005, abs=0.0011)
    assert j["stop_after_start_s"] < 0.035 and j["head_moved_at_stop_sample_mm"] < 5.0
    # pulses held from the first frame that shows the jump (the gate's innovation test)...
    assert j["first_hold_after_start_s"] < j["stop_after_start_s"] and j["pulses_fired_after_it_showed"] == 0
    # ...and before it, judged on frames that cannot show it, within the tolerance all the same:
    # the reserve for a jump begun unseen (the head goes ~1 mm in the 5 ms latency). Without the
    # reserve these seeds fired pulses 2.05 and 1.65 mm off, and others up to 2.69 mm in the
    # free motion before the jump
    assert j["pulses_fired_before_it_showed"] > 0 or seed != 0
    fired = [p["true_position_mm"] for p in run.pulses if p["fired"]]
    assert fired and max(fired) <= cfg.tolerance.position_mm
    # and the joints held from there on
    i = int(np.searchsorted(run.t, run.stops[0]["t"]))
    assert all(run.stopped[i + 1:])


@pytest.mark.slow
def test_a_slow_tracker_fires_no_pulse_while_a_jump_could_be_unseen():
    """60 Hz / 20 ms: a frame is 20-37 ms old when a pulse is asked for, in which a sneeze can
    move the head more than the 2 mm tolerance: with prediction on, the gate holds them all."""
    robot, T = _zorn_target()
    cfg = FollowConfig(head_motion="sneeze", peak_mm_s=20.0, duration_s=11.0, pulse_hz=50.0, tracker_hz=60.0,
                       tracker_latency_ms=20.0, control_hz=50.0, event_driven=False)
    run = follow_target(robot, T, cfg)
    assert run.pulses and not any(p["fired"] for p in run.pulses)
    assert any("off target" in p["reason"] for p in run.pulses)


@pytest.mark.slow
@pytest.mark.parametrize("rate_hz, latency_s", [(60.0, 0.020), (335.0, 0.005)])
def test_fault_injection_catches_jumps_and_holds_pulses_at_either_tracker_rate(rate_hz, latency_s):
    from stimnav.robots.sim.fault_injection import run_faults

    runs = [run_faults(seed=s, duration_s=3.0, rate_hz=rate_hz, latency_s=latency_s, pulse_gate=PulseGate)
            for s in range(7, 13)]  # seven jumps of 11-25 mm among them
    assert sum(r.injected["head_jump"] for r in runs) >= 5
    assert all(r.ok for r in runs), [m for r in runs for m in r.missed + r.violations][:3]
    assert sum(r.pulse_windows for r in runs) >= 3  # jumps whose pulses were checked
    # the check can fail: a gate blind to the supervisor lets pulses through the jumps
    blind = [run_faults(seed=s, duration_s=3.0, rate_hz=rate_hz, latency_s=latency_s,
                        pulse_gate=lambda sup: PulseGate(None)) for s in (7, 9)]
    assert any("a pulse allowed" in m for r in blind for m in r.missed)
    # people's quick moves (86 mm/s) on top: followed, never stopped on; the jumps still are
    moving = [run_faults(seed=s, duration_s=3.0, rate_hz=rate_hz, latency_s=latency_s, pulse_gate=PulseGate,
                         people_moves_mm_s=86.0) for s in range(7, 13)]
    assert sum(r.injected["head_jump"] for r in moving) >= 2
    assert all(r.ok and not r.false_stops for r in moving), [m for r in moving for m in r.false_stops + r.missed][:3]


@pytest.mark.slow
def test_where_the_robot_can_follow_prediction_lowers_the_error_and_the_servos_bind():
    """zorn2012 made 20x faster with 20 Hz servos (what a faster floor robot would be): under
    `fast` at 50 mm/s, predicting over the latency beats the newest frame as it is."""
    import dataclasses

    from stimnav.robots.models.base import ServoGains

    out = {}
    for pred in (True, False):
        robot, T = _zorn_target()
        robot.joints = [dataclasses.replace(j, max_speed=20.0 * j.max_speed) for j in robot.joints]
        wn, n = 2.0 * math.pi * 20.0, robot.dof
        a_max = np.array([200.0 if j.kind == "revolute" else 20000.0 for j in robot.joints])
        gains = ServoGains(np.full(n, wn * wn), np.full(n, 2.0 * wn), a_max, 1.5 * robot.max_speed)
        robot.servo_gains = lambda gains=gains: gains
        cfg = FollowConfig(head_motion="fast", peak_mm_s=50.0, duration_s=6.0, predict=pred)
        out[pred] = summarise_follow([follow_target(robot, T, cfg)], cfg)
    on, off = out[True]["tracking_error_mm"], out[False]["tracking_error_mm"]
    assert on["rms"] < off["rms"] and on["max_while_moving"] < off["max_while_moving"]
    assert on["max_while_moving"] < 2.0 and out[True]["limited_by"] == "servo"
