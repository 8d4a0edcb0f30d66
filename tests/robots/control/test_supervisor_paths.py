"""The supervisor over random sessions and on the exact figures of its head checks.

(The supervisor once had a fast path for the usual command and a compiled head kernel;
these tests compared them with the general filter. There is one command path now: the
random sessions below check what every command must satisfy instead.)
"""

import dataclasses
import math
from collections import deque

import numpy as np
import pytest

from stimnav.robots.control import supervisor as S
from stimnav.robots.io.record import to_jsonable
from stimnav.robots.models.registry import get_robot
from stimnav.registration.frames import exp_so3, make_pose
from stimnav.robots.control.supervisor import SafetyLimits, StopReason, Supervisor, check_safe
from stimnav.robots.control.tracking import HEAD, TOOL, Measurement

ROBOT = get_robot("zorn2012")
LO, HI, VMAX = (np.asarray(a, float) for a in (ROBOT.lower, ROBOT.upper, ROBOT.max_speed))
N = LO.size


def commands_and_events(cls, calls, limits):
    events = []
    sup = cls(ROBOT, limits, required=(HEAD,), on_event=events.append)
    out = []
    for op, args in calls:
        if op == "command":
            c = sup.command(*args)
            out.append((c.t, c.q.tolist(), c.seq, c.state, c.hold, c.clamped, c.speed_limited))
        else:
            getattr(sup, op)(*args)
        out.append((sup.state, sup.stop_reason))
    return out, [(e.t, e.kind, e.state, e.reason, e.message, repr(e.data)) for e in events]


def random_session(seed, limits, n_cycles=400):
    """Control cycles as a session has them, mostly usual, with now and then a command over
    the speed or joint limits, a NaN, a bad encoder, a force or head fault, a stop, a
    reset. Each command starts from the last one issued (by the reference supervisor)."""
    rng = np.random.default_rng(seed)
    ref = Supervisor(ROBOT, limits, required=(HEAD,))
    q = LO + (HI - LO) * rng.uniform(0.2, 0.8, N)
    pose = make_pose(exp_so3([0.1, 0.2, -0.1]), [10.0, 20.0, 300.0])
    t = 0.0
    calls = []

    def call(op, *args):
        calls.append((op, args))
        return getattr(ref, op)(*args)

    for _ in range(n_cycles):
        t += 0.02 if rng.uniform() > 0.05 else float(rng.choice([0.0, 0.005, 0.3]))
        P = pose.copy()
        P[:3, 3] += rng.normal(0, 0.15, 3)
        u = rng.uniform()
        if u < 0.01:
            P[:3, 3] += rng.normal(0, 8, 3)  # a jump
        elif u < 0.02:
            P[:3, :3] = exp_so3(rng.normal(0, 0.06, 3)) @ P[:3, :3]
        call("observe", Measurement(t, HEAD, P, rng.uniform() > 0.01, t + 0.004))
        call("observe", Measurement(t, TOOL, P, True, t + 0.004))
        call("observe_force", t, 3.0 if rng.uniform() > 0.01 else float(rng.choice([7.5, math.nan])))
        step = VMAX * 0.02 * limits.speed_fraction * rng.uniform(-0.9, 0.9, N) * rng.choice([0.0, 1e-12, 1.0, 1.0])
        if rng.uniform() < 0.05:
            step *= 5  # over the speed limit
        qd = q + step
        if rng.uniform() < 0.04:
            qd[rng.integers(N)] = float(rng.choice([HI.max() + 1, LO.min() - 1]))
        if rng.uniform() < 0.01:
            qd[rng.integers(N)] = math.nan
        qm = qd + rng.normal(0, 1e-4, N)
        if rng.uniform() < 0.01:
            qm[rng.integers(N)] = HI.max() + 5
        form = rng.uniform()
        if form < 0.03:
            args = (t, qd.tolist(), qm.tolist())
        elif form < 0.05:
            args = (t, qd, None)
        else:
            args = (t, qd, qm)
        q = np.array(call("command", *args).q)
        if rng.uniform() < 0.01:
            call("operator_stop", t, "test")
        if ref.stopped and rng.uniform() < 0.3:
            call("reset", t, "tester")
    return calls


@pytest.mark.parametrize("seed", range(6))
def test_random_sessions_keep_every_command_within_the_limits(seed):
    limits = SafetyLimits(out_of_limits="reject" if seed % 3 == 2 else "clamp", speed_fraction=1.0 if seed % 2 else 0.5)
    calls = random_session(seed, limits)
    cmds, events = commands_and_events(Supervisor, calls, limits)
    assert (cmds, events) == commands_and_events(Supervisor, calls, limits)  # deterministic
    sup = Supervisor(ROBOT, limits, required=(HEAD,))
    vlim = VMAX * limits.speed_fraction
    issued, prev = [], None
    for op, args in calls:
        if op != "command":
            getattr(sup, op)(*args)
            if op == "reset":
                prev = None  # the robot restarts from where it held (its measured joints)
            continue
        c = sup.command(*args)
        issued.append(c)
        q = np.array(c.q)
        assert np.all(np.isfinite(q)) and np.all(q >= LO) and np.all(q <= HI)
        assert c.hold == (c.state is S.State.STOPPED)
        if prev is not None and not c.hold:
            dt = min(max(c.t - prev.t, 0.0), limits.max_command_interval_s)
            assert np.all(np.abs(q - prev.q) <= vlim * dt + 1e-9)
        prev = c
    # every kind of case came up
    kinds = {e[1] for e in events} | {e[3] for e in events}
    assert {"speed_limited", "stop", "reset", "state"} <= kinds
    assert StopReason.FORCE_LIMIT in kinds and StopReason.JOINT_FAULT in kinds
    assert any(c.speed_limited for c in issued) and any(c.hold for c in issued)
    assert sum(not c.hold for c in issued) > 100


