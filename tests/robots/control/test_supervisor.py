import math
from collections import Counter

import numpy as np
import pytest

from stimnav.robots.models.base import IKResult, IKStatus, Joint, Robot
from stimnav.robots.sim.head_motion import HeadMotion, Jump, SeatedDrift, Shift
from stimnav.registration.frames import exp_so3, make_pose
from stimnav.robots.control.supervisor import (
    Gate,
    SafeCommand,
    SafetyLimits,
    State,
    StopReason,
    Supervisor,
    check_safe,
)
from stimnav.robots.sim.tracker_sim import Dropout, SimulatedTracker, TrackerConfig
from stimnav.robots.control.tracking import HEAD, TOOL, Measurement


class Cartesian3(Robot):
    """A 3-joint Cartesian toy: the tool is at (x, y, z); z is slow like zorn2012's J4."""

    name = "toy"
    title = "Cartesian toy"
    task = "pose"
    tool = "coil"
    joints = [
        Joint("X", "prismatic", -100.0, 100.0, 20.0),
        Joint("Y", "prismatic", -100.0, 100.0, 20.0),
        Joint("Z", "prismatic", 0.0, 80.0, 6.0),
    ]

    @property
    def params(self):
        return {}

    def urdf(self):
        return "<robot name='toy'/>"

    def fk(self, q):
        return make_pose(None, np.asarray(q, float))

    def fk_links(self, q):
        return {"tool": self.fk(q)}

    def jacobian(self, q):
        return np.vstack([np.eye(3), np.zeros((3, 3))])

    def ik(self, robot_from_tool, near=None):
        q = robot_from_tool[:3, 3].copy()
        ok = self.within_limits(q)
        return IKResult(IKStatus.OK if ok else IKStatus.JOINT_LIMIT, q if ok else None)


ROBOT = Cartesian3()
Q0 = np.array([0.0, 0.0, 40.0])
HEAD0 = make_pose(exp_so3([0.1, 0.2, -0.1]), [10.0, 20.0, 1100.0])


def head(t, pose=HEAD0, valid=True):
    return Measurement(t, HEAD, pose if valid else None, valid)


def make(limits=None, **kw):
    sup = Supervisor(ROBOT, limits, **kw)
    sup.start(0.0, Q0)
    sup.observe(head(0.0))
    return sup


def stops(sup):
    return [e for e in sup.events if e.kind == "stop"]


def test_limits_come_from_the_robot_face():
    sup = Supervisor(ROBOT)
    assert sup.names == ["X", "Y", "Z"]
    assert np.allclose(sup.max_speed, [20.0, 20.0, 6.0])


def test_out_of_limit_commands_are_clamped_with_one_event_per_episode():
    sup = Supervisor(ROBOT)
    sup.start(0.0, [0.0, 0.0, 75.0])
    t = 0.0
    for k in range(1, 2001):
        t = k * 0.001
        sup.observe(head(t))
        cmd = sup.command(t, [0.0, 0.0, 200.0])
        assert ROBOT.within_limits(cmd.q)
    assert cmd.q[2] == pytest.approx(80.0)  # 5 mm at 6 mm/s: at the limit after 0.83 s
    assert cmd.clamped == ("Z",)
    assert len([e for e in sup.events if e.kind == "clamped"]) == 1


def test_reject_policy_stops_on_an_out_of_limit_command():
    sup = make(SafetyLimits(out_of_limits="reject"))
    sup.command(0.001, [1.0, 0.0, 40.0])
    cmd = sup.command(0.002, [150.0, 0.0, 40.0])
    assert sup.state is State.STOPPED and sup.stop_reason is StopReason.JOINT_LIMIT
    assert cmd.hold and np.allclose(cmd.q, sup.command(0.003, [0.0, 0.0, 40.0]).q)
    assert "X" in stops(sup)[0].message


