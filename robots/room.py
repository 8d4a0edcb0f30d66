"""The simulated room: robot hardware, tracker, moving head, scalp contact, supervisor and
record, run on one clock at the servo's 1 kHz.

Frames: `image` (where targets live), `head` (the head marker; the tracker reports
tracker_from_head), `tracker`, `robot` (the base as the controller's calibration places it;
the true base differs by the hardware's base error). A floor robot (zorn2012) has a fixed
calibration `tracker_from_robot`; a worn robot (kim2016) is strapped to the head, its
calibration is `head_from_robot` and it moves with the head.

What the controller knows (`Context`): encoder joints, the filtered force, the tracker's
frames (noisy, late, sometimes missing), the nominal model, the calibration and the
registration `image_from_head` (exact, or perturbed by the caller). What only the room
knows: the true tool pose, the true head pose and the true registration; experiments read
errors from them (`true_image_from_tool`).

The loop advances the servos (a compiled 1 kHz loop) up to the next event (a control cycle, every
`control_period_s`, default 20 ms, 50 Hz; or a tracker frame to sample or deliver) so a session
runs far faster than real time. Every cycle: force sensor (raw) -> supervisor, (filtered) -> controller; encoders -> the
controller's generator, whose joint target goes through `Supervisor.command` to the joints
(the supervisor's sink is the hardware's `apply`). Tracker frames reach the supervisor and
the controller at their delivery time.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Callable, Generator, Literal, NamedTuple

import numpy as np
from numba import njit

from robots.hardware import DT, ContactModel, ForceSensor, SimulatedRobot, Skin
from robots.head_motion import HeadMotion
from robots.record import SessionRecord
from robots.rigid import invert, log_so3
from robots.supervisor import SafetyLimits, SafeCommand, Supervisor
from robots.tracker_sim import SimulatedTracker
from robots.tracking import HEAD, TOOL, Measurement

Task = Generator[np.ndarray | None, None, object]


class Frame(NamedTuple):
    """One tracker frame in which both the head and the tool marker were seen."""

    t: float
    tracker_from_head: np.ndarray
    tracker_from_tool: np.ndarray


def nearest_rotation(M: np.ndarray) -> np.ndarray:
    """A rotation next to a 3x3 matrix that is nearly one (a mean of nearby rotations):
    Gram-Schmidt on its columns, symmetric in x and y to first order (cheaper than the SVD's
    polar factor, and equal to it to second order in the spread)."""
    R = np.empty((3, 3))
    _nearest_rotation_into(np.ascontiguousarray(M, dtype=float), R)
    return R


@njit(cache=True)
def _nearest_rotation_into(M, R):
    """`nearest_rotation` of M written into R (both 3x3)."""
    na = math.sqrt(M[0, 0] ** 2 + M[1, 0] ** 2 + M[2, 0] ** 2)
    nb = math.sqrt(M[0, 1] ** 2 + M[1, 1] ** 2 + M[2, 1] ** 2)
    x0, x1, x2 = M[0, 0] / na, M[1, 0] / na, M[2, 0] / na
    y0, y1, y2 = M[0, 1] / nb, M[1, 1] / nb, M[2, 1] / nb
    k = 0.5 * (x0 * y0 + x1 * y1 + x2 * y2)  # split the non-orthogonality evenly
    x0, x1, x2, y0, y1, y2 = x0 - k * y0, x1 - k * y1, x2 - k * y2, y0 - k * x0, y1 - k * x1, y2 - k * x2
    nx = math.sqrt(x0 * x0 + x1 * x1 + x2 * x2)
    ny = math.sqrt(y0 * y0 + y1 * y1 + y2 * y2)
    x0, x1, x2, y0, y1, y2 = x0 / nx, x1 / nx, x2 / nx, y0 / ny, y1 / ny, y2 / ny
    R[0, 0], R[1, 0], R[2, 0] = x0, x1, x2
    R[0, 1], R[1, 1], R[2, 1] = y0, y1, y2
    R[0, 2], R[1, 2], R[2, 2] = x1 * y2 - x2 * y1, x2 * y0 - x0 * y2, x0 * y1 - x1 * y0


@njit(cache=True)
def _dot_z(n, T):
    """n . (the z axis of pose T)."""
    return n[0] * T[0, 2] + n[1] * T[1, 2] + n[2] * T[2, 2]


@njit(cache=True)
def _head_line_pose(ts, Ts, n, window_s, t):
    """The head filter: over the ring buffer's frames (times ts, poses Ts; n frames added so
    far, the newest at (n - 1) % len) sampled within `window_s` of the newest, a straight line
    fitted to the positions (least squares in time) evaluated at t, and the rotation nearest
    the mean rotation. Returns the 4x4 pose."""
    N = ts.shape[0]
    last = ts[(n - 1) % N]
    k = 1
    while k < min(n, N) and ts[(n - 1 - k) % N] >= last - window_s:
        k += 1
    tm = 0.0
    pm = np.zeros(3)
    Rm = np.zeros((3, 3))
    for i in range(k):
        j = (n - 1 - i) % N
        tm += ts[j]
        for a in range(3):
            pm[a] += Ts[j, a, 3]
            for b in range(3):
                Rm[a, b] += Ts[j, a, b]
    tm /= k
    pm /= k
    Rm /= k
    var = 0.0
    cov = np.zeros(3)
    for i in range(k):
        j = (n - 1 - i) % N
        d = ts[j] - tm
        var += d * d
        for a in range(3):
            cov[a] += d * (Ts[j, a, 3] - pm[a])
    out = np.zeros((4, 4))
    _nearest_rotation_into(Rm, out[:3, :3])
    slope = cov / var if k >= 4 and var > 1e-12 else np.zeros(3)
    for a in range(3):
        out[a, 3] = pm[a] + slope[a] * (t - tm)
    out[3, 3] = 1.0
    return out


def mean_pose(poses) -> np.ndarray:
    """Average of nearby poses: mean position, the rotation nearest the mean rotation matrix
    (the chordal mean; for tracker noise of tenths of a degree it equals the geodesic one)."""
    P = np.ascontiguousarray(poses, dtype=float)
    if P.ndim != 3 or P.shape[1:] != (4, 4) or len(P) == 0:
        raise ValueError("mean_pose needs a non-empty stack of 4x4 poses")
    return _mean_pose(P)


@njit(cache=True)
def _mean_pose(P):
    k = P.shape[0]
    M = np.zeros((3, 3))
    out = np.zeros((4, 4))
    for i in range(k):
        for a in range(3):
            out[a, 3] += P[i, a, 3]
            for b in range(3):
                M[a, b] += P[i, a, b]
    for a in range(3):
        out[a, 3] /= k
    _nearest_rotation_into(M / k, out[:3, :3])
    out[3, 3] = 1.0
    return out


_HBUF = 64  # head frames kept (1 s at 60 Hz: the filter's window is shorter)


class Context:
    """What a controller sees and uses. Joint values in internal units (rad, mm)."""

    def __init__(self, room: "Room") -> None:
        self.room = room
        self.robot = room.hw.nominal  # the nominal model: all the controller may use
        self.t = 0.0
        self.q = room.hw.q_measured()
        self.force_n = 0.0
        self.frames: deque[Frame] = deque(maxlen=600)
        self.heads: deque[tuple[float, np.ndarray]] = deque(maxlen=120)
        self._h_t = np.full(_HBUF, -np.inf)
        self._h_T = np.zeros((_HBUF, 4, 4))
        self._h_n = 0
        self.last_tool_t = -math.inf
        self.q_cmd = self.q.copy()  # the last command that reached the joints
        self.force_loop = None  # a controllers.ForceLoop when engaged (owns its joint)
        self.n_frames = 0

    @property
    def dt(self) -> float:
        return self.room.control_period_s

    @property
    def stopped(self) -> bool:
        return self.room.supervisor.stopped

    # --- frames --------------------------------------------------------------------
    def frames_since(self, t0: float) -> list[Frame]:
        return [f for f in self.frames if f.t >= t0]

    def add_head(self, t: float, pose: np.ndarray) -> None:
        self.heads.append((t, pose))
        i = self._h_n % _HBUF
        self._h_t[i] = t
        self._h_T[i] = pose
        self._h_n += 1

    def head_pose(self, window_s: float = 0.5) -> np.ndarray | None:
        """tracker_from_head now: a straight-line fit over the last `window_s` of head frames,
        evaluated at the current time (so neither the tracker's latency nor the window lags a
        steady motion), rotation averaged over the window."""
        if self._h_n == 0:
            return None
        return _head_line_pose(self._h_t, self._h_T, self._h_n, float(window_s), float(self.t))

    # --- the controller's estimates of where things are -----------------------------
    def robot_from_tracker(self, tracker_from_head: np.ndarray | None = None) -> np.ndarray:
        r = self.room
        if r.mount == "floor":
            return r._robot_from_tracker_cal
        if tracker_from_head is None:
            raise ValueError("a worn robot's base is found through the head marker: give tracker_from_head")
        return r._robot_from_head_cal @ invert(tracker_from_head)

    def robot_from_image(self, tracker_from_head: np.ndarray | None) -> np.ndarray:
        """Where the controller believes an image point is in the robot frame."""
        r = self.room
        if r.mount == "head":
            return r._robot_from_head_cal @ r._head_from_image_reg
        if tracker_from_head is None:
            raise ValueError("no head frame yet: the target cannot be placed")
        return r._robot_from_tracker_cal @ tracker_from_head @ r._head_from_image_reg

    def robot_from_target_fn(self, image_from_target: np.ndarray) -> Callable[[np.ndarray | None], np.ndarray]:
        """`robot_from_image(tracker_from_head) @ image_from_target` as a function of
        tracker_from_head, with the fixed products done once (for a per-cycle loop)."""
        r = self.room
        if r.mount == "head":
            C = r._robot_from_head_cal @ (r._head_from_image_reg @ image_from_target)
            return lambda tracker_from_head=None: C
        A, B = r._robot_from_tracker_cal, r._head_from_image_reg @ image_from_target

        def f(tracker_from_head):
            if tracker_from_head is None:
                raise ValueError("no head frame yet: the target cannot be placed")
            return A @ tracker_from_head @ B

        return f

    def measured_tools_and_targets(self, frames: list[Frame], image_from_target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """`measured_tool_and_target` of many frames at once: two (k, 4, 4) stacks."""
        r = self.room
        H = np.array([f.tracker_from_head for f in frames])
        tools = np.array([f.tracker_from_tool for f in frames])
        if r.mount == "floor":
            Rt = r._robot_from_tracker_cal
            return Rt @ tools, (Rt @ H) @ (r._head_from_image_reg @ image_from_target)
        # a worn robot: robot_from_tracker = robot_from_head @ head_from_tracker, per frame
        Hi = np.empty_like(H)
        Rt_ = np.transpose(H[:, :3, :3], (0, 2, 1))
        Hi[:, :3, :3] = Rt_
        Hi[:, :3, 3] = -np.einsum("kij,kj->ki", Rt_, H[:, :3, 3])
        Hi[:, 3] = (0.0, 0.0, 0.0, 1.0)
        Rt = r._robot_from_head_cal @ Hi
        return Rt @ tools, np.broadcast_to(r._robot_from_head_cal @ r._head_from_image_reg @ image_from_target,
                                            tools.shape).copy()

    def measured_tool_and_target(self, frame: Frame, image_from_target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(robot_from_tool, robot_from_target) from one frame, both through the same
        calibration and head sample (so latency and calibration cancel in their difference)."""
        Rt = self.robot_from_tracker(frame.tracker_from_head)
        tool = Rt @ frame.tracker_from_tool
        target = self.robot_from_image(frame.tracker_from_head) @ image_from_target
        return tool, target


