"""Controllers: open loop, tracker closed loop (Kim & Lee 2016 Eq. 30), Zorn's open loop with
pre-identified corrections, head-motion compensation (Zorn 2012 Fig. 15) and contact-force
control on the approach joint (Zorn 2012 Sec. V-C3).

Each controller is a generator run by `robots.sim.room.Room.run`: every control cycle it reads
the `ControlContext` (robots.control.context) (encoder joints, filtered force, tracker frames) and yields the joint target
it wants; the room passes it through the supervisor. Targets are tool poses in the image
frame (`image_from_target`), placed in the robot frame through the measured head pose, the
registration and the robot-to-tracker calibration — all three only as well as the
controller knows them. Only the nominal model is used (IK, FK, Jacobian); IK runs once per
move, never per servo tick.

- open loop: IK on the nominal model, a quintic joint trajectory within the speed limits,
  joint feedback only (the servos').
- closed loop: after the open-loop move, look-and-move iterations of Eq. 30,
  q_d = K J^-1 dx + q (Kim & Lee 2016 Sec. III-E), with J^-1 a damped pseudo-inverse of the
  nominal Jacobian restricted to the task's rows and the controlled joints, and dx the
  tool-to-target error averaged over `n_frames` tracker frames; it stops when that error is
  not distinguishable from zero (below 3 standard errors of the average: the noise floor).
- corrected (Zorn 2012 Sec. VI-A2): joint corrections identified in closed loop beforehand
  on a set of poses, interpolated (inverse-distance over the nearest identified targets) and
  replayed open loop when the tool marker is hidden.
- compensation (`track`): the target follows the head through the measured
  tracker_from_head (filtered), x* = x0* + dx* (Fig. 15); one Gauss-Newton step of the
  nominal model per cycle; with the tool visible, an integral correction from the tracker
  removes the model and calibration errors as in closed loop.
- force (`ForceLoop`): fast then slow approach along the approach joint, contact detection
  on the filtered force, proportional force control (velocity = K_f (f* - f)) to a 3-5 N
  reference, retraction when the contact is lost.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from stimnav.registration.frames import exp_so3

from stimnav.robots.rigid import log_so3, log_so3_floats
from stimnav.robots.control.context import ControlContext, mean_pose


# --- task spaces ----------------------------------------------------------------------
@dataclass(frozen=True)
class TaskSpace:
    """Which error rows the closed loop drives to zero, with which joints.

    kind: "pose" (6: position and rotation), "beam" (5: position and the beam direction; the
    rotation about the beam is free, Kim & Lee's 5-DOF task), "tangential" (5: the position
    in the tool's x-y plane and the rotation; the approach axis is force-controlled)."""

    kind: str
    columns: tuple[int, ...]


def task_space(robot, contact: bool = False) -> TaskSpace:
    """The robot's task rows and columns: its held joints (set by hand) are left out; in
    contact its force-controlled joint too, and the error is the tangential one."""
    contact = contact and robot.force_axis is not None
    left_out = set(robot.held_joints) | ({robot.force_axis} if contact else set())
    cols = tuple(i for i in range(robot.dof) if i not in left_out)
    if contact:
        return TaskSpace("tangential", cols)
    return TaskSpace("beam" if robot.task == "focus_beam" else "pose", cols)


def task_error(kind: str, T_target: np.ndarray, T_meas: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(error rows, row map M) so that error = M @ [dp; dw] with dp = target - measured
    position and dw the rotation from measured to target, both in the parent frame."""
    dp = T_target[:3, 3] - T_meas[:3, 3]
    if kind == "beam":
        z, zt = T_meas[:3, 2], T_target[:3, 2]
        c = np.cross(z, zt)
        s = float(np.linalg.norm(c))
        ang = math.atan2(s, float(z @ zt))
        dw = c * (ang / s) if s > 1e-12 else np.zeros(3)
    else:
        dw = log_so3(T_target[:3, :3] @ T_meas[:3, :3].T)
    if kind == "pose":
        M = np.eye(6)
    elif kind == "beam":
        M = np.zeros((5, 6))
        M[:3, :3] = np.eye(3)
        M[3:, 3:] = T_meas[:3, :2].T
    elif kind == "tangential":
        M = np.zeros((5, 6))
        M[:2, :3] = T_meas[:3, :2].T
        M[2:, 3:] = np.eye(3)
    else:
        raise ValueError(f"unknown task kind {kind!r}: use pose, beam or tangential")
    return M @ np.concatenate([dp, dw]), M


def damped_pinv(J: np.ndarray, lam: float = 1e-3) -> np.ndarray:
    """J^T (J J^T + lam^2 I)^-1: a pseudo-inverse that stays bounded near singularities."""
    return J.T @ np.linalg.inv(J @ J.T + (lam * lam) * np.eye(J.shape[0]))


# --- Eq. 30 on floats: the per-cycle step -----------------------------------------------
# Kim & Lee 2016 Eq. 30 (Sec. III-E): `damped_pinv(M J) @ task_error(...)` above is
# the readable reference; the kernels below are the same formula worked out on floats in one
# compiled call (the compensation runs it every 20 ms control cycle, where the two dozen
# numpy calls cost ~25 us and the arithmetic well under one).
_KIND_CODES = {"pose": 0, "tangential": 1, "beam": 2}
_MASKS: dict[tuple, np.ndarray] = {}  # 1.0 on a task's columns, 0.0 elsewhere, per (columns, dof)


def _kind_code(kind: str) -> int:
    code = _KIND_CODES.get(kind)
    if code is None:
        raise ValueError(f"unknown task kind {kind!r}: use pose, beam or tangential")
    return code


def _column_mask(columns: tuple[int, ...], n: int) -> np.ndarray:
    key = (columns, n)
    mask = _MASKS.get(key)
    if mask is None:
        mask = np.zeros(n)
        mask[list(columns)] = 1.0
        _MASKS[key] = mask
    return mask


@njit(cache=True)
def _dls_solve(J, e, lam):
    """Kim & Lee 2016 Eq. 30's J^-1 dx as J^T (J J^T + lam^2 I)^-1 e. J comes with the
    joints outside the task's columns zeroed: J J^T and J^T x are those of the task's joints
    alone, and dq comes out full length with zeros on the others. The damped normal matrix
    is symmetric positive definite for lam > 0: a Cholesky solve."""
    m, n = J.shape
    L = np.empty((m, m))
    for i in range(m):
        for k in range(i + 1):
            s = 0.0
            for j in range(n):
                s += J[i, j] * J[k, j]
            if i == k:
                s += lam * lam
            L[i, k] = s
    # in place: L lower triangular with L L^T = A
    for k in range(m):
        d = L[k, k]
        for j in range(k):
            d -= L[k, j] * L[k, j]
        if not d > 0.0:
            raise np.linalg.LinAlgError("singular damped normal matrix in the Eq. 30 step: use lam > 0")
        d = math.sqrt(d)
        L[k, k] = d
        for i in range(k + 1, m):
            s = L[i, k]
            for j in range(k):
                s -= L[i, j] * L[k, j]
            L[i, k] = s / d
    x = np.empty(m)
    for i in range(m):  # L y = e
        s = e[i]
        for j in range(i):
            s -= L[i, j] * x[j]
        x[i] = s / L[i, i]
    for i in range(m - 1, -1, -1):  # L^T x = y
        s = x[i]
        for j in range(i + 1, m):
            s -= L[j, i] * x[j]
        x[i] = s / L[i, i]
    dq = np.empty(n)
    for j in range(n):
        s = 0.0
        for i in range(m):
            s += J[i, j] * x[i]
        dq[j] = s
    return dq


@njit(cache=True)
def _step_kernel(J, Tt, Tm, mask, lam, kind):
    """(dq, error rows) of `damped_pinv(M J) @ task_error(kind, Tt, Tm)` on the masked
    columns, kind as `_KIND_CODES`. The row map M is applied to J's rows directly."""
    n = J.shape[1]
    dx, dy, dz = Tt[0, 3] - Tm[0, 3], Tt[1, 3] - Tm[1, 3], Tt[2, 3] - Tm[2, 3]
    if kind == 2:
        # beam: the rotation taking the measured tool z onto the target's, about z x zt
        zx, zy, zz = Tm[0, 2], Tm[1, 2], Tm[2, 2]
        tx, ty, tz = Tt[0, 2], Tt[1, 2], Tt[2, 2]
        cx, cy, cz = zy * tz - zz * ty, zz * tx - zx * tz, zx * ty - zy * tx
        s = math.sqrt(cx * cx + cy * cy + cz * cz)
        if s > 1e-12:
            k = math.atan2(s, zx * tx + zy * ty + zz * tz) / s
            wx, wy, wz = k * cx, k * cy, k * cz
        else:
            wx, wy, wz = 0.0, 0.0, 0.0
    else:
        # dw = log(Rt Rm^T)
        R = np.empty((3, 3))
        for i in range(3):
            for j in range(3):
                R[i, j] = Tt[i, 0] * Tm[j, 0] + Tt[i, 1] * Tm[j, 1] + Tt[i, 2] * Tm[j, 2]
        wx, wy, wz = log_so3_floats(R)
    # the row map M applied to e and to J's rows, J's columns outside the task zeroed
    m = 6 if kind == 0 else 5
    e = np.empty(m)
    Jr = np.empty((m, n))
    if kind == 0:  # pose: M = I
        e[0], e[1], e[2], e[3], e[4], e[5] = dx, dy, dz, wx, wy, wz
        for j in range(n):
            for i in range(6):
                Jr[i, j] = J[i, j] * mask[j]
    elif kind == 1:  # tangential: the tool's x and y (columns of R_meas) on dp, then dw
        e[0] = Tm[0, 0] * dx + Tm[1, 0] * dy + Tm[2, 0] * dz
        e[1] = Tm[0, 1] * dx + Tm[1, 1] * dy + Tm[2, 1] * dz
        e[2], e[3], e[4] = wx, wy, wz
        for j in range(n):
            mj = mask[j]
            Jr[0, j] = (Tm[0, 0] * J[0, j] + Tm[1, 0] * J[1, j] + Tm[2, 0] * J[2, j]) * mj
            Jr[1, j] = (Tm[0, 1] * J[0, j] + Tm[1, 1] * J[1, j] + Tm[2, 1] * J[2, j]) * mj
            for i in range(3):
                Jr[2 + i, j] = J[3 + i, j] * mj
    else:  # beam: dp, then the tool's x and y on dw (the rotation about the beam is free)
        e[0], e[1], e[2] = dx, dy, dz
        e[3] = Tm[0, 0] * wx + Tm[1, 0] * wy + Tm[2, 0] * wz
        e[4] = Tm[0, 1] * wx + Tm[1, 1] * wy + Tm[2, 1] * wz
        for j in range(n):
            mj = mask[j]
            for i in range(3):
                Jr[i, j] = J[i, j] * mj
            Jr[3, j] = (Tm[0, 0] * J[3, j] + Tm[1, 0] * J[4, j] + Tm[2, 0] * J[5, j]) * mj
            Jr[4, j] = (Tm[0, 1] * J[3, j] + Tm[1, 1] * J[4, j] + Tm[2, 1] * J[5, j]) * mj
    return _dls_solve(Jr, e, lam), e


@njit(cache=True)
def _track_kernel(J, T, Rc, cp, Tm, q, lo, hi, mask, lam, kind):
    """One compensation cycle (Zorn 2012 Fig. 15): the target T with the learnt correction
    (rotation Rc on the left, offset cp), one Eq. 30 step toward it from the pose Tm at q,
    and q + dq clamped to the joint limits."""
    Tc = np.empty((4, 4))
    for i in range(3):
        for j in range(3):
            Tc[i, j] = Rc[i, 0] * T[0, j] + Rc[i, 1] * T[1, j] + Rc[i, 2] * T[2, j]
        Tc[i, 3] = T[i, 3] + cp[i]
    dq, _ = _step_kernel(J, Tc, Tm, mask, lam, kind)
    out = np.empty(q.shape[0])
    for i in range(q.shape[0]):
        v = q[i] + dq[i]
        if v < lo[i]:  # (comparisons, not min/max: a NaN stays NaN as with np.maximum)
            v = lo[i]
        if v > hi[i]:
            v = hi[i]
        out[i] = v
    return out


def joint_step(robot, q: np.ndarray, space: TaskSpace, T_target: np.ndarray, T_meas: np.ndarray,
               gain: float = 1.0, lam: float = 1e-3) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 30's K J^-1 dx on the task's rows and joints; returns (dq, error rows).

    The same as `damped_pinv(M J) @ task_error(...)` on the task's columns (zeros elsewhere),
    in one compiled kernel."""
    code = _kind_code(space.kind)
    J = np.asarray(robot.jacobian(q), float)
    dq, e = _step_kernel(J, np.asarray(T_target, float), np.asarray(T_meas, float),
                         _column_mask(space.columns, J.shape[1]), float(lam), code)
    if gain != 1.0:
        dq *= gain
    return dq, e


# --- joint trajectories -----------------------------------------------------------------
def quintic(q0: np.ndarray, q1: np.ndarray, vmax: np.ndarray, fraction: float = 0.8, min_s: float = 0.05):
    """Minimum-jerk joint path q0 -> q1 whose peak speed (1.875 |dq| / T) stays within
    `fraction` of every joint's limit. Returns (duration, sample(t))."""
    q0, q1 = np.asarray(q0, float), np.asarray(q1, float)
    d = q1 - q0
    T = max(min_s, float(np.max(1.875 * np.abs(d) / (fraction * vmax))))

    def sample(t: float) -> np.ndarray:
        s = min(max(t / T, 0.0), 1.0)
        return q0 + d * (s * s * s * (10.0 - 15.0 * s + 6.0 * s * s))

    return T, sample


def move_joints(ctx: ControlContext, q_goal: np.ndarray, fraction: float = 0.8, settle_s: float = 0.3):
    """Follow a quintic from the last command to q_goal, then hold `settle_s`."""
    q_goal = np.asarray(q_goal, float)
    T, path = quintic(ctx.q_cmd, q_goal, ctx.robot.max_speed, fraction)
    t0 = ctx.t
    while ctx.t - t0 < T + settle_s:
        if ctx.stopped:
            return False
        yield path(ctx.t - t0)
    return True


def hold(ctx: ControlContext, seconds: float):
    t0 = ctx.t
    while ctx.t - t0 < seconds and not ctx.stopped:
        yield None
    return not ctx.stopped


def wait_frames(ctx: ControlContext, n: int, timeout_s: float = 5.0):
    """Hold until n new head+tool frames have arrived; returns them (fewer on timeout)."""
    t0 = ctx.t
    start = ctx.n_frames
    while ctx.n_frames - start < n and ctx.t - t0 < timeout_s and not ctx.stopped:
        yield None
    k = min(ctx.n_frames - start, len(ctx.frames))
    return list(ctx.frames)[len(ctx.frames) - k:] if k > 0 else []


def wait_heads(ctx: ControlContext, n: int, timeout_s: float = 5.0):
    """Hold until n new head frames have arrived; returns their mean tracker_from_head."""
    t0 = ctx.t
    seen = ctx.heads[-1][0] if ctx.heads else -math.inf
    while ctx.t - t0 < timeout_s and not ctx.stopped:
        new = [h for h in ctx.heads if h[0] > seen]
        if len(new) >= n:
            break
        yield None
    new = [h for h in ctx.heads if h[0] > seen] or list(ctx.heads)[-1:]
    return mean_pose([h[1] for h in new]) if new else None


# --- open loop and closed loop ----------------------------------------------------------
@dataclass
class MoveConfig:
    n_frames: int = 90  # frames averaged per closed-loop measurement (1.5 s at 60 Hz)
    gain: float = 0.9  # K of Eq. 30
    max_iterations: int = 8
    settle_s: float = 0.3
    fraction: float = 0.8  # of each joint's speed limit
    floor_sigmas: float = 3.0  # converged when the mean error is within this many standard errors
    clearance_mm: float = 15.0  # approach joint held this far back during arm moves (contact robots)


@dataclass
class MoveResult:
    ok: bool
    q_goal: np.ndarray | None = None
    iterations: int = 0
    measured_error: np.ndarray | None = None  # last averaged error rows (robot frame)
    message: str = ""
    history: list = field(default_factory=list)  # per iteration: (|dp| mm, angle deg) measured


def target_in_robot(ctx: ControlContext, image_from_target: np.ndarray, n_heads: int = 30):
    """Average n head frames, then the target's pose in the robot frame (generator)."""
    T_head = None
    if ctx.mount == "floor":
        T_head = yield from wait_heads(ctx, n_heads)
        if T_head is None:
            return None
    return ctx.robot_from_image(T_head) @ image_from_target


def solve_ik(robot, T: np.ndarray, near: np.ndarray, margin: float = 0.03):
    """The IK solution nearest `near` among those at least `margin` (fraction of each
    joint's range) inside the limits — a solution on a limit leaves the closed loop and the
    compensation no room to correct — else the one farthest from the limits."""
    if hasattr(robot, "place_rcm_at"):
        # a remote-centre wrist (najafi2009) only reaches poses whose axis passes through its
        # centre, the robot frame's origin: the measured target (head noise, registration)
        # never does exactly, so aim along the target's axis through the centre
        z = T[:3, 2]
        T = T.copy()
        T[:3, 3] = float(T[:3, 3] @ z) * z
    res = robot.ik(T, near=near)
    if not res.ok and res.q is None:
        return None, f"IK failed: {res.status.value}: {res.message}"
    sols = [np.asarray(q, float) for q in (res.solutions or [res.q])]
    lo, hi = robot.lower, robot.upper
    span = hi - lo

    def room_left(q):
        return float(np.min(np.minimum(q - lo, hi - q) / span))

    roomy = [q for q in sols if room_left(q) >= margin]
    if roomy:
        return min(roomy, key=lambda q: float(np.sum(((q - near) / span) ** 2))), ""
    return max(sols, key=room_left), ""


def ik_at_target(ctx: ControlContext, image_from_target: np.ndarray):
    """The target in the robot frame (from the head frames) and the nominal IK there
    (generator). Returns (robot_from_target, q, None), or a failed MoveResult last saying why."""
    T = yield from target_in_robot(ctx, image_from_target)
    if T is None:
        return None, None, MoveResult(False, message="no head frames: the target cannot be placed")
    q, msg = solve_ik(ctx.robot, T, ctx.q_cmd)
    if q is None:
        return T, None, MoveResult(False, message=msg)
    return T, q, None


def open_loop(ctx: ControlContext, image_from_target: np.ndarray, cfg: MoveConfig | None = None,
              correction=None, approach_axis: int | None = None):
    """IK on the nominal model and a smooth joint move (generator; returns MoveResult).
    `correction`: joint offsets added to the IK solution (the corrected strategy), or a
    function of the target pose in the robot frame giving them.
    `approach_axis`: for a contact robot, that joint stays `clearance_mm` short of the
    IK value (the caller then approaches with the force loop)."""
    cfg = cfg or MoveConfig()
    T, q, failed = yield from ik_at_target(ctx, image_from_target)
    if failed is not None:
        return failed
    if correction is not None:
        q = q + (correction(T) if callable(correction) else correction)
    goal = q.copy()
    if approach_axis is not None:
        goal[approach_axis] = max(ctx.robot.lower[approach_axis], q[approach_axis] - cfg.clearance_mm)
    goal = np.clip(goal, ctx.robot.lower, ctx.robot.upper)
    ok = yield from move_joints(ctx, goal, cfg.fraction, cfg.settle_s)
    return MoveResult(ok, q_goal=q, message="" if ok else "stopped during the move")


def measure_error(ctx: ControlContext, image_from_target: np.ndarray, space: TaskSpace, n: int):
    """Average n frames of the tool-to-target error (generator). Returns (mean rows, standard
    error per row, robot_from_tool mean, robot_from_target mean) or None."""
    frames = yield from wait_frames(ctx, n)
    if len(frames) < max(3, n // 3):
        return None
    tools, targets = zip(*(ctx.measured_tool_and_target(f, image_from_target) for f in frames))
    E = np.array([task_error(space.kind, Tt, Tm)[0] for Tm, Tt in zip(tools, targets)])
    return E.mean(axis=0), E.std(axis=0, ddof=1) / math.sqrt(len(E)), mean_pose(list(tools)), mean_pose(list(targets))


def closed_loop(ctx: ControlContext, image_from_target: np.ndarray, cfg: MoveConfig | None = None,
                space: TaskSpace | None = None, skip_open_loop: bool = False):
    """Open-loop move, then Eq. 30 iterations until the error is at the noise floor
    (generator; returns MoveResult)."""
    cfg = cfg or MoveConfig()
    robot = ctx.robot
    space = space or task_space(robot)
    res = MoveResult(True)
    if not skip_open_loop:
        res = yield from open_loop(ctx, image_from_target, cfg)
        if not res.ok:
            return res
    for it in range(cfg.max_iterations + 1):
        m = yield from measure_error(ctx, image_from_target, space, cfg.n_frames)
        if m is None:
            res.message = "tool marker not seen: closed loop not possible here"
            res.ok = False
            return res
        e, se, T_tool, T_target = m
        res.measured_error = e
        res.history.append((float(np.linalg.norm(e[:3] if space.kind != "tangential" else e[:2])),
                            math.degrees(float(np.linalg.norm(e[-3:] if space.kind != "beam" else e[3:])))))
        res.iterations = it
        if np.all(np.abs(e) <= cfg.floor_sigmas * se) or it == cfg.max_iterations:
            break
        # Eq. 30: q_d = K J^-1 dx + q, q the encoders' joints, J the nominal Jacobian there
        dq, _ = joint_step(robot, ctx.q, space, T_target, T_tool, cfg.gain)
        goal = np.clip(ctx.q_cmd + dq, robot.lower, robot.upper)
        if ctx.force_loop is not None:
            goal[ctx.force_loop.axis] = ctx.q_cmd[ctx.force_loop.axis]
        ok = yield from move_joints(ctx, goal, cfg.fraction, cfg.settle_s)
        if not ok:
            res.ok = False
            res.message = "stopped during the closed loop"
            return res
    res.q_goal = ctx.q_cmd.copy()
    return res


# --- force control on the approach joint ------------------------------------------------
@dataclass
class ForceConfig:
    axis: int = 3  # zorn2012 J4 (+: toward the head)
    reference_n: float = 4.0  # Zorn 2012 Sec. III: 3-5 N, a light pressure
    fast_mm_s: float = 5.0  # to `slow_from` (under the 6 mm/s J4 limit)
    approach_mm_s: float = 2.0  # slow approach until contact
    contact_n: float = 0.4  # filtered force that counts as contact
    gain_mm_s_per_n: float = 2.0  # K_f: J4 speed per newton of force error
    lost_n: float = 0.15  # below this for `lost_s` in force control: contact lost
    lost_s: float = 0.3
    retract_mm_s: float = 5.0
    retract_mm: float = 20.0  # how far back to retract when the contact is lost

    def __post_init__(self) -> None:
        if not 0 < self.reference_n < 7.0:
            raise ValueError(f"force reference {self.reference_n} N must be in (0, 7) N (the hard limit is 7 N)")


class ForceLoop:
    """Owns the approach joint while engaged (the room lets it overwrite that joint)."""

    def __init__(self, cfg: ForceConfig, slow_from: float, upper: float) -> None:
        self.cfg = cfg
        self.axis = cfg.axis
        self.slow_from = slow_from
        self.upper = upper
        self.state = "fast"
        self.t_contact: float | None = None
        self.t_low: float | None = None
        self.retract_to: float | None = None
        self.events: list[tuple[float, str]] = []

    def _set(self, t: float, s: str) -> None:
        self.state = s
        self.events.append((t, s))

    def update(self, ctx: ControlContext, q_desired_axis: float) -> float:
        c, dt, t = self.cfg, ctx.dt, ctx.t
        q = float(ctx.q_cmd[self.axis])
        f = ctx.force_n
        if self.state == "fast":
            if f >= c.contact_n:
                self._set(t, "force")
                self.t_contact = t
            elif q >= self.slow_from:
                self._set(t, "slow")
            return min(q + c.fast_mm_s * dt, self.upper)
        if self.state == "slow":
            if f >= c.contact_n:
                self._set(t, "force")
                self.t_contact = t
                return q
            return min(q + c.approach_mm_s * dt, self.upper)
        if self.state == "force":
            if f < c.lost_n:
                self.t_low = t if self.t_low is None else self.t_low
                if t - self.t_low >= c.lost_s:
                    self._set(t, "retract")
                    self.retract_to = q - c.retract_mm
                    return q
            else:
                self.t_low = None
            # toward the head never faster than the slow approach: if the head has gone, the
            # coil must not chase it before the loss is detected
            v = min(c.gain_mm_s_per_n * (c.reference_n - f), c.approach_mm_s)
            return min(q + v * dt, self.upper)
        if self.state == "retract":
            if q <= self.retract_to:
                self._set(t, "retracted")
                return q
            return q - c.retract_mm_s * dt
        return q  # retracted: hold


def approach(ctx: ControlContext, cfg: ForceConfig, planned: float, settle_s: float = 4.0, standoff_mm: float = 5.0):
    """Engage the force loop: fast to `planned - standoff_mm`, slow to contact, then force
    control for `settle_s` (generator; returns the loop, still engaged)."""
    loop = ForceLoop(cfg, planned - standoff_mm, ctx.robot.upper[cfg.axis])
    ctx.force_loop = loop
    t0 = ctx.t
    while loop.state in ("fast", "slow") and not ctx.stopped and ctx.t - t0 < 60.0:
        yield None
    if loop.state == "force":
        yield from hold(ctx, settle_s)
    return loop


def release(ctx: ControlContext, cfg: ForceConfig, back_mm: float):
    """Disengage the force loop and move the approach joint back by `back_mm`."""
    ctx.force_loop = None
    q = ctx.q_cmd.copy()
    q[cfg.axis] = max(ctx.robot.lower[cfg.axis], q[cfg.axis] - back_mm)
    yield from move_joints(ctx, q, 0.8, 0.05)


# --- corrections (Zorn 2012 Sec. VI-A2) -------------------------------------------------
class CorrectionTable:
    """Joint corrections identified in closed loop at known targets (robot frame), and their
    inverse-distance interpolation at new targets from the `k` nearest."""

    def __init__(self, k: int = 4) -> None:
        self.k = k
        self.points: list[np.ndarray] = []
        self.dq: list[np.ndarray] = []

    def add(self, robot_from_target: np.ndarray, dq: np.ndarray) -> None:
        self.points.append(np.asarray(robot_from_target, float)[:3, 3].copy())
        self.dq.append(np.asarray(dq, float).copy())

    def __len__(self) -> int:
        return len(self.points)

    def correction(self, robot_from_target: np.ndarray) -> np.ndarray:
        if not self.points:
            raise ValueError("no corrections identified yet: run the identification first")
        P = np.array(self.points)
        d = np.linalg.norm(P - np.asarray(robot_from_target)[:3, 3], axis=1)
        idx = np.argsort(d)[: self.k]
        if d[idx[0]] < 1e-6:
            return self.dq[idx[0]].copy()
        w = 1.0 / d[idx] ** 2
        return (w[:, None] * np.array([self.dq[i] for i in idx])).sum(axis=0) / w.sum()


def identify_correction(ctx: ControlContext, image_from_target: np.ndarray, cfg: MoveConfig, table: CorrectionTable,
                        space: TaskSpace | None = None):
    """Closed loop at a target without contact (the approach joint position-controlled);
    stores q_closed - q_ik (generator; returns MoveResult)."""
    T, q_ik, failed = yield from ik_at_target(ctx, image_from_target)
    if failed is not None:
        return failed
    res = yield from closed_loop(ctx, image_from_target, cfg, space)
    if res.ok and res.q_goal is not None:
        table.add(T, res.q_goal - q_ik)
    return res


def corrected(ctx: ControlContext, image_from_target: np.ndarray, table: CorrectionTable, cfg: MoveConfig | None = None,
              approach_axis: int | None = None):
    """Open loop with the interpolated correction (generator; returns MoveResult)."""
    return (yield from open_loop(ctx, image_from_target, cfg, correction=table.correction, approach_axis=approach_axis))


# --- head-motion compensation (Zorn 2012 Fig. 15) ---------------------------------------
HEAD_FILTERS = ("line", "kalman", "latest")


@dataclass
class TrackConfig:
    head_window_s: float = 0.5  # straight-line fit of the head over this window
    closed: bool = True  # integral correction from the tool marker when it is seen
    correction_frames: int = 30  # frames averaged per correction update
    # or (not None) every this long, over the frames sampled in it: the same averaging
    # whatever the tracker's rate (30 frames are 0.5 s at 60 Hz but 90 ms at 335 Hz)
    correction_window_s: float | None = None
    correction_gain: float = 0.7
    lam: float = 1e-3
    # how the head pose of a command is found: "line" (a straight line fitted over
    # head_window_s, evaluated now), "kalman" (the constant-velocity prediction from the
    # newest frame to the command's time: over the tracker's latency), "latest" (the newest
    # frame as it is: no prediction, the latency uncompensated)
    head_filter: str = "line"
    # "kalman": predict this much beyond the command's time too: the servos' lag, when it is
    # known (a PD servo trails a ramp by kd / kp), so the joints arrive where the head will be
    lookahead_s: float = 0.0
    # the correction learns only while the head is slower than this (mm/s, None: always):
    # while the head moves fast the tool-to-target error is the servos' lag, not the
    # calibration error the correction is for, and learning it would overshoot at the stop
    correct_below_mm_s: float | None = None

    def __post_init__(self) -> None:
        if self.head_filter not in HEAD_FILTERS:
            raise ValueError(f"head filter {self.head_filter!r}: use one of {', '.join(HEAD_FILTERS)}")


def track(ctx: ControlContext, image_from_target: np.ndarray, duration_s: float, cfg: TrackConfig | None = None,
          space: TaskSpace | None = None, correction: tuple[np.ndarray, np.ndarray] | None = None):
    """Keep the tool on a head-fixed target for `duration_s` while the head moves
    (generator; returns the final correction (dp, dw) in the robot frame)."""
    cfg = cfg or TrackConfig()
    robot = ctx.robot
    space = space or task_space(robot, contact=ctx.force_loop is not None)
    rot_space = TaskSpace("pose" if space.kind != "beam" else "beam", space.columns)
    cp, cw = (None, None) if correction is None else (np.array(correction[0], float), np.array(correction[1], float))
    seen = ctx.n_frames
    t0 = t_corr = ctx.t
    q = ctx.q_cmd.copy()
    floor = ctx.mount == "floor"
    lo, hi = robot.lower, robot.upper  # (properties that build arrays: once, not per cycle)
    mask = _column_mask(space.columns, robot.dof)  # (space and rot_space share the columns)
    codes = (_kind_code(rot_space.kind), _kind_code(space.kind))  # without, with the force loop
    lam = float(cfg.lam)
    Rc = None  # exp_so3(cw), recomputed when the correction changes
    target_at = ctx.robot_from_target_fn(image_from_target)
    hf = cfg.head_filter
    pred = ctx.enable_prediction() if hf == "kalman" or cfg.correct_below_mm_s is not None else None
    while ctx.t - t0 < duration_s:
        if ctx.stopped:
            return cp, cw
        if not floor:
            T_head = None
        elif hf == "line":
            T_head = ctx.head_pose(cfg.head_window_s)
        elif hf == "latest":
            T_head = ctx.head_latest()
        else:
            p = ctx.head_predicted(ctx.t + cfg.lookahead_s)
            T_head = None if p is None else p[0]
        if floor and T_head is None:
            yield None
            continue
        T = target_at(T_head)
        if cp is None:
            # start from where the tool is: the offset between the nominal model's pose of
            # the current joints and the target is what the closed loop before has learnt
            F = robot.fk(ctx.q_cmd)
            cp, cw = F[:3, 3] - T[:3, 3], log_so3(F[:3, :3] @ T[:3, :3].T)
        if Rc is None:
            Rc = exp_so3(cw)
        # x* = x0* + dx*: one Gauss-Newton step (Kim & Lee 2016 Eq. 30, gain 1) of the nominal
        # model from the last command toward the moved target (Rc T, + cp), within the limits
        Tm, J = robot.fk_jacobian(ctx.q_cmd)
        q = _track_kernel(J, T, Rc, cp, Tm, ctx.q_cmd, lo, hi, mask, lam, codes[ctx.force_loop is not None])
        win = cfg.correction_window_s
        due = (ctx.n_frames - seen >= cfg.correction_frames) if win is None else (ctx.t - t_corr >= win)
        if (cfg.closed and due and
                (pred is None or cfg.correct_below_mm_s is None or pred.speed_mm_s < cfg.correct_below_mm_s)):
            if win is None:
                k = min(cfg.correction_frames, len(ctx.frames))
                frames = [ctx.frames[-i] for i in range(k, 0, -1)]
            else:
                frames = ctx.frames_since(ctx.t - win)
                t_corr = ctx.t
            seen = ctx.n_frames
            if len(frames) < 3:  # the tool marker hidden: nothing to correct from
                yield q
                continue
            tools, targets = ctx.measured_tools_and_targets(frames, image_from_target)
            Tm, Tt = mean_pose(tools), mean_pose(targets)
            dp = Tt[:3, 3] - Tm[:3, 3]
            if ctx.force_loop is not None:  # the approach axis is the force loop's
                z = Tm[:3, 2]
                dp = dp - (dp @ z) * z
            cp = cp + cfg.correction_gain * dp
            dw = log_so3(Tt[:3, :3] @ Tm[:3, :3].T)
            if space.kind == "beam":  # the roll about the beam is free: never learnt (it would grow
                z = Tm[:3, 2]  # without bound, since no step turns it, and tilt the beam)
                dw = dw - (dw @ z) * z
            # composed, not added: a beam's cw holds its free roll, far from small, where the sum
            # of rotation vectors is not the rotation by dw and would tilt the beam
            Rc = exp_so3(cfg.correction_gain * dw) @ (Rc if Rc is not None else exp_so3(cw))
            cw = log_so3(Rc)
        yield q
    return cp, cw