def test_speed_is_limited_per_joint_keeping_the_direction():
    sup = make()
    target = np.array([30.0, 0.0, 52.0])
    qs = [Q0]
    dt = 0.001
    for k in range(1, 1001):
        t = k * dt
        sup.observe(head(t))
        qs.append(sup.command(t, target).q)
    qs = np.array(qs)
    v = np.abs(np.diff(qs, axis=0)) / dt
    assert np.all(v <= ROBOT.max_speed * (1 + 1e-9))
    # Z (6 mm/s) is the binding joint: 12 mm of Z takes 2 s, X moves in proportion
    assert v[:, 2].max() == pytest.approx(6.0)
    assert v[:, 0].max() == pytest.approx(6.0 * 30.0 / 12.0)
    step = qs[-1] - Q0
    assert np.allclose(np.cross(step, target - Q0), 0.0, atol=1e-9)  # straight in joint space
    assert qs[-1][2] == pytest.approx(40.0 + 6.0 * 1.0)


def test_a_late_command_cannot_catch_up_more_than_the_command_interval():
    sup = make()
    sup.observe(head(4.99))
    cmd = sup.command(5.0, [100.0, 0.0, 40.0])
    assert cmd.q[0] == pytest.approx(20.0 * 0.1)
    assert sup.command(5.0, [100.0, 0.0, 40.0]).q[0] == pytest.approx(2.0)  # dt = 0: no motion


def test_force_limit_and_sensor_fault():
    sup = make()
    sup.observe_force(0.01, 6.9)
    assert not sup.stopped
    sup.observe_force(0.02, 7.3)
    assert sup.stop_reason is StopReason.FORCE_LIMIT and "7.30 N" in stops(sup)[0].message
    sup2 = make()
    sup2.observe_force(0.01, math.nan)
    assert sup2.stop_reason is StopReason.FORCE_SENSOR


def test_single_frame_jump_and_rotation_stop():
    sup = make()
    sup.observe(head(1 / 60, make_pose(HEAD0[:3, :3], HEAD0[:3, 3] + [0.0, 11.0, 0.0])))
    assert sup.stop_reason is StopReason.HEAD_JUMP
    sup = make()
    sup.observe(head(1 / 60, make_pose(exp_so3([0.0, math.radians(6.0), 0.0]) @ HEAD0[:3, :3], HEAD0[:3, 3])))
    assert sup.stop_reason is StopReason.HEAD_JUMP and "6.0 deg" in stops(sup)[0].message


def feed(sup, motion, seconds, tracker=None, t0=0.0, q=Q0, dt=0.001, fire=None):
    """Run the loop at 1 kHz: tracker frames -> supervisor, hold command each cycle."""
    tracker = tracker or SimulatedTracker(seed=11)
    cmds = []
    for k in range(int(round(seconds / dt))):
        t = t0 + k * dt
        for m in tracker.step(t, lambda: {HEAD: motion(t)}):
            sup.observe(m)
        cmds.append(sup.command(t, q))
        if fire is not None:
            fire(t)
    return cmds


def test_no_false_stop_on_drift_and_slow_shift_with_tracker_noise():
    sup = Supervisor(ROBOT)
    sup.start(0.0, Q0)
    motion = HeadMotion(HEAD0, SeatedDrift(1), Shift(start_s=1.0, distance_mm=15.0, speed_mm_s=3.0))
    feed(sup, motion, 8.0)
    assert stops(sup) == []


def test_sudden_jump_stops_within_a_few_frames():
    sup = Supervisor(ROBOT)
    sup.start(0.0, Q0)
    motion = HeadMotion(HEAD0, Jump(start_s=1.0, distance_mm=12.0, duration_s=0.05))
    cmds = feed(sup, motion, 2.0)
    # one stop; further causes of the same jump are said once each, marked already_stopped
    (ev,) = [e for e in stops(sup) if not e.data.get("already_stopped")]
    assert ev.reason in (StopReason.HEAD_SPEED, StopReason.HEAD_JUMP, StopReason.HEAD_UNPREDICTABLE)
    # the frame that showed it was sampled during the jump and arrived 20 ms later
    assert 1.0 < ev.data["sampled_at"] <= 1.05 + 1e-9
    assert ev.t == pytest.approx(ev.data["sampled_at"] + 0.020, abs=0.0011)
    # the command of that very cycle already holds
    first_hold = next(c for c in cmds if c.hold)
    assert first_hold.t == pytest.approx(ev.t)