def reference_window_speed(frames, window_s=0.25, noise_mm=1.5):
    """The head speed check in plain Python over a deque, frame by frame (its original form)."""
    w = deque()
    out = []
    half = 0.5 * window_s
    for t, x, y, z in frames:
        w.append((t, x, y, z))
        while len(w) > 2 and t - w[1][0] >= window_s:
            w.popleft()
        worst = 0.0
        for ts, px, py, pz in (w[0], *list(w)[::-1][:8]):
            span = t - ts
            if span <= 1e-6:
                continue
            d = math.dist((x, y, z), (px, py, pz))
            v = d / span if span >= half else (d - noise_mm) / span
            worst = max(worst, v)
        out.append((len(w), worst))
    return out


def test_head_speed_window_is_the_plain_python_reference():
    rng = np.random.default_rng(3)
    ts = np.cumsum(rng.choice([1 / 60, 1 / 60, 1 / 240, 0.3, 1e-7], 400))
    poses = [make_pose(exp_so3(rng.normal(0, 0.01, 3)), rng.normal(0, 0.3, 3) + [0, 0, 300]) for _ in ts]
    frames = [(t, *P[:3, 3].tolist()) for t, P in zip(ts, poses)]
    want = reference_window_speed(frames)
    # (every head check but the speed window off: these poses jump about at random)
    sup = Supervisor(ROBOT, SafetyLimits(head_jump_mm=1e3, head_jump_deg=90.0, max_head_speed_mm_s=1e9, prediction=None))
    for i, (t, P) in enumerate(zip(ts, poses)):
        sup.observe(Measurement(float(t), HEAD, P, True))
        assert sup._head_n == want[i][0]
        assert sup._head_speed(float(t)) == want[i][1]
    assert not sup.stopped


def test_head_limits_are_decided_on_the_exact_figures():
    # a jump of exactly the limit does not stop, the next float above it does; slow frames
    # (1 s apart) so that the speed check stays well under its limit
    for dx, stops in [(10.0, False), (math.nextafter(10.0, 11.0), True)]:
        sup = Supervisor(ROBOT)
        P0 = np.eye(4)
        P1 = np.eye(4)
        P1[0, 3] = dx
        sup.observe(Measurement(1.0, HEAD, P0, True))
        sup.observe(Measurement(2.0, HEAD, P1, True))
        assert sup.stopped is stops
        if stops:
            assert sup.stop_reason is StopReason.HEAD_JUMP and sup.events[-1].data["moved_mm"] == dx
    # a speed of exactly the limit does not stop (5 mm over 0.25 s: 20 mm/s), a hair more does
    for x1, stops in [(5.0, False), (math.nextafter(5.0, 6.0), True)]:
        sup = Supervisor(ROBOT)
        for t, x in [(0.0, 0.0), (0.25, x1)]:
            P = np.eye(4)
            P[0, 3] = x
            sup.observe(Measurement(t, HEAD, P, True))
        assert sup.stopped is stops
        if stops:
            assert sup.stop_reason is StopReason.HEAD_SPEED and sup.events[-1].data["speed_mm_s"] > 20.0


def test_head_pose_that_is_not_4x4():
    sup = Supervisor(ROBOT)
    sup.observe(Measurement(0.0, HEAD, np.eye(4)[:3].tolist(), True))  # 3x4 rows, as a list: fine
    sup.observe(Measurement(0.1, HEAD, np.eye(4)[:3].astype(np.float32), True))
    assert not sup.stopped and sup._head_n == 2
    with pytest.raises(ValueError, match="4x4"):
        sup.observe(Measurement(0.2, HEAD, np.eye(3), True))


def test_safe_command_is_sealed_and_its_q_stays_read_only():
    sup = Supervisor(ROBOT)
    q0 = 0.5 * (LO + HI)
    cmd = sup.command(0.0, q0, q0)
    assert cmd.q.dtype == np.float64 and cmd.q.tolist() == q0.tolist()
    assert check_safe(cmd) is cmd.q
    with pytest.raises(ValueError):
        cmd.q[0] = 1.0
    with pytest.raises(ValueError):
        cmd.q.flags.writeable = True
    with pytest.raises(dataclasses.FrozenInstanceError):
        cmd.q = np.zeros(N)
    with pytest.raises(TypeError):
        S.SafeCommand(0.0, q0, 1, S.State.MOVING, _token=object())
    fields = to_jsonable(cmd)
    assert list(fields) == ["t", "q", "seq", "state", "hold", "clamped", "speed_limited"]
    assert sup.command(0.02, q0, q0).q is not cmd.q  # a fresh array per command


def test_measurement_keeps_its_dataclass_behaviour():
    P = np.eye(4)
    m = Measurement(1.0, HEAD, P, True)
    assert m.received is None and m == Measurement(1.0, HEAD, P, True, None)
    assert m != Measurement(1.0, TOOL, P, True) and m.position_mm.tolist() == [0.0, 0.0, 0.0]
    assert Measurement(2.0, TOOL, None, False, received=2.5).received == 2.5
    with pytest.raises(dataclasses.FrozenInstanceError):
        m.valid = False
    assert dataclasses.replace(m, timestamp=3.0) == Measurement(3.0, HEAD, P, True)
    assert [f.name for f in dataclasses.fields(m)] == ["timestamp", "name", "pose", "valid", "received"]
    assert to_jsonable(m)["pose"] == P.tolist()
    assert repr(Measurement(1.0, HEAD, None, False)) == \
        "Measurement(timestamp=1.0, name='HeadMarker', pose=None, valid=False, received=None)"
