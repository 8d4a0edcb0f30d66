"""The papers' experiments (Kim & Lee 2016, Zorn 2012) in the simulated room, on plain poses.

- `kim2016_fig9`: Kim & Lee 2016 Sec. IV-B / Fig. 9: four targets in the
  somatosensory strip, the beam toward the SPM centre, visited in turn `repetitions` times,
  open loop vs closed loop (Eq. 30). Paper: 6.3 mm / 6.9 deg -> 0.1 mm / 0.1 deg. What
  limits the closed loop here is the tracker: each Eq. 30 step uses the error averaged over
  n_frames = 90 frames, each frame's error carrying the tool marker's 0.25 mm and the head
  marker's rotation noise (0.29 deg RMS) times its ~130 mm lever to the focus, about
  0.36 mm per axis; averaged, 0.04 mm per axis, a mean 3-D error of ~0.06 mm; the beam
  direction likewise ~0.03 deg. More frames per step lower it as 1/sqrt(n).
- `zorn2012_table1`: Zorn 2012 Sec. VI-A2 / Table I: targets on the scalp, the
  coil brought into contact by J4's force control, error of the point 25 mm below the coil
  split into tangential and normal parts; open loop, closed loop, open loop with
  corrections identified beforehand in closed loop (tool marker hidden while they are
  replayed), and the same after a 15 mm head shift.
- `zorn2012_repeatability`: Sec. VI-A1: a grid of points, each reached `rounds` times; sd
  of the point 25 mm below the coil.
- `zorn2012_compensation`: Sec. VI-B / Fig. 18: the head moves (vertically by default)
  while the coil is held on target; error over time; a jump must stop the robot.
- `zorn2012_force`: Sec. VI-C / Fig. 19, phases I-V of the force control.
- `fault_injection`: seeded controller-level runs with tracker dropouts, latency spikes,
  head jumps, force spikes and bad commands; checks what reached the joints.

Errors are TRUE errors (the simulator knows where the tool and the head really are),
relative to the target in the image frame.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from stimnav.robots.control import controllers as C
from stimnav.robots.models.base import Robot, pose_from_point_axis
from stimnav.robots.models.kim2016 import Kim2016
from stimnav.robots.models.zorn2012 import Zorn2012
from stimnav.robots.sim.hardware import ErrorModel, ForceSensor, PlaneSkin, SimulatedRobot, Skin, perturb_pose
from stimnav.robots.sim.head_motion import Delayed, HeadMotion, Jump, Shift, standard_motion
from stimnav.robots.io.record import SessionRecord
from stimnav.registration.frames import invert, make_pose, rotation_angle
from stimnav.robots.sim.room import Room
from stimnav.robots.control.supervisor import SafetyLimits, StopReason
from stimnav.robots.sim.tracker_sim import Dropout, SimulatedTracker, TrackerConfig, random_faults
from stimnav.robots.control.tracking import TOOL

STRATEGIES = ("open-loop", "closed-loop", "corrected")
# the robot each paper's experiment runs on (and so the default robot for it)
EXPERIMENT_ROBOTS: dict[str, type[Robot]] = {
    "kim2016-fig9": Kim2016, "kim2016-manual-vs-robot": Kim2016,
    "zorn2012-table1": Zorn2012, "zorn2012-repeatability": Zorn2012, "zorn2012-compensation": Zorn2012,
    "zorn2012-force": Zorn2012, "fault-injection": Zorn2012,  # fault injection: Zorn's contact/force session
}
DEPTH_MM = 25.0  # Zorn 2012 Sec. VI-A: errors of the point 25 mm below the coil
# the head marker on the glasses, in image mm: at the forehead
IMAGE_FROM_HEAD = make_pose(p=np.array([0.0, 100.0, 40.0]))


# --- scene --------------------------------------------------------------------------
def tracker_from_image_facing(view_dir_image, centre_image, distance_mm: float = 1300.0) -> np.ndarray:
    """The camera (tracker origin) `distance_mm` from `centre_image` along `view_dir_image`
    (image frame), looking at it along its +z."""
    d = np.asarray(view_dir_image, float)
    d = d / np.linalg.norm(d)
    z = -d  # tracker z, expressed in the image frame
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.array([x, y, z])  # rows: tracker axes in image coords -> maps image to tracker
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.array([0.0, 0.0, distance_mm]) - R @ np.asarray(centre_image, float)
    return T


@dataclass
class Scene:
    """One experiment's setup. `targets`: image_from_tool poses; `skins`: the local scalp
    plane under each (contact robots) or None."""

    robot: Robot
    targets: list[np.ndarray]
    skins: list[PlaneSkin] | None = None
    errors: ErrorModel | None = None
    seed: int = 0
    registration_mm: float = 0.0  # sd of the registration error (per axis)
    registration_deg: float = 0.0
    tracker: TrackerConfig | None = None
    head_motion: str = "none"
    record: SessionRecord | None = None
    limits: SafetyLimits | None = None
    control_period_s: float = 0.02
    event_driven: bool = False  # a command when a head frame arrives (robots.sim.room)

    def room(self, head_motion: HeadMotion | None = None, contact: bool = True, seed_offset: int = 0) -> Room:
        robot = self.robot
        centre = np.mean([T[:3, 3] for T in self.targets], axis=0)
        view = np.mean([-T[:3, 2] for T in self.targets], axis=0)  # the tool markers face -z
        tfi = tracker_from_image_facing(view, centre)
        tracker_from_head0 = tfi @ IMAGE_FROM_HEAD
        if head_motion is None:
            up = tracker_from_head0[:3, :3] @ invert(IMAGE_FROM_HEAD)[:3, :3] @ np.array([0.0, 0.0, 1.0])
            head_motion = standard_motion(self.head_motion, tracker_from_head0, self.seed, start_s=5.0,
                                          direction=(tfi[:3, :3] @ np.array([1.0, 0.0, 0.0])), up=up)
        hw = SimulatedRobot(robot, self.errors, seed=self.seed)
        reg = perturb_pose(IMAGE_FROM_HEAD, self.registration_mm, self.registration_deg, self.seed + 11)
        tracker = SimulatedTracker(self.tracker or TrackerConfig(), seed=self.seed + 101 + seed_offset)
        if robot.mount == "head":  # worn on the head
            kw = dict(mount="head", head_from_robot=invert(IMAGE_FROM_HEAD) @ robot.head_from_robot)
        else:
            kw = dict(mount="floor", tracker_from_robot=tfi @ robot.head_from_robot)
        room = Room(hw, head_motion, image_from_head=IMAGE_FROM_HEAD, image_from_head_registered=reg, tracker=tracker,
                    record=self.record, limits=self.limits,
                    sensor=ForceSensor(seed=self.seed + 7 + seed_offset), seed=self.seed,
                    control_period_s=self.control_period_s, event_driven=self.event_driven,
                    min_command_interval_s=round(1000.0 / robot.command_rate_hz) * 1e-3 if self.event_driven else None,
                    **kw)
        room.contact_enabled = False
        return room


# --- metrics --------------------------------------------------------------------------
def pose_errors(robot: Robot, T_true: np.ndarray, T_target: np.ndarray) -> dict[str, float]:
    if robot.task == "focus_beam":
        pe = float(np.linalg.norm(T_true[:3, 3] - T_target[:3, 3]))
        c = float(np.clip(T_true[:3, 2] @ T_target[:3, 2], -1.0, 1.0))
        return {"position_error_mm": pe, "orientation_error_deg": math.degrees(math.acos(c))}
    z = T_target[:3, 2]
    e = (T_true[:3, 3] + DEPTH_MM * T_true[:3, 2]) - (T_target[:3, 3] + DEPTH_MM * z)
    n = float(e @ z)
    return {
        "position_error_mm": float(np.linalg.norm(e)),
        "orientation_error_deg": math.degrees(rotation_angle(T_true[:3, :3].T @ T_target[:3, :3])),
        "tangential_error_mm": float(np.linalg.norm(e - n * z)),
        "normal_error_mm": abs(n),
    }


def stats(values) -> dict[str, float]:
    a = np.asarray([v for v in values if v is not None and math.isfinite(v)], float)
    if a.size == 0:
        return {"mean": None, "sd": None, "max": None, "n": 0}
    return {"mean": float(a.mean()), "sd": float(a.std(ddof=1)) if a.size > 1 else 0.0, "max": float(a.max()),
            "n": int(a.size)}


def summarise(rows: list[dict], events: list[dict]) -> dict:
    keys = [k for k in ("position_error_mm", "orientation_error_deg", "tangential_error_mm", "normal_error_mm")
            if any(k in r for r in rows)]
    out = {k: stats(r.get(k) for r in rows if r.get("ok", True)) for k in keys}
    out["failed"] = sum(1 for r in rows if not r.get("ok", True))
    out["events"] = events
    return out


def event_dicts(room: Room, kinds=("stop", "reset")) -> list[dict]:
    return [{"t": e.t, "kind": e.kind, "reason": e.reason.value if e.reason else None, "message": e.message}
            for e in room.supervisor.events if e.kind in kinds]


# --- target sets ------------------------------------------------------------------------
def kim_targets(robot: Robot, indices=(0, 9, 20, 27)) -> list[np.ndarray]:
    """Four of the design points on the left postcentral gyrus (the robot's design targets),
    spread over the strip, the beam pointing to the SPM centre P0 (Sec. III-E)."""
    from stimnav.robots.models.kim2016_constants import DESIGN_POINTS_HEAD_MM, P0_HEAD_MM

    return [pose_from_point_axis(DESIGN_POINTS_HEAD_MM[i], P0_HEAD_MM - DESIGN_POINTS_HEAD_MM[i]) for i in indices]


def sphere_targets(n: int, centre=(0.0, -18.0, 18.0), radius_mm: float = 92.0, around=(-0.35, -0.15, 0.92),
                   spread_deg: float = 25.0, seed: int = 0) -> tuple[list[np.ndarray], list[PlaneSkin]]:
    """Coil poses on a spherical phantom head (image mm): `n` points on a sunflower spiral
    within `spread_deg` of the direction `around`, coil z into the head, skin = tangent plane."""
    c = np.asarray(centre, float)
    a = np.asarray(around, float)
    a /= np.linalg.norm(a)
    base = pose_from_point_axis(np.zeros(3), a)
    poses, skins = [], []
    golden = math.pi * (3.0 - math.sqrt(5.0))
    for i in range(n):
        th = math.radians(spread_deg) * math.sqrt((i + 0.5) / n)
        ph = i * golden
        d = base[:3, :3] @ np.array([math.sin(th) * math.cos(ph), math.sin(th) * math.sin(ph), math.cos(th)])
        p = c + radius_mm * d
        T = pose_from_point_axis(p, -d)
        poses.append(T)
        skins.append(PlaneSkin(p, d))
    return poses, skins


def self_rotation_mid_range(robot: Robot, targets: list[np.ndarray], joint: int = 6) -> list[np.ndarray]:
    """The coil poses turned about their normal (tool z) so that the nominal IK puts the
    self-rotation joint (zorn2012 J7) at 0, the middle of its range: Table I is about
    position, and a self-rotation near the +-180 deg cable-wrap limit would leave the
    controllers no room to correct (Zorn 2012 Sec. V-B2 keeps joints far from their limits)."""
    out = []
    for T in targets:
        res = robot.ik(invert(robot.head_from_robot) @ T)
        if res.q is None:
            out.append(T)
            continue
        a = -float(res.q[joint])
        Rz = make_pose(np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]]))
        out.append(T @ Rz)
    return out


# --- one target, one strategy ----------------------------------------------------------
def contact_sequence(room: Room, T_img: np.ndarray, skin: Skin, fcfg: C.ForceConfig, cfg: C.MoveConfig | None = None,
                     settle_s: float = 3.0, closed: bool = True, first=None):
    """Zorn 2012's contact sequence (Sec. V-C3, VI-A2), a generator returning a MoveResult:
    the open-loop move with the approach joint held back (or the move `first`, e.g. the
    corrected one), the approach under force control onto `skin`, then (`closed`) the closed
    loop on the tangential and rotation errors."""
    ctx = room.ctx
    res = yield from (first if first is not None else C.open_loop(ctx, T_img, cfg, approach_axis=fcfg.axis))
    if not res.ok:
        return res
    room.skin = skin
    room.contact_enabled = True
    loop = yield from C.approach(ctx, fcfg, res.q_goal[fcfg.axis], settle_s=settle_s)
    if loop.state != "force":
        return C.MoveResult(False, message=f"no contact (force loop {loop.state})")
    if not closed:
        return res
    return (yield from C.closed_loop(ctx, T_img, cfg, C.task_space(ctx.robot, contact=True), skip_open_loop=True))


def _reach_target(room: Room, strategy: str, T_img: np.ndarray, skin: PlaneSkin | None, cfg: C.MoveConfig,
                  fcfg: C.ForceConfig | None, table: C.CorrectionTable | None):
    """Generator: bring the tool to one target with the strategy; returns (ok, message)."""
    ctx = room.ctx
    robot = ctx.robot
    axis = fcfg.axis if (fcfg is not None and skin is not None) else None
    first = C.corrected(ctx, T_img, table, cfg, approach_axis=axis) if strategy == "corrected" else None
    if axis is not None:
        res = yield from contact_sequence(room, T_img, skin, fcfg, cfg, settle_s=3.0,
                                          closed=strategy == "closed-loop", first=first)
        if not res.ok:
            return False, res.message
    else:
        res = yield from (first if first is not None else C.open_loop(ctx, T_img, cfg))
        if not res.ok:
            return False, res.message
        if strategy == "closed-loop":
            r2 = yield from C.closed_loop(ctx, T_img, cfg, C.task_space(robot), skip_open_loop=True)
            if not r2.ok:
                return False, r2.message
    yield from C.hold(ctx, 0.5)
    return True, ""


def _leave_target(room: Room, fcfg: C.ForceConfig | None):
    if room.ctx.force_loop is not None:
        yield from C.release(room.ctx, fcfg, 15.0)
    room.contact_enabled = False


def run_targets(scene: Scene, strategy: str, order: list[int] | None = None, room: Room | None = None,
                cfg: C.MoveConfig | None = None, contact: bool = True, table: C.CorrectionTable | None = None,
                label: str | None = None) -> tuple[list[dict], Room]:
    """Visit targets (by index, in `order`) with one strategy; per-visit true errors."""
    if strategy not in STRATEGIES:
        raise ValueError(f"unknown strategy {strategy!r}: choose one of {', '.join(STRATEGIES)}")
    room = room or scene.room()
    cfg = cfg or C.MoveConfig()
    robot = scene.robot
    use_contact = contact and scene.skins is not None and robot.force_axis is not None
    fcfg = C.ForceConfig(axis=robot.force_axis) if use_contact else None
    if strategy == "corrected" and (table is None or len(table) == 0):
        raise ValueError("the corrected strategy needs corrections: identify them first (identify_corrections)")
    rows = []
    order = list(range(len(scene.targets))) if order is None else order
    for i in order:
        T_img = scene.targets[i]
        skin = scene.skins[i] if use_contact else None
        ok, msg = room.run(_reach_target(room, strategy, T_img, skin, cfg, fcfg, table))
        row = {"target": int(i), "strategy": label or strategy, "ok": bool(ok), "t": room.t}
        if msg:
            row["message"] = msg
        row.update(pose_errors(robot, room.true_image_from_tool(), T_img))
        if use_contact:
            row["force_n"] = room.force_true_n
        if scene.record is not None:
            scene.record.error(room.t, target=int(i), strategy=label or strategy, **{k: v for k, v in row.items()
                                                                                     if k.endswith(("_mm", "_deg"))})
        rows.append(row)
        if room.supervisor.stopped:
            room.run(None, 0.3)
            room.supervisor.reset(room.t, operator="experiment")
            room.ctx.force_loop = None
        room.run(_leave_target(room, fcfg))
    return rows, room


def identify_corrections(scene: Scene, room: Room, cfg: C.MoveConfig | None = None) -> C.CorrectionTable:
    """Zorn's first step: closed loop at every target without the subject (no contact, J4
    position-controlled), corrections = q_closed - q_ik."""
    cfg = cfg or C.MoveConfig()
    table = C.CorrectionTable()
    room.contact_enabled = False
    for T_img in scene.targets:
        room.run(C.identify_correction(room.ctx, T_img, cfg, table))
    return table


# --- the experiments ---------------------------------------------------------------------
def kim2016_fig9(robot: Robot, repetitions: int = 25, strategies=("open-loop", "closed-loop"), seed: int = 0,
                 errors: ErrorModel | None = None, record: SessionRecord | None = None,
                 cfg: C.MoveConfig | None = None, head_motion: str = "none") -> dict:
    scene = Scene(robot, kim_targets(robot), errors=errors, seed=seed, record=record, head_motion=head_motion)
    out_rows, summary = [], {}
    for s in strategies:
        rows, room = run_targets(scene, s, order=list(range(4)) * repetitions, cfg=cfg)
        out_rows += rows
        summary[s] = summarise(rows, event_dicts(room))
    return {"experiment": "kim2016-fig9", "robot": robot.name, "seed": seed, "repetitions": repetitions,
            "paper": {"open-loop": {"position_error_mm": 6.3, "orientation_error_deg": 6.9},
                      "closed-loop": {"position_error_mm": 0.1, "orientation_error_deg": 0.1}},
            "targets": out_rows, "summary": summary}


def zorn2012_table1(robot: Robot, targets: list[np.ndarray], skins: list[PlaneSkin], seed: int = 0,
                    errors: ErrorModel | None = None, record: SessionRecord | None = None,
                    strategies=("open-loop", "closed-loop", "corrected", "corrected-after-shift"),
                    cfg: C.MoveConfig | None = None, shift_mm: float = 15.0) -> dict:
    robot.prepare_for([invert(robot.head_from_robot) @ T for T in targets])
    scene = Scene(robot, targets, skins, errors=errors, seed=seed, record=record)
    out_rows, summary = [], {}
    table = None
    for s in strategies:
        room = scene.room()
        if s.startswith("corrected"):
            if table is None:
                table = identify_corrections(scene, room, cfg)
            else:
                # the identification was done before this session: same robot, reuse it
                pass
            # the subject is now in place: the tool marker is hidden from here on
            room.tracker.config.dropouts = tuple(room.tracker.config.dropouts) + (
                Dropout(room.t, math.inf, (TOOL,)),)
            if s == "corrected-after-shift":
                tfh = room.true_tracker_from_head()
                d = tfh[:3, :3] @ np.array([1.0, 0.0, 0.0])  # along the head's left-right axis
                room.head.components.append(Shift(room.t + 0.5, shift_mm, d, 3.0))
                room.invalidate_head()
                room.run(None, 0.5 + shift_mm / 3.0 + 1.0)
            rows, room = run_targets(scene, "corrected", room=room, cfg=cfg, table=table, label=s)
        else:
            rows, room = run_targets(scene, s, room=room, cfg=cfg)
        out_rows += rows
        summary[s] = summarise(rows, event_dicts(room))
    return {"experiment": "zorn2012-table1", "robot": robot.name, "seed": seed, "depth_mm": DEPTH_MM,
            "paper": {"open-loop": {"normal_error_mm": 2.7, "tangential_error_mm": 5.0},
                      "closed-loop": {"normal_error_mm": 2.5, "tangential_error_mm": 0.6},
                      "corrected": {"normal_error_mm": 2.4, "tangential_error_mm": 2.1},
                      "corrected-after-shift": {"normal_error_mm": 2.8, "tangential_error_mm": 2.6}},
            "targets": out_rows, "summary": summary}


def zorn2012_repeatability(robot: Robot, targets: list[np.ndarray], rounds: int = 10, seed: int = 0,
                           strategy: str = "open-loop", errors: ErrorModel | None = None,
                           record: SessionRecord | None = None, cfg: C.MoveConfig | None = None) -> dict:
    """Each grid point reached `rounds` times (no contact: J4 position-controlled); per point
    the sd (3-D RMS about the mean) of the point 25 mm below the coil."""
    robot.prepare_for([invert(robot.head_from_robot) @ T for T in targets])
    scene = Scene(robot, targets, None, errors=errors, seed=seed, record=record)
    room = scene.room()
    cfg = cfg or C.MoveConfig()
    pts: dict[int, list[np.ndarray]] = {i: [] for i in range(len(targets))}
    rows = []
    for r in range(rounds):
        for i, T_img in enumerate(targets):
            res = room.run(C.open_loop(room.ctx, T_img, cfg) if strategy == "open-loop"
                           else C.closed_loop(room.ctx, T_img, cfg))
            T = room.true_image_from_tool()
            pts[i].append(T[:3, 3] + DEPTH_MM * T[:3, 2])
            row = {"target": i, "round": r, "strategy": strategy, "ok": bool(res.ok)}
            row.update(pose_errors(robot, T, T_img))
            rows.append(row)
    sds = []
    for i, P in pts.items():
        P = np.array(P)
        if len(P) > 1:
            sds.append(float(np.sqrt(((P - P.mean(axis=0)) ** 2).sum(axis=1).sum() / (len(P) - 1))))
    summary = {strategy: summarise(rows, event_dicts(room))}
    summary[strategy]["repeatability_sd_mm"] = stats(sds)
    return {"experiment": "zorn2012-repeatability", "robot": robot.name, "seed": seed, "rounds": rounds,
            "paper": {"repeatability_sd_mm": {"mean": 0.4, "max": 0.7}}, "targets": rows, "summary": summary}


def zorn2012_compensation(robot: Robot, target: np.ndarray, head_motion: str = "oscillation", duration_s: float = 45.0,
                          seed: int = 0, errors: ErrorModel | None = None, record: SessionRecord | None = None,
                          cfg: C.MoveConfig | None = None) -> dict:
    """Converge on the target in closed loop, then hold it with compensation while the head
    moves (`standard_motion` names; the oscillation is the vertical motion of Fig. 18)."""
    robot.prepare_for([invert(robot.head_from_robot) @ target])
    scene = Scene(robot, [target], None, errors=errors, seed=seed, record=record, head_motion="none")
    room = scene.room()
    cfg = cfg or C.MoveConfig()
    res = room.run(C.closed_loop(room.ctx, target, cfg))
    t_start = room.t
    # the head motion starts 5 s into the compensation
    tfh0 = room.true_tracker_from_head()
    up = tfh0[:3, :3] @ invert(IMAGE_FROM_HEAD)[:3, :3] @ np.array([0.0, 0.0, 1.0])
    side = tfh0[:3, :3] @ np.array([1.0, 0.0, 0.0])
    motion = standard_motion(head_motion, tfh0, seed, start_s=5.0, direction=side, up=up)
    shift_t = t_start
    room.head = HeadMotion(tfh0, *[Delayed(c, shift_t) for c in motion.components])
    room.invalidate_head()
    samples = []

    def observe(rm: Room) -> None:
        e = pose_errors(robot, rm.true_image_from_tool(), target)
        head = rm.true_tracker_from_head()
        samples.append((rm.t - t_start, e["position_error_mm"], e.get("tangential_error_mm", math.nan),
                        float(np.linalg.norm(head[:3, 3] - tfh0[:3, 3])), rm.supervisor.stopped))

    room.observers.append(observe)
    room.keep_commands = True
    room.run(C.track(room.ctx, target, duration_s, C.TrackConfig()))
    room.observers.clear()
    S = np.array(samples)
    moving = S[:, 0] >= 0.0
    jumps0 = [c.inner.start_s for c in room.head.components if isinstance(c.inner, Jump)]
    if jumps0:  # a jump is not compensated (the robot must stop): score the time before it
        moving &= S[:, 0] < min(jumps0)
    stops = [e for e in room.supervisor.events if e.kind == "stop"]
    out = {
        "experiment": "zorn2012-compensation", "robot": robot.name, "seed": seed, "head_motion": head_motion,
        "closed_loop_iterations": res.iterations,
        "head_displacement_max_mm": float(S[:, 3].max()),
        "summary": {"compensation": {
            "position_error_mm": stats(S[moving & ~S[:, 4].astype(bool), 1]),
            "tangential_error_mm": stats(S[moving & ~S[:, 4].astype(bool), 2]),
            "events": event_dicts(room)}},
        "targets": [{"target": 0, "strategy": "compensation", **pose_errors(robot, room.true_image_from_tool(), target)}],
        "trace": {"t_s": S[::50, 0].tolist(), "position_error_mm": S[::50, 1].tolist(),
                  "head_displacement_mm": S[::50, 3].tolist()},
        "paper": {"error_variation_mm": "< 1"},
    }
    if stops:
        st = stops[0]
        jumps = [c for c in room.head.components if isinstance(c.inner, Jump)]
        out["stop"] = {"t": st.t, "reason": st.reason.value, "message": st.message}
        holds = [c for c in room.commands if c.hold and c.t >= st.t]
        if holds:
            out["stop"]["hold_reached_joints_after_s"] = holds[0].t - st.t
            out["stop"]["control_period_s"] = room.control_period_s
        if jumps:
            j0 = jumps[0].inner.start_s + jumps[0].offset
            out["stop"]["after_jump_start_s"] = st.t - j0
            out["stop"]["jump_mm"] = float(np.linalg.norm(jumps[0].inner.displacement))
    return out


def zorn2012_force(robot: Robot, target: np.ndarray, skin: PlaneSkin, seed: int = 0, errors: ErrorModel | None = None,
                   record: SessionRecord | None = None, displacement_mm: float = 5.0,
                   fcfg: C.ForceConfig | None = None) -> dict:
    """Phases of Fig. 19: I position control of J4 (approach) until contact, II the force
    transient, III constant, IV the head moves `displacement_mm` toward the coil, V after."""
    robot.prepare_for([invert(robot.head_from_robot) @ target])
    scene = Scene(robot, [target], [skin], errors=errors, seed=seed, record=record)
    room = scene.room()
    fcfg = fcfg or C.ForceConfig()
    ctx = room.ctx
    res = room.run(C.open_loop(ctx, target, C.MoveConfig(), approach_axis=fcfg.axis))
    trace = []
    t0 = room.t
    room.skin = skin
    room.contact_enabled = True

    def observe(rm: Room) -> None:
        trace.append((rm.t - t0, rm.force_true_n, rm.ctx.force_n, float(rm.ctx.q_cmd[fcfg.axis])))

    room.observers.append(observe)
    loop = room.run(C.approach(ctx, fcfg, res.q_goal[fcfg.axis], settle_s=0.0))
    t_force = (loop.t_contact or room.t) - t0
    room.run(None, 8.0)  # II + III
    t_iv = room.t - t0
    tfh = room.true_tracker_from_head()
    n_tracker = tfh[:3, :3] @ invert(IMAGE_FROM_HEAD)[:3, :3] @ skin.normal  # outward, toward the coil
    dur = 15.0  # a slow displacement (1/3 mm/s on average)
    room.head.components.append(Shift(room.t, displacement_mm, n_tracker, displacement_mm / dur))
    room.invalidate_head()
    room.run(None, dur)
    t_v = room.t - t0
    room.run(None, 8.0)
    F = np.array(trace)
    ref = fcfg.reference_n

    def within_after(ts: float) -> float | None:
        """First time after ts from which |f - ref| <= 0.5 N holds until phase IV."""
        m = (F[:, 0] >= ts) & (F[:, 0] < t_iv)
        idx = np.where(m)[0]
        bad = idx[np.abs(F[idx, 1] - ref) > 0.5]
        if len(bad) == 0:
            return float(F[idx[0], 0] - ts) if len(idx) else None
        last = bad[-1]
        return float(F[last + 1, 0] - ts) if last + 1 < len(F) and F[last + 1, 0] < t_iv else None

    iv = (F[:, 0] >= t_iv) & (F[:, 0] < t_v)
    v = F[:, 0] >= t_v + 3.0
    out = {
        "experiment": "zorn2012-force", "robot": robot.name, "seed": seed, "reference_n": ref,
        "phases_s": {"I": [0.0, t_force], "II": [t_force, t_force + 3.0], "III": [t_force + 3.0, t_iv],
                     "IV": [t_iv, t_v], "V": [t_v, float(F[-1, 0])]},
        "settle_within_0p5n_s": within_after(t_force),
        "force_n": {"III": stats(F[(F[:, 0] >= t_force + 3.0) & (F[:, 0] < t_iv), 1]),
                    "IV": stats(F[iv, 1]), "V": stats(F[v, 1])},
        "max_abs_error_n": {"IV": float(np.abs(F[iv, 1] - ref).max()), "V": float(np.abs(F[v, 1] - ref).max())},
        "max_force_n": float(F[:, 1].max()),
        "hard_limit_n": room.supervisor.limits.max_force_n,
        "j4_travel_in_IV_mm": float(F[iv, 3][0] - F[iv, 3][-1]),
        "force_loop_events": loop.events,
        "summary": {"force": {"events": event_dicts(room)}},
        "targets": [],
        "trace": {"t_s": F[::10, 0].tolist(), "force_true_n": F[::10, 1].tolist(), "force_measured_n": F[::10, 2].tolist()},
    }
    return out


# --- fault injection at the controller level -----------------------------------------------
@dataclass
class FaultResult:
    seed: int
    commands: int = 0
    violations: list[str] = field(default_factory=list)
    unexplained: list[str] = field(default_factory=list)
    missed: list[str] = field(default_factory=list)  # hazards the supervisor did not stop on
    stops: Counter = field(default_factory=Counter)
    injected: Counter = field(default_factory=Counter)

    @property
    def ok(self) -> bool:
        return not (self.violations or self.unexplained or self.missed)


def _faulty(task, rng: np.random.Generator, lo: np.ndarray, hi: np.ndarray, injected: Counter):
    """Wrap a controller: now and then its command goes wild (far out of limits, NaN)."""
    while True:
        try:
            q = next(task)
        except StopIteration as s:
            return s.value
        u = rng.random()
        if q is not None and u < 0.01:
            q = lo + rng.uniform(-0.5, 1.5, lo.shape) * (hi - lo)
            injected["out_of_limit_command"] += 1
        elif q is not None and u < 0.012:
            q = np.array(q, float)
            q[int(rng.integers(q.size))] = math.nan
            injected["nan_command"] += 1
        yield q


def fault_run(robot: Robot, target: np.ndarray, skin: PlaneSkin, seed: int, duration_s: float = 6.0) -> FaultResult:
    rng = np.random.default_rng(seed)
    res = FaultResult(seed)
    drops, spikes = random_faults(rng, duration_s + 10.0, dropouts_per_min=20.0, mean_dropout_s=0.3,
                                  spikes_per_min=15.0, mean_spike_s=0.3, mean_extra_latency_s=0.2)
    res.injected.update(dropout=len(drops), latency_spike=len(spikes))
    fspikes = tuple((float(t), float(t + rng.uniform(0.01, 0.2)), float(rng.uniform(4.0, 12.0)))
                    for t in rng.uniform(0, duration_s + 10.0, rng.poisson(1.0)))
    res.injected.update(force_spike=len(fspikes))
    scene = Scene(robot, [target], [skin], seed=seed, tracker=TrackerConfig(dropouts=drops, latency_spikes=spikes))
    room = scene.room()
    room.sensor = ForceSensor(seed=seed, spikes=fspikes)
    for _ in range(rng.poisson(0.8)):
        room.head.components.append(Jump(float(rng.uniform(1.0, duration_s + 10.0)), float(rng.uniform(11.0, 25.0)),
                                         rng.normal(size=3), float(rng.uniform(0.02, 0.15))))
        room.invalidate_head()
        res.injected["head_jump"] += 1
    lo, hi, vmax = robot.lower, robot.upper, robot.max_speed
    state = {"q": np.array(room.hw.servos.r), "t": room.t}
    orig = room._to_joints

    margin = 0.005 * (hi - lo)

    def checked(cmd) -> None:  # an independent check of what reaches the joints
        q = np.array(cmd.q)
        dt = max(cmd.t - state["t"], 0.0)
        if not np.all(np.isfinite(q)):
            res.violations.append(f"t={cmd.t:.3f}: non-finite joint command")
        if np.any(q < lo - 1e-9) or np.any(q > hi + 1e-9):
            res.violations.append(f"t={cmd.t:.3f}: joint command {q.tolist()} outside the limits")
        # moving commands step at most at the joint speeds; a stop holds the joints where
        # they are (the encoders), which may be a step back from the last command
        if not cmd.hold and dt > 0 and np.any(np.abs(q - state["q"]) > vmax * min(dt, 0.1) * (1 + 1e-9) + 1e-12):
            res.violations.append(f"t={cmd.t:.3f}: a joint command steps faster than its speed limit")
        # and the joints themselves (servo dynamics): inside the limits, at most the speed limit
        hwq, hwv = room.hw.servos.q, room.hw.servos.v
        if np.any(hwq < lo - margin) or np.any(hwq > hi + margin):
            res.violations.append(f"t={cmd.t:.3f}: joints {hwq.tolist()} outside the limits")
        if np.any(np.abs(hwv) > 1.05 * vmax):
            res.violations.append(f"t={cmd.t:.3f}: joint speed {np.abs(hwv / vmax).max():.2f} x its limit")
        state["q"], state["t"] = q, cmd.t
        res.commands += 1
        orig(cmd)

    room.supervisor.sink = checked
    fmax = room.supervisor.limits.max_force_n

    def force_watch(rm) -> None:  # every force reading above the hard limit must find the robot stopped
        if rm.sensor.raw > fmax and not rm.supervisor.stopped:
            res.missed.append(f"t={rm.t:.3f}: force {rm.sensor.raw:.1f} N above the limit, robot not stopped")

    room.observers.append(force_watch)
    fcfg = C.ForceConfig()
    cfg = C.MoveConfig(n_frames=20, max_iterations=2)

    def session():
        r = yield from C.open_loop(room.ctx, target, cfg, approach_axis=fcfg.axis)
        if r.ok:
            room.skin = skin
            room.contact_enabled = True
            yield from C.approach(room.ctx, fcfg, r.q_goal[fcfg.axis], settle_s=1.0)
        yield from C.track(room.ctx, target, duration_s, C.TrackConfig())

    t_end = room.t + duration_s + 10.0  # the moves before the session, and restarts after stops
    while room.t < t_end:
        room.run(_faulty(session(), rng, lo, hi, res.injected), duration_s=t_end - room.t,
                 until=lambda: room.supervisor.stopped)
        if room.supervisor.stopped:
            room.ctx.force_loop = None
            room.contact_enabled = False
            room.run(None, 0.3)
            room.supervisor.reset(room.t, operator="fault-injection")
    for e in room.supervisor.events:
        if e.kind == "stop":
            if not isinstance(e.reason, StopReason) or not e.message:
                res.unexplained.append(f"t={e.t:.3f}: stop without a reason")
            else:
                res.stops[e.reason.value] += 1
    return res


def fault_injection(robot: Robot, target: np.ndarray, skin: PlaneSkin, runs: int = 20, seed: int = 0,
                    duration_s: float = 6.0) -> dict:
    results = [fault_run(robot, target, skin, seed + k, duration_s) for k in range(runs)]
    stops, injected = Counter(), Counter()
    for r in results:
        stops.update(r.stops)
        injected.update(r.injected)
    return {"experiment": "fault-injection", "robot": robot.name, "runs": runs,
            "commands": sum(r.commands for r in results),
            "violations": sum(len(r.violations) for r in results),
            "unexplained_stops": sum(len(r.unexplained) for r in results),
            "missed_hazards": sum(len(r.missed) for r in results),
            "runs_not_ok": [r.seed for r in results if not r.ok],
            "injected": dict(injected), "stops_by_reason": dict(stops), "targets": [], "summary": {}}