def test_tracker_loss_after_timeout_not_before():
    cfg = TrackerConfig(dropouts=(Dropout(1.0, 1.15, (HEAD,)), Dropout(2.0, 2.5, (HEAD,))))
    sup = Supervisor(ROBOT)
    sup.start(0.0, Q0)
    feed(sup, HeadMotion(HEAD0), 3.0, tracker=SimulatedTracker(cfg, seed=2))
    (ev,) = stops(sup)  # 150 ms gap tolerated, 500 ms not
    assert ev.reason is StopReason.TRACKER_LOSS
    # the last frame seen was sampled within one frame before the dropout; 200 ms after it
    assert 2.0 - 1 / 60 + 0.2 - 1e-9 <= ev.t <= 2.0 + 0.2 + 0.002
    assert "HeadMarker" in ev.message


def test_latency_spike_makes_the_tracker_stale():
    from stimnav.robots.sim.tracker_sim import LatencySpike

    cfg = TrackerConfig(latency_spikes=(LatencySpike(1.0, 1.5, 0.4),))
    sup = Supervisor(ROBOT)
    sup.start(0.0, Q0)
    feed(sup, HeadMotion(HEAD0), 2.0, tracker=SimulatedTracker(cfg, seed=3))
    assert [e.reason for e in stops(sup)] == [StopReason.TRACKER_LOSS]


def test_required_markers():
    sup = make()
    sup.require([HEAD, TOOL])
    sup.observe(Measurement(0.05, TOOL, HEAD0, True))
    sup.observe(head(0.1))
    sup.command(0.2, Q0)
    assert not sup.stopped
    sup.observe(head(0.3))
    sup.command(0.3, Q0)
    assert sup.stop_reason is StopReason.TRACKER_LOSS and "Tool" in stops(sup)[0].message


def test_operator_stop_holds_and_reset_is_explicit():
    sup = make()
    t = 0.0
    for k in range(1, 101):
        t = k * 0.001
        sup.observe(head(t))
        q_meas = sup.command(t, [10.0, 0.0, 40.0]).q
    sup.operator_stop(t, "subject asked")
    held = [sup.command(t + k * 0.001, [50.0, 0.0, 40.0], q_meas) for k in range(1, 50)]
    assert all(c.hold and np.array_equal(c.q, q_meas) for c in held)
    assert stops(sup)[0].reason is StopReason.OPERATOR and "subject asked" in stops(sup)[0].message
    with pytest.raises(ValueError, match="operator"):
        sup.reset(t, "")
    assert sup.stopped
    t = 0.2
    sup.observe(head(t))
    sup.reset(t, operator="alice")
    assert sup.state is State.IDLE
    assert [e.kind for e in sup.events][-1] == "reset" and sup.events[-1].data["operator"] == "alice"
    c = sup.command(t + 0.001, [50.0, 0.0, 40.0])
    assert not c.hold and c.q[0] == pytest.approx(q_meas[0] + 20.0 * 0.001)  # speed-limited from the hold


def test_stop_holds_where_the_joints_are():
    sup = make()
    sup.command(0.001, [0.02, 0.0, 40.0], Q0)
    lagging = np.array([0.005, 0.0, 40.0])  # the servo has not caught up
    sup.command(0.002, [0.04, 0.0, 40.0], lagging)
    sup.operator_stop(0.002)
    assert np.allclose(sup.command(0.003, [1.0, 0.0, 40.0]).q, lagging)


def test_invalid_command_and_joint_fault():
    sup = make()
    sup.command(0.001, [np.nan, 0.0, 40.0])
    assert sup.stop_reason is StopReason.INVALID_COMMAND
    sup = make()
    sup.command(0.001, Q0, [0.0, 0.0, 85.0])  # 5 mm past Z's limit: beyond the 1 % margin
    assert sup.stop_reason is StopReason.JOINT_FAULT
    with pytest.raises(ValueError, match="3 joints"):
        make().command(0.001, [0.0, 0.0])
    with pytest.raises(ValueError, match="start"):
        Supervisor(ROBOT).command(0.0, Q0)