class Room:
    def __init__(
        self,
        hw: SimulatedRobot,
        head: HeadMotion,
        *,
        mount: Literal["floor", "head"] = "floor",
        tracker_from_robot: np.ndarray | None = None,
        head_from_robot: np.ndarray | None = None,
        image_from_head: np.ndarray | None = None,
        image_from_head_registered: np.ndarray | None = None,
        tracker: SimulatedTracker | None = None,
        limits: SafetyLimits | None = None,
        skin: Skin | None = None,
        contact: ContactModel | None = None,
        sensor: ForceSensor | None = None,
        record: SessionRecord | None = None,
        record_every_cycle: bool = True,
        control_period_s: float = 0.02,
        seed: int = 0,
    ) -> None:
        if mount not in ("floor", "head"):
            raise ValueError(f"mount = {mount!r}: use 'floor' (fixed robot) or 'head' (worn robot)")
        if mount == "floor" and tracker_from_robot is None:
            raise ValueError("a floor robot needs its calibration tracker_from_robot")
        if mount == "head" and head_from_robot is None:
            raise ValueError("a worn robot needs its calibration head_from_robot")
        n = round(control_period_s / DT)
        if n < 1 or abs(n * DT - control_period_s) > 1e-9:
            raise ValueError(f"control_period_s must be a whole number of 1 ms servo ticks (got {control_period_s})")
        self.hw = hw
        self.head = head
        self.mount = mount
        self.control_period_s = float(control_period_s)
        self._ctrl_ticks = n
        self.image_from_head = np.eye(4) if image_from_head is None else np.asarray(image_from_head, float)
        reg = self.image_from_head if image_from_head_registered is None else np.asarray(image_from_head_registered, float)
        self._head_from_image_reg = invert(reg)
        self._head_from_image = invert(self.image_from_head)
        if mount == "floor":
            self.tracker_from_robot = np.asarray(tracker_from_robot, float)
            self._robot_from_tracker_cal = invert(self.tracker_from_robot)
            self._tracker_from_true_base = self.tracker_from_robot @ hw.base_error
        else:
            self.head_from_robot = np.asarray(head_from_robot, float)
            self._robot_from_head_cal = invert(self.head_from_robot)
        self.tracker = tracker if tracker is not None else SimulatedTracker(seed=seed)
        self.skin = skin
        self.contact_enabled = skin is not None
        self.contact = contact if contact is not None else ContactModel()
        self.sensor = sensor if sensor is not None else ForceSensor(seed=seed + 7)
        self.record = record
        self.record_every_cycle = record_every_cycle
        self.supervisor = Supervisor(hw.nominal, limits, sink=self._to_joints,
                                     on_event=record.supervisor_event if record is not None else None)
        self.ctx = Context(self)
        self.force_true_n = 0.0
        self.depth_mm = -math.inf
        self._depth_prev: float | None = None
        self.commands: list[SafeCommand] = []
        self.keep_commands = False
        self.observers: list[Callable[["Room"], None]] = []  # called every control cycle
        self.cycles = 0
        self.frames_delivered = 0
        self._next_ctrl_tick = hw.tick
        self._head_tick = -1
        self._head = np.eye(4)
        # (motion key, last tick, {tick: row}, tracker_from_head rows, image_from_true_base rows)
        self._head_block: tuple | None = None
        self._image_from_true_base: np.ndarray | None = None
        self._tracker_tick = 0
        self._now_tick = hw.tick
        self.supervisor.start(hw.t, hw.q_measured())

    # --- truth ----------------------------------------------------------------------
    @property
    def t(self) -> float:
        return self.hw.t

    def true_tracker_from_head(self) -> np.ndarray:
        tick = self.hw.tick
        if self._head_tick != tick:
            self._head, self._image_from_true_base = self._head_at(tick)
            self._head_tick = tick
        return self._head

    _HEAD_AHEAD = 2000  # ticks of head poses prepared at once (2 s)

    def _head_at(self, tick: int) -> np.ndarray:
        """The true head pose at a servo tick. The ticks the loop will ask for next (control
        cycles, tracker samples) are evaluated together in one vectorised call; a tick not
        foreseen is evaluated alone. The prepared poses are dropped when the motion changes
        (another HeadMotion, or a component added or removed; call `invalidate_head` after
        changing a component in place)."""
        head = self.head
        key = (head, tuple(head.components))
        blk = self._head_block
        if blk is None or blk[0] != key or tick > blk[1]:
            if not hasattr(head, "tracker_from_head_many"):
                return head.tracker_from_head(tick * DT), None
            end = tick + self._HEAD_AHEAD
            c = self._next_ctrl_tick
            if c < tick:
                c += -((c - tick) // self._ctrl_ticks) * self._ctrl_ticks  # first control tick >= tick
            parts = [np.array([tick]), np.arange(c, end + 1, self._ctrl_ticks)]
            times = getattr(self.tracker, "sample_times", None)
            if times is not None:
                ts = np.asarray(times(end * DT), dtype=float)
                parts.append(np.maximum(np.ceil(ts / DT - 1e-6).astype(np.int64), tick))
            ticks = np.unique(np.concatenate(parts))
            ticks = ticks[(ticks >= tick) & (ticks <= end)]
            poses = head.tracker_from_head_many(ticks * DT)
            # with them, image_from_head @ head_from_tracker @ tracker_from_(true) base, the
            # fixed part of true_image_from_tool at that tick
            inv = np.empty_like(poses)
            Rt = np.transpose(poses[:, :3, :3], (0, 2, 1))
            inv[:, :3, :3] = Rt
            inv[:, :3, 3] = -(Rt @ poses[:, :3, 3, None])[:, :, 0]
            inv[:, 3] = (0.0, 0.0, 0.0, 1.0)
            base = self.tracker_from_robot if self.mount == "floor" else poses @ self.head_from_robot
            ib = self.image_from_head @ inv @ base @ self.hw.base_error  # to the true model's base
            blk = self._head_block = (key, end, dict(zip(ticks.tolist(), range(len(ticks)))), poses, ib)
        i = blk[2].get(tick)
        return (blk[3][i], blk[4][i]) if i is not None else (head.tracker_from_head(tick * DT), None)

    def true_tracker_from_tool(self) -> np.ndarray:
        if self.mount == "floor":
            return self._tracker_from_true_base @ self.hw.true_base_from_tool()
        return self.true_tracker_from_head() @ self.head_from_robot @ self.hw.robot_from_tool()

    def true_image_from_tool(self) -> np.ndarray:
        """The tool in the image frame through the TRUE head pose and registration."""
        th = self.true_tracker_from_head()
        if self._image_from_true_base is not None:
            return self._image_from_true_base @ self.hw.true_base_from_tool()
        return self.image_from_head @ invert(th) @ self.true_tracker_from_tool()

    def invalidate_head(self) -> None:
        """Call after changing `head` (its motion) so the cached true pose is recomputed."""
        self._head_tick = -1
        self._head_block = None

    def _truth(self) -> dict[str, np.ndarray]:
        self.hw.advance(self._now_tick - self.hw.tick)  # the servos, only when a frame is sampled
        th = self.true_tracker_from_head()
        if self.mount == "floor":
            tt = self._tracker_from_true_base @ self.hw.true_base_from_tool()
        else:
            tt = th @ self.head_from_robot @ self.hw.robot_from_tool()
        return {HEAD: th, TOOL: tt}

    def _contact(self) -> float:
        if not self.contact_enabled or self.skin is None:
            self.depth_mm = -math.inf
            self._depth_prev = None
            return 0.0
        T = self.true_image_from_tool()
        d, n = self.skin.depth(T[:3, 3])
        rate = 0.0 if self._depth_prev is None else (d - self._depth_prev) / self.control_period_s
        self._depth_prev = d
        self.depth_mm = d
        f = self.contact.force(d, rate)
        # the sensor reads the force along the tool axis (z into the head, n outward)
        return f * max(0.0, -_dot_z(np.asarray(n, dtype=float), T)) if f else 0.0

    # --- the joints' only input -----------------------------------------------------
    def _to_joints(self, cmd: SafeCommand) -> None:
        self.hw.apply(cmd)
        self.ctx.q_cmd = cmd.q  # read-only: controllers copy before changing it
        if self.keep_commands:
            self.commands.append(cmd)
        if self.record is not None:
            self.record.command(cmd)

    # --- the loop -------------------------------------------------------------------
    def _on_frames(self, frames: list[Measurement]) -> None:
        ctx, sup, rec = self.ctx, self.supervisor, self.record
        self.frames_delivered += len(frames)
        # a frame's markers arrive together, stamped with its sample time
        by_t: dict[float, dict[str, Measurement]] = {}
        for m in frames:
            sup.observe(m)
            if rec is not None:
                rec.measurement(m)
            if m.valid:
                by_t.setdefault(m.timestamp, {})[m.name] = m
        for ts, ms in by_t.items():
            h = ms.get(HEAD)
            if h is None:
                continue
            ctx.add_head(ts, h.pose)
            tool = ms.get(TOOL)
            if tool is not None:
                ctx.frames.append(Frame(ts, h.pose, tool.pose))
                ctx.last_tool_t = ts
                ctx.n_frames += 1

    def run(self, task: Task | None, duration_s: float | None = None,
            until: Callable[[], bool] | None = None) -> object:
        """Run `task` (a generator yielding joint targets, or None to hold) until it ends,
        `duration_s` passes or `until()` holds; returns the task's return value."""
        if duration_s is None and task is None:
            raise ValueError("run needs a task or a duration")
        hw, sup, ctx = self.hw, self.supervisor, self.ctx
        tracker, truth, sensor, observers = self.tracker, self._truth, self.sensor, self.observers
        end_tick = math.inf if duration_s is None else hw.tick + round(duration_s / DT)
        result = None
        while True:
            te = tracker.next_event_s()
            # (at most one tracker step per tick: a frame due a hair after a tick waits for the next)
            tr_tick = max(self._tracker_tick, hw.tick if te is None else math.ceil(te / DT - 1e-6))
            ctrl_tick = self._next_ctrl_tick
            tick = ctrl_tick if ctrl_tick < tr_tick else tr_tick
            if tick >= end_tick:
                hw.advance(end_tick - hw.tick)
                break
            t = tick * DT
            self._now_tick = tick
            if tick >= tr_tick:
                self._tracker_tick = tick + 1
                frames = tracker.step(t, truth)
                if frames:
                    was = sup.stopped
                    self._on_frames(frames)
                    if sup.stopped and not was:
                        # a stop raised by a frame reaches the joints in this servo tick,
                        # not at the next control cycle
                        hw.advance(tick - hw.tick)
                        sup.command(t, ctx.q_cmd, hw.q_measured())
            if tick < ctrl_tick:
                continue
            hw.advance(tick - hw.tick)
            self._next_ctrl_tick = ctrl_tick + self._ctrl_ticks
            self.cycles += 1
            ftrue = self._contact()
            self.force_true_n = ftrue
            f = sensor.read(t, ftrue)
            # the hard limit acts on the unfiltered reading: the 1 Hz filter that smooths the
            # force loop would hide a short spike for a few hundred ms
            sup.observe_force(t, sensor.raw)
            ctx.t = t
            ctx.q = hw.q_measured()
            ctx.force_n = f
            q_des = None
            if task is not None:
                try:
                    q_des = next(task)
                except StopIteration as stop:
                    result = stop.value
                    task = None
            q_des = ctx.q_cmd.copy() if q_des is None else np.array(q_des, float)
            if ctx.force_loop is not None:
                i = ctx.force_loop.axis
                q_des[i] = ctx.force_loop.update(ctx, q_des[i])
            sup.command(t, q_des, ctx.q)
            if self.record is not None and self.record_every_cycle:
                E = self.true_image_from_tool()  # ground truth, for replaying the errors
                self.record.append("state", t, q_measured=ctx.q, force_n=f, force_true_n=ftrue,
                                   tool_true_position_mm=E[:3, 3], tool_true_rotvec_rad=log_so3(E[:3, :3]),
                                   stopped=sup.stopped)
            for obs in observers:
                obs(self)
            if task is None and duration_s is None:
                break
            if until is not None and until():
                break
        return result
