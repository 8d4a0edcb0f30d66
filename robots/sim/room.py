"""The simulated room: robot hardware, tracker, moving head, scalp contact, supervisor and
record, run on one clock at the servo's 1 kHz.

Frames: `image` (where targets live), `head` (the head marker; the tracker reports
tracker_from_head), `tracker`, `robot` (the base as the controller's calibration places it;
the true base differs by the hardware's base error). A floor robot (zorn2012) has a fixed
calibration `tracker_from_robot`; a worn robot (kim2016) is strapped to the head, its
calibration is `head_from_robot` and it moves with the head.

What the controller knows (a `robots.control.context.TrackedContext` the room feeds, the
control layer's `ControlContext`): encoder joints, the filtered force, the tracker's
frames (noisy, late, sometimes missing), the nominal model, the calibration and the
registration `image_from_head` (exact, or perturbed by the caller). What only the room
knows: the true tool pose, the true head pose and the true registration; experiments read
errors from them (`true_image_from_tool`).

The loop advances the servos (a compiled 1 kHz loop) up to the next event (a control cycle, every
`control_period_s`, default 20 ms, 50 Hz; or a tracker frame to sample or deliver) so a session
runs far faster than real time. `event_driven`: a control cycle also runs in the servo tick a
head frame arrives (a command computed when the frame arrives, not on the next tick), never
sooner after the last cycle than the robot's interface allows (`min_command_interval_s`,
default one control period); the controller's `dt` is then the time since its last cycle.
`latency_log` (a list, or None) collects per command that followed a new head frame: (command
time, the frame's sample time, its arrival time, the wall-clock seconds the frames' handling
(supervisor, head filters), the controller step and the supervisor's command took). Every cycle: force sensor (raw) -> supervisor, (filtered) -> controller; encoders -> the
controller's generator, whose joint target goes through `Supervisor.command` to the joints
(the supervisor's sink is the hardware's `apply`). Tracker frames reach the supervisor and
the controller at their delivery time.
"""

from __future__ import annotations

import math
from time import perf_counter
from typing import Callable, Generator, Literal

import numpy as np
from numba import njit

from stimnav.robots.control.context import Frame, TrackedContext
from stimnav.robots.sim.hardware import DT, ContactModel, ForceSensor, SimulatedRobot, Skin
from stimnav.robots.sim.head_motion import HeadMotion
from stimnav.robots.io.record import SessionRecord
from stimnav.registration.frames import invert
from stimnav.robots.rigid import log_so3
from stimnav.robots.control.supervisor import SafetyLimits, SafeCommand, Supervisor
from stimnav.robots.sim.tracker_sim import SimulatedTracker
from stimnav.robots.control.tracking import HEAD, TOOL, Measurement

Task = Generator[np.ndarray | None, None, object]


@njit(cache=True)
def _dot_z(n, T):
    """n . (the z axis of pose T)."""
    return n[0] * T[0, 2] + n[1] * T[1, 2] + n[2] * T[2, 2]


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
        event_driven: bool = False,
        min_command_interval_s: float | None = None,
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
        gap = control_period_s if min_command_interval_s is None else min_command_interval_s
        m = round(gap / DT)
        if m < 1 or abs(m * DT - gap) > 1e-9:
            raise ValueError(f"min_command_interval_s must be a whole number of 1 ms servo ticks (got {gap})")
        self.event_driven = bool(event_driven)
        self._min_ticks = m
        self._last_cycle_tick: int | None = None
        self.latency_log: list | None = None
        self._newest_received: float | None = None
        self._new_head = False
        self._frame_cost = 0.0  # wall seconds handling frames since the last logged command
        self.hw = hw
        self.head = head
        self.mount = mount
        self.control_period_s = float(control_period_s)
        self._ctrl_ticks = n
        self.image_from_head = np.eye(4) if image_from_head is None else np.asarray(image_from_head, float)
        reg = self.image_from_head if image_from_head_registered is None else np.asarray(image_from_head_registered, float)
        self._head_from_image = invert(self.image_from_head)
        if mount == "floor":
            self.tracker_from_robot = np.asarray(tracker_from_robot, float)
            self._tracker_from_true_base = self.tracker_from_robot @ hw.base_error
        else:
            self.head_from_robot = np.asarray(head_from_robot, float)
        self.tracker = tracker if tracker is not None else SimulatedTracker(seed=seed)
        self.skin = skin
        self.contact_enabled = skin is not None
        self.contact = contact if contact is not None else ContactModel()
        self.sensor = sensor if sensor is not None else ForceSensor(seed=seed + 7)
        self.record = record
        self.record_every_cycle = record_every_cycle
        self.supervisor = Supervisor(hw.nominal, limits, sink=self._to_joints,
                                     on_event=record.supervisor_event if record is not None else None)
        cal = self.tracker_from_robot if mount == "floor" else self.head_from_robot
        self.ctx = TrackedContext(hw.nominal, self.supervisor, self.control_period_s, mount, cal, reg,
                                  hw.q_measured())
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
                if self.event_driven:  # the cycles at the frames' arrivals (without jitter)
                    lat = getattr(getattr(self.tracker, "config", None), "latency_s", 0.0)
                    parts.append(np.maximum(np.ceil((ts + lat) / DT - 1e-6).astype(np.int64), tick))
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

    def true_image_from_tool_at(self, q: np.ndarray) -> np.ndarray:
        """Where the true tool would be now with the motors at q (e.g. the last command:
        what ideal servos would give), through the true head pose and registration; the
        joints' zero offsets included, backlash not."""
        F = self.hw.true.fk(np.asarray(q, float) + self.hw.offsets)
        th = self.true_tracker_from_head()
        if self.mount == "floor":
            return self.image_from_head @ invert(th) @ self._tracker_from_true_base @ F
        return self.image_from_head @ self.head_from_robot @ self.hw.base_error @ F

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
        rate = 0.0 if self._depth_prev is None else (d - self._depth_prev) / self.ctx.dt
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
            self._new_head = True
            self._newest_received = h.received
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
                    if self.latency_log is not None:  # the frame's handling is part of its way to a command
                        f0 = perf_counter()
                        self._on_frames(frames)
                        self._frame_cost += perf_counter() - f0
                    else:
                        self._on_frames(frames)
                    if sup.stopped and not was:
                        # a stop raised by a frame reaches the joints in this servo tick,
                        # not at the next control cycle
                        hw.advance(tick - hw.tick)
                        sup.command(t, ctx.q_cmd, hw.q_measured())
                    if self._new_head and self.event_driven:
                        last = self._last_cycle_tick
                        due = tick if last is None else max(tick, last + self._min_ticks)
                        if due < ctrl_tick:
                            self._next_ctrl_tick = ctrl_tick = due
            if tick < ctrl_tick:
                continue
            hw.advance(tick - hw.tick)
            self._next_ctrl_tick = tick + self._ctrl_ticks
            last = self._last_cycle_tick
            ctx.dt = self.control_period_s if last is None else (tick - last) * DT
            self._last_cycle_tick = tick
            self.cycles += 1
            log = self.latency_log if self._new_head else None
            self._new_head = False
            if log is not None:
                c0 = perf_counter()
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
            if log is not None and ctx.heads:
                log.append((t, ctx.heads[-1][0], self._newest_received, perf_counter() - c0 + self._frame_cost))
                self._frame_cost = 0.0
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