def test_further_causes_while_stopped_are_recorded_once_each():
    sup = make()
    sup.operator_stop(0.01)
    for k in range(5):
        sup.observe_force(0.02 + k * 0.001, 9.0)
    assert [e.reason for e in stops(sup)] == [StopReason.OPERATOR, StopReason.FORCE_LIMIT]
    assert stops(sup)[1].data["already_stopped"]
    assert sup.stop_reason is StopReason.OPERATOR


def test_commands_cannot_bypass_the_supervisor():
    sup = make()
    cmd = sup.command(0.001, [1.0, 0.0, 40.0])
    assert np.array_equal(check_safe(cmd), cmd.q)
    with pytest.raises(TypeError):
        check_safe(np.array([1.0, 0.0, 40.0]))
    with pytest.raises(TypeError):
        SafeCommand(0.0, np.zeros(3), 1, State.MOVING)
    with pytest.raises(ValueError):
        cmd.q[0] = 99.0  # read-only
    received, events = [], []
    sup = Supervisor(ROBOT, sink=received.append, on_event=events.append)
    sup.start(0.0, Q0)
    sup.observe(head(0.0))
    for k in range(1, 11):
        sup.command(k * 0.001, [1.0, 0.0, 40.0])
    sup.operator_stop(0.02)
    assert len(received) == 10 and [c.seq for c in received] == list(range(1, 11))
    assert events == sup.events and events[-1].kind == "stop"


def test_states_idle_moving_holding():
    sup = make()
    assert sup.state is State.IDLE
    t = 0.0
    for k in range(1, 400):
        t = k * 0.001
        sup.observe(head(t))
        sup.command(t, [1.0, 0.0, 40.0])
    assert sup.state is State.HOLDING
    assert [e.message for e in sup.events if e.kind == "state"] == ["moving", "holding"]


def test_stimulation_gate():
    sup = make(SafetyLimits(on_target_dwell_s=0.05))
    sup.observe(head(0.1))
    assert not sup.may_stimulate(0.1, 1.5, 0.5).allowed
    g = sup.may_stimulate(0.11, 0.8, 1.0)
    assert not g.allowed and "0.05 s" in g.reason  # dwell not yet met
    assert sup.may_stimulate(0.2, 0.9, 1.9) == Gate(True, "")
    assert not sup.may_stimulate(0.21, 0.5, 2.5).allowed  # orientation out
    sup.observe(head(0.25))
    sup.target_error(0.25, 0.1, 0.1)
    sup.operator_stop(0.3)
    g = sup.may_stimulate(0.4, 0.1, 0.1)
    assert not g.allowed and "stopped" in g.reason
    sup2 = make()
    assert not sup2.may_stimulate(1.0, 0.1, 0.1).allowed  # tracker stale since t=0: stops
    assert sup2.stop_reason is StopReason.TRACKER_LOSS
    assert len([e for e in sup.events if e.kind == "stimulation"]) == 5


def test_bad_limits():
    with pytest.raises(ValueError, match="max_force_n"):
        SafetyLimits(max_force_n=0.0)
    with pytest.raises(ValueError, match="clamp"):
        SafetyLimits(out_of_limits="ignore")

    class Bad:
        lower = np.array([0.0, 1.0])
        upper = np.array([1.0, 0.5])
        max_speed = np.array([1.0, 1.0])

    with pytest.raises(ValueError, match="lower < upper"):
        Supervisor(Bad())


# --- fault injection -------------------------------------------------------------------
from stimnav.robots.sim.fault_injection import run_faults  # noqa: E402


@pytest.mark.slow
def test_fault_injection_50_seeded_runs():
    total = Counter()
    reasons = Counter()
    for seed in range(50):
        r = run_faults(ROBOT, seed, duration_s=2.0)
        assert r.violations == [], (seed, r.violations[:3])
        assert r.missed == [], (seed, r.missed[:3])
        assert r.unexplained == []
        total.update(r.injected)
        reasons.update(e.reason for e in r.stops)
    # the sample exercised every kind of fault and every stop reason it can cause
    assert min(total[k] for k in ("dropout", "latency_spike", "head_jump", "force_spike", "far_command", "nan_command")) > 5
    for reason in (StopReason.TRACKER_LOSS, StopReason.FORCE_LIMIT, StopReason.INVALID_COMMAND, StopReason.OPERATOR):
        assert reasons[reason] > 0
    assert reasons[StopReason.HEAD_SPEED] + reasons[StopReason.HEAD_JUMP] > 0


