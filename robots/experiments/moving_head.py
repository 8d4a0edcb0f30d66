"""Following a moving head (issue 25): the tool brought to a target under a still head, then
held on it with the compensation (`controllers.track`) while the head moves as people move
(`head_motion.scenario_motion`: still, free, fast, sneeze; or a recorded file), with pulses
asked for at a steady rate through the pulse gate.

Measured, against the simulator's truth:
- latency: for each command that followed a new head frame, from the frame's sample time
  to the command, split into the tracker (sample to arrival: its latency, jitter and the
  1 ms servo-tick granularity of the simulation), the wait (arrival to the control cycle
  that used it) and the compute (the wall-clock time of the controller step and the
  supervisor, the one part measured on this machine);
- the head's speed at the target point (true poses, per control cycle);
- the tracking error: the tangential error of the point 25 mm below the coil (pose robots,
  Zorn 2012's measure) or the focus position error (focus-beam robots), over the cycles the
  robot was not stopped, and its max over the cycles the head moved faster than
  `moving_mm_s`;
- which limit bound (`limited_by`), over the cycles the head moved: "servo" when the
  servos' lag (the true tool against where the commanded joints would put it) is larger in
  RMS than the loop's own error (the commanded joints' tool against the target); else
  "speed limit" when the supervisor slowed more than 5 % of those commands to the joint
  speed limits (the commands then fall behind the target); else "loop" (latency,
  prediction, the tracker's noise through the correction);
- the pulses: asked for every 1 / `pulse_hz` s, decided by the gate on the navigator's view
  (the newest frame's tool against the target, the head prediction at the pulse's time);
  each fired pulse's true error is kept, so a pulse fired off target would show.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from stimnav.registration.frames import invert
from stimnav.robots.control import controllers as C
from stimnav.robots.control.supervisor import SafetyLimits
from stimnav.robots.io.record import SessionRecord
from stimnav.robots.experiments.papers import IMAGE_FROM_HEAD, Scene, _reach_target, pose_errors
from stimnav.robots.models.base import Robot
from stimnav.robots.sim.head_motion import SCENARIOS, Delayed, HeadMotion, Jump, standard_motion
from stimnav.robots.sim.tracker_sim import TrackerConfig
from stimnav.robots.stimulation.gate import PulseGate, StimulationTolerance

MOVING_MM_S = 5.0


def follow_limits() -> SafetyLimits:
    """The supervisor's limits for a loop that follows moving heads: the head-speed stop
    above the speeds people reach in a session (Richter et al.: peaks up to 86 mm/s), so
    that what stops the robot is a motion the prediction cannot follow (a jump, a sneeze)."""
    return SafetyLimits(max_head_speed_mm_s=150.0)


@dataclass
class FollowConfig:
    head_motion: str = "fast"  # a scenario (still, free, fast, sneeze) or file:PATH
    peak_mm_s: float | None = None  # the scenario's peak speed (None: its own)
    duration_s: float = 20.0
    tracker_hz: float = 335.0
    tracker_latency_ms: float = 5.0
    tracker_jitter_ms: float = 0.0
    tracker_drop: float = 0.0  # fraction of frames lost
    control_hz: float = 500.0
    predict: bool = True
    event_driven: bool = True
    closed: bool = True  # the tracker's correction of the tool (closed loop); False: open loop
    pulse_hz: float = 5.0
    servo_lead: bool = False  # predict ahead by the servos' lag too
    tolerance: StimulationTolerance = field(default_factory=StimulationTolerance)

    def __post_init__(self) -> None:
        if not (self.head_motion in SCENARIOS or self.head_motion.startswith("file:")):
            raise ValueError(f"head motion {self.head_motion!r} is not a follow scenario: use one of "
                             f"{', '.join(SCENARIOS)} or file:PATH")
        if not (math.isfinite(self.duration_s) and self.duration_s > 0):
            raise ValueError(f"follow duration {self.duration_s!r} s must be positive")
        if not (0 < self.pulse_hz <= 1000):
            raise ValueError(f"pulse rate {self.pulse_hz!r} Hz must be in (0, 1000]")

    def tracker(self) -> TrackerConfig:
        return TrackerConfig(rate_hz=self.tracker_hz, latency_s=self.tracker_latency_ms * 1e-3,
                             jitter_s=self.tracker_jitter_ms * 1e-3, drop_fraction=self.tracker_drop)


@dataclass
class FollowRun:
    """One target followed: per-cycle samples and the events, for `summarise_follow`."""

    robot: str
    t: list[float] = field(default_factory=list)
    error_mm: list[float] = field(default_factory=list)
    speed_mm_s: list[float] = field(default_factory=list)
    stopped: list[bool] = field(default_factory=list)
    servo_mm: list[float] = field(default_factory=list)
    loop_mm: list[float] = field(default_factory=list)
    speed_limited: list[bool] = field(default_factory=list)
    latency: list[tuple] = field(default_factory=list)  # (t_cmd, t_sample, t_received, compute_s)
    pulses: list[dict] = field(default_factory=list)
    stops: list[dict] = field(default_factory=list)
    jump: dict | None = None
    reach_ok: bool = True
    message: str = ""
    reached: dict = field(default_factory=dict)  # the true errors when the following began


def _track_error(robot: Robot, T: np.ndarray, target: np.ndarray) -> float:
    e = pose_errors(robot, T, target)
    return e["tangential_error_mm"] if "tangential_error_mm" in e else e["position_error_mm"]


def follow_target(robot: Robot, target: np.ndarray, cfg: FollowConfig, seed: int = 0,
                  record: SessionRecord | None = None) -> FollowRun:
    """Reach `target` (image_from_tool) under a still head, then follow the head for
    `cfg.duration_s` while it moves (see the module docstring). Without contact: the
    approach joint of a contact robot is position-controlled like the others."""
    if cfg.control_hz > robot.command_rate_hz:
        raise ValueError(f"{robot.name} takes joint commands at up to {robot.command_rate_hz:g} Hz: "
                         f"use a control rate of at most that (got {cfg.control_hz:g} Hz)")
    period = 1.0 / cfg.control_hz
    scene = Scene(robot, [target], None, seed=seed, tracker=cfg.tracker(), limits=follow_limits(), record=record,
                  control_period_s=round(period * 1000) * 1e-3, event_driven=cfg.event_driven)
    room = scene.room()
    run = FollowRun(robot.name)
    ok, msg = room.run(_reach_target(room, "closed-loop" if cfg.closed else "open-loop", target, None,
                                     C.MoveConfig(), None, None))
    run.reach_ok, run.message = bool(ok), msg
    run.reached = pose_errors(robot, room.true_image_from_tool(), target)
    # the head moves from now on (forward: the head's +y toward the nose, up: its +z)
    tfh0 = room.true_tracker_from_head()
    R = tfh0[:3, :3] @ invert(IMAGE_FROM_HEAD)[:3, :3]
    motion = standard_motion(cfg.head_motion, tfh0, seed, start_s=0.0, direction=R @ np.array([0.0, 1.0, 0.0]),
                             up=R @ np.array([0.0, 0.0, 1.0]), peak_mm_s=cfg.peak_mm_s)
    t0 = room.t
    room.head = HeadMotion(tfh0, *[Delayed(c, t0) for c in motion.components])
    room.invalidate_head()
    jumps = [c.inner for c in room.head.components if isinstance(c.inner, Jump)]
    if jumps:
        run.jump = {"start_s": jumps[0].start_s, "distance_mm": float(np.linalg.norm(jumps[0].displacement)),
                    "duration_s": jumps[0].duration_s}

    head_from_target_point = invert(IMAGE_FROM_HEAD) @ np.append(target[:3, 3], 1.0)
    gate = PulseGate(room.supervisor, cfg.tolerance, free_roll=robot.task == "focus_beam", worn=robot.mount == "head")
    image_from_head_reg = room.ctx.image_from_head
    pulse_every = 1.0 / cfg.pulse_hz
    state = {"next_pulse": t0 + pulse_every, "p": None, "t": None}

    def observe(rm) -> None:
        t = rm.t
        th = rm.true_tracker_from_head()
        p = th @ head_from_target_point
        v = 0.0 if state["p"] is None or t <= state["t"] else float(np.linalg.norm(p[:3] - state["p"])) / (t - state["t"])
        state["p"], state["t"] = p[:3], t
        T_true = rm.true_image_from_tool()
        T_cmd = rm.true_image_from_tool_at(rm.ctx.q_cmd)
        run.t.append(t - t0)
        run.error_mm.append(_track_error(robot, T_true, target))
        run.speed_mm_s.append(v)
        run.stopped.append(rm.supervisor.stopped)
        run.loop_mm.append(_track_error(robot, T_cmd, target))
        run.servo_mm.append(float(np.linalg.norm(T_true[:3, 3] - T_cmd[:3, 3])))
        run.speed_limited.append(rm.supervisor.speed_limited)
        if t + 1e-9 >= state["next_pulse"]:
            state["next_pulse"] += pulse_every
            fr = rm.ctx.frames[-1] if rm.ctx.frames else None
            tool = None if fr is None else image_from_head_reg @ invert(fr.tracker_from_head) @ fr.tracker_from_tool
            d = gate.decide(tool, target, t)
            e_true = pose_errors(robot, T_true, target)
            run.pulses.append({"t": t - t0, "fired": d.allowed, "reason": d.reason.split(":")[0], "why": d.reason,
                               "true_position_mm": e_true["position_error_mm"],
                               "true_error_mm": _track_error(robot, T_true, target), "stopped": rm.supervisor.stopped})

    room.observers.append(observe)
    room.latency_log = run.latency
    lead = 0.0
    if cfg.predict and cfg.servo_lead:  # the servos' ramp lag kd / kp, as identified on the robot
        g = room.hw.servos.g
        lead = float(np.median(np.asarray(g.kd) / np.asarray(g.kp)))
    tc = C.TrackConfig(closed=cfg.closed, head_filter="kalman" if cfg.predict else "latest", correct_below_mm_s=MOVING_MM_S,
                      correction_window_s=0.5, lookahead_s=lead)
    room.run(C.track(room.ctx, target, cfg.duration_s, tc))
    if room.t < t0 + cfg.duration_s:  # stopped: the robot holds until the operator resets
        room.run(None, t0 + cfg.duration_s - room.t)
    room.observers.clear()
    room.latency_log = None
    run.stops = [{"t": e.t - t0, "reason": e.reason.value, "message": e.message, "sampled_at": e.data.get("sampled_at")}
                 for e in room.supervisor.events if e.kind == "stop" and e.t >= t0 and not e.data.get("already_stopped")]
    if run.jump is not None:
        run.jump["frame_period_s"] = 1.0 / cfg.tracker_hz
        run.jump["sampled_frames_after_start"] = None
        if run.stops:
            st = run.stops[0]
            js = run.jump["start_s"]
            run.jump["stop_after_start_s"] = st["t"] - js
            if st["sampled_at"] is not None:
                # frames sampled from the jump's start to the one that stopped the robot
                run.jump["sampled_frames_after_start"] = int(math.floor((st["sampled_at"] - t0 - js) * cfg.tracker_hz + 1e-6)) + 1
                run.jump["head_moved_at_stop_sample_mm"] = float(np.linalg.norm(jumps[0].at(st["sampled_at"] - t0)[0]))
                # the hold reaches the joints in the tick the detecting frame arrives
                run.jump["stop_after_its_frame_sampled_s"] = st["t"] - (st["sampled_at"] - t0)
            run.jump["stop_reason"] = st["reason"]
        js = run.jump["start_s"]
        # pulses after the onset: those before the first frame that shows the jump (held by
        # the gate's innovation test, or the stop) are judged on frames that cannot show it
        t_stop = run.stops[0]["t"] if run.stops else math.inf
        held = [p["t"] for p in run.pulses if js < p["t"] < t_stop and not p["fired"] and "predictable" in p["reason"]]
        t_seen = min(held + [t_stop])
        before = [p for p in run.pulses if p["fired"] and js < p["t"] < t_seen]
        run.jump["first_hold_after_start_s"] = t_seen - js
        run.jump["pulses_fired_before_it_showed"] = len(before)
        run.jump["pulses_fired_before_it_showed_true_max_mm"] = max((p["true_position_mm"] for p in before), default=None)
        run.jump["pulses_fired_after_it_showed"] = sum(1 for p in run.pulses if p["fired"] and p["t"] >= t_seen)
    return run


def _stats(a, pct=95) -> dict:
    a = np.asarray(a, float)
    if a.size == 0:
        return {"mean": None, "p95": None, "max": None}
    return {"mean": float(a.mean()), "p95": float(np.percentile(a, pct)), "max": float(a.max())}


def summarise_follow(runs: list[FollowRun], cfg: FollowConfig) -> dict:
    """The contract's figures over every followed target."""
    L = np.array([x for r in runs for x in r.latency], float).reshape(-1, 4)
    tracker_ms = (L[:, 2] - L[:, 1]) * 1e3
    wait_ms = (L[:, 0] - L[:, 2]) * 1e3
    compute_ms = L[:, 3] * 1e3
    total = tracker_ms + wait_ms + compute_ms
    E = np.concatenate([r.error_mm for r in runs])
    V = np.concatenate([r.speed_mm_s for r in runs])
    S = np.concatenate([r.stopped for r in runs]).astype(bool)
    servo = np.concatenate([r.servo_mm for r in runs])
    loop = np.concatenate([r.loop_mm for r in runs])
    lim = np.concatenate([r.speed_limited for r in runs]).astype(bool)
    live = ~S
    moving = live & (V > MOVING_MM_S)
    frac_limited = float(lim[moving].mean()) if moving.any() else 0.0
    rms = lambda a: float(np.sqrt(np.mean(np.square(a)))) if len(a) else None  # noqa: E731
    if moving.any() and rms(servo[moving]) > rms(loop[moving]):
        limited_by = "servo"
    elif frac_limited > 0.05:
        limited_by = "speed limit"
    else:
        limited_by = "loop"
    P = [p for r in runs for p in r.pulses]
    fired = [p for p in P if p["fired"]]
    held = Counter(p["reason"] for p in P if not p["fired"])
    out = {
        "latency_ms": {k: (None if v is None else round(v, 3)) for k, v in _stats(total).items()},
        "latency_breakdown_ms": {"tracker": _stats(tracker_ms), "wait": _stats(wait_ms), "compute": _stats(compute_ms),
                                 "commands": int(len(L))},
        "head_speed_mm_s": {"peak": float(V.max()) if V.size else None,
                            "p95": float(np.percentile(V, 95)) if V.size else None},
        "tracking_error_mm": {"rms": rms(E[live]), "max": float(E[live].max()) if live.any() else None,
                              "max_while_moving": float(E[moving].max()) if moving.any() else None},
        "prediction": "on" if cfg.predict else "off",
        "limited_by": limited_by,
        "limits": {"speed_limited_fraction_while_moving": frac_limited,
                   "servo_lag_rms_mm": rms(servo[moving]) if moving.any() else None,
                   "loop_error_rms_mm": rms(loop[moving]) if moving.any() else None},
        "pulses": {"requested": len(P), "fired": len(fired), "held": dict(held),
                   "fired_true_error_max_mm": max((p["true_error_mm"] for p in fired), default=None),
                   "fired_true_position_max_mm": max((p["true_position_mm"] for p in fired), default=None),
                   "fired_while_stopped": sum(1 for p in fired if p["stopped"]),
                   "tolerance_mm": cfg.tolerance.position_mm},
        "head_motion": cfg.head_motion, "tracker_hz": cfg.tracker_hz, "tracker_latency_ms": cfg.tracker_latency_ms,
        "control_hz": cfg.control_hz, "event_driven": cfg.event_driven, "follow_s": cfg.duration_s,
        "stops": [s for r in runs for s in r.stops],
    }
    jumps = [r.jump for r in runs if r.jump is not None]
    if jumps:
        out["jump"] = jumps[0]
    return out