class TooFast(Supervisor):
    def __init__(self, robot, limits=None, **kw):
        super().__init__(robot, limits, **kw)
        self._vlim = [3.0 * v for v in self._vlim]


class ForceBlind(Supervisor):
    def observe_force(self, t, force_n):
        pass


class JumpBlind(Supervisor):
    def _observe_head(self, m, now):
        pass


def test_fault_injection_catches_broken_supervisors():
    assert any(run_faults(ROBOT, s, 2.0, supervisor=TooFast).violations for s in range(5))
    assert any("force" in x for s in range(10) for x in run_faults(ROBOT, s, 2.0, supervisor=ForceBlind).missed)
    assert any("head jump" in x for s in range(10) for x in run_faults(ROBOT, s, 2.0, supervisor=JumpBlind).missed)


def test_openigtlink_device_names_count_as_their_markers():
    sup = make()
    sup.observe(Measurement(0.1, "HeadMarkerToTracker", HEAD0, True))
    sup.command(0.25, Q0)
    assert not sup.stopped  # fresh: the device name is the head marker's
    sup.observe(Measurement(0.1 + 1 / 60, "HeadMarkerToTracker",
                            make_pose(HEAD0[:3, :3], HEAD0[:3, 3] + [12.0, 0.0, 0.0]), True))
    assert sup.stop_reason is StopReason.HEAD_JUMP


def test_no_false_head_stop_over_a_minute_of_noisy_frames():
    # 3600 frames of 0.25 mm RMS noise on a head shifting 15 mm at 5 mm/s on average
    # (peak 9.4 mm/s): never read as a jump or as speed above 20 mm/s
    trk = SimulatedTracker(TrackerConfig(latency_s=0.0), seed=21)
    motion = HeadMotion(HEAD0, Shift(start_s=20.0, distance_mm=15.0, speed_mm_s=5.0))
    sup = make()
    for k in range(3600):
        t = k / 60.0
        for m in trk.step(t, {HEAD: motion(t)}):
            sup.observe(m)
        if k % 600 == 0:
            sup.operator_stop(t)  # resets restart the speed window: no false alarm there either
            sup.reset(t, "bob")
    assert [e.reason for e in stops(sup)] == [StopReason.OPERATOR] * 6


def test_jump_right_after_a_reset_is_caught_within_two_frames():
    trk = SimulatedTracker(TrackerConfig(latency_s=0.0), seed=22)
    motion = HeadMotion(HEAD0, Jump(start_s=1.0, distance_mm=12.0, duration_s=0.05))
    sup = make()
    sup.operator_stop(0.0)
    for k in range(120):
        t = k / 60.0
        if k == 59:
            sup.reset(t, "bob")  # just before the jump: the speed window starts empty
        for m in trk.step(t, {HEAD: motion(t)}):
            sup.observe(m)
    ev = next(e for e in stops(sup) if e.t > 0.0 and not e.data.get("already_stopped"))
    assert ev.reason in (StopReason.HEAD_SPEED, StopReason.HEAD_UNPREDICTABLE)
    assert ev.data["sampled_at"] <= 1.0 + 2.5 / 60


def test_threads_share_the_supervisor():
    import threading

    sup = make()
    stop_feed = threading.Event()
    errors = []

    def feed_frames():  # the tracker client's thread
        k = 0
        try:
            while not stop_feed.is_set() and k < 200000:
                k += 1
                sup.observe(head(k * 1e-5))
        except Exception as e:  # pragma: no cover - the assertion below reports it
            errors.append(e)

    th = threading.Thread(target=feed_frames)
    th.start()
    try:
        for k in range(1, 3001):
            cmd = sup.command(k * 1e-5, [5.0, 0.0, 40.0])
            if k == 1500:
                sup.operator_stop(k * 1e-5, "from the UI thread")
            assert cmd.hold == (k > 1500)
    finally:
        stop_feed.set()
        th.join(timeout=10)
    assert not errors and sup.stop_reason is StopReason.OPERATOR
