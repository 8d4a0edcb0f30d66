"""What a controller may see: the control context, as a protocol a real robot bridge could
implement as well as the simulated room, and the estimates built from tracker frames.

A controller (`robots.control.controllers`) reads, every control cycle: the clock (`t`,
`dt`), the encoder joints `q`, the last command that reached the joints `q_cmd`, the
filtered force `force_n`, the tracker's frames (`frames`, `heads`, `n_frames`, the filtered
head pose), whether the supervisor has stopped the robot, the nominal model and, through
the calibration and the registration as the controller knows them, where the target is in
the robot frame. It writes one thing: `force_loop` (the force loop that owns the approach
joint while engaged). It never sees the true tool pose, the true head or the hardware.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Callable, Literal, NamedTuple, Protocol, Sequence

import numpy as np
from numba import njit

from stimnav.registration.frames import invert
from stimnav.robots.control.prediction import HeadPredictor, PredictorConfig
from stimnav.robots.models.base import Robot

class Frame(NamedTuple):
    """One tracker frame in which both the head and the tool marker were seen."""

    t: float
    tracker_from_head: np.ndarray
    tracker_from_tool: np.ndarray


class SupervisorView(Protocol):
    """The supervisor as a controller sees it: whether the robot is stopped."""

    @property
    def stopped(self) -> bool: ...


class ControlContext(Protocol):
    """What a controller sees and uses (joint values in internal units: rad, mm)."""

    robot: Robot  # the nominal model
    mount: Literal["floor", "head"]  # "head": worn, calibrated on the head marker
    t: float  # now, on the control clock (s)
    q: np.ndarray  # encoder joints
    q_cmd: np.ndarray  # the last command that reached the joints (read-only)
    force_n: float  # the filtered force along the tool axis (N)
    frames: Sequence[Frame]  # tracker frames with head and tool seen, oldest first
    heads: Sequence[tuple[float, np.ndarray]]  # (t, tracker_from_head), oldest first
    n_frames: int  # frames received so far
    last_tool_t: float
    force_loop: object | None  # a controllers.ForceLoop when engaged (owns its joint)

    @property
    def dt(self) -> float: ...  # the control period (s)

    @property
    def stopped(self) -> bool: ...  # the supervisor has stopped the robot

    def head_pose(self, window_s: float = 0.5) -> np.ndarray | None: ...

    def head_predicted(self, t: float) -> tuple[np.ndarray, float] | None: ...

    def head_latest(self) -> np.ndarray | None: ...

    def robot_from_tracker(self, tracker_from_head: np.ndarray | None = None) -> np.ndarray: ...

    def robot_from_image(self, tracker_from_head: np.ndarray | None) -> np.ndarray: ...

    def robot_from_target_fn(self, image_from_target: np.ndarray) -> Callable[[np.ndarray | None], np.ndarray]: ...

    def measured_tools_and_targets(self, frames: list[Frame], image_from_target: np.ndarray
                                   ) -> tuple[np.ndarray, np.ndarray]: ...

    def measured_tool_and_target(self, frame: Frame, image_from_target: np.ndarray
                                 ) -> tuple[np.ndarray, np.ndarray]: ...


_HBUF = 64  # head frames kept (1 s at 60 Hz: the filter's window is shorter)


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


class TrackedContext:
    """A `ControlContext` fed by its owner: the encoder joints, the filtered force and the
    tracker's frames go in (`add_head`, `frames`, `t`, `q`, `force_n`); the estimates come
    out through the calibration and the registration the controller was given. Nothing in it
    is simulated: the simulated room feeds one (`robots.sim.room`), a bridge to a real robot
    would feed one the same way. Joint values in internal units (rad, mm).

    calibration: tracker_from_robot (mount "floor") or head_from_robot (mount "head").
    image_from_head: the registration as the controller knows it (exact or perturbed).
    """

    def __init__(self, robot: Robot, supervisor: SupervisorView, control_period_s: float,
                 mount: Literal["floor", "head"], calibration: np.ndarray, image_from_head: np.ndarray,
                 q0: np.ndarray) -> None:
        if mount not in ("floor", "head"):
            raise ValueError(f"mount = {mount!r}: use 'floor' (fixed robot) or 'head' (worn robot)")
        self.robot = robot  # the nominal model: all the controller may use
        self.mount = mount
        self._supervisor = supervisor
        self._dt = float(control_period_s)
        robot_from_cal = invert(np.asarray(calibration, float))
        self._robot_from_tracker_cal = robot_from_cal if mount == "floor" else None
        self._robot_from_head_cal = robot_from_cal if mount == "head" else None
        self._head_from_image_reg = invert(np.asarray(image_from_head, float))
        self.t = 0.0
        self.q = np.array(q0, float)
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
        self.predictor: HeadPredictor | None = None  # `enable_prediction`: fed every head frame

    @property
    def image_from_head(self) -> np.ndarray:
        """The registration as the controller knows it (what a navigator shows through)."""
        return invert(self._head_from_image_reg)

    @property
    def dt(self) -> float:
        """The time since the last control cycle (the period, unless cycles follow frames)."""
        return self._dt

    @dt.setter
    def dt(self, value: float) -> None:
        self._dt = float(value)

    @property
    def stopped(self) -> bool:
        return self._supervisor.stopped

    # --- frames --------------------------------------------------------------------
    def frames_since(self, t0: float) -> list[Frame]:
        return [f for f in self.frames if f.t >= t0]

    def add_head(self, t: float, pose: np.ndarray) -> None:
        self.heads.append((t, pose))
        i = self._h_n % _HBUF
        self._h_t[i] = t
        self._h_T[i] = pose
        self._h_n += 1
        if self.predictor is not None:
            self.predictor.update(t, pose)

    def enable_prediction(self, config: PredictorConfig | None = None) -> HeadPredictor:
        """Keep a head predictor (`robots.control.prediction`) fed from now on."""
        if self.predictor is None:
            self.predictor = HeadPredictor(config)
        return self.predictor

    def head_predicted(self, t: float) -> tuple[np.ndarray, float] | None:
        """(tracker_from_head predicted at t, its 3-D position sigma in mm) from the head
        predictor over the latency of the newest frame; None without one or a frame."""
        return None if self.predictor is None else self.predictor.predict(t)

    def head_latest(self) -> np.ndarray | None:
        """The newest head frame as measured (no filter, no prediction)."""
        return self.heads[-1][1] if self.heads else None

    def head_pose(self, window_s: float = 0.5) -> np.ndarray | None:
        """tracker_from_head now: a straight-line fit over the last `window_s` of head frames,
        evaluated at the current time (so neither the tracker's latency nor the window lags a
        steady motion), rotation averaged over the window."""
        if self._h_n == 0:
            return None
        return _head_line_pose(self._h_t, self._h_T, self._h_n, float(window_s), float(self.t))

    # --- the controller's estimates of where things are -----------------------------
    def robot_from_tracker(self, tracker_from_head: np.ndarray | None = None) -> np.ndarray:
        r = self
        if r.mount == "floor":
            return r._robot_from_tracker_cal
        if tracker_from_head is None:
            raise ValueError("a worn robot's base is found through the head marker: give tracker_from_head")
        return r._robot_from_head_cal @ invert(tracker_from_head)

    def robot_from_image(self, tracker_from_head: np.ndarray | None) -> np.ndarray:
        """Where the controller believes an image point is in the robot frame."""
        r = self
        if r.mount == "head":
            return r._robot_from_head_cal @ r._head_from_image_reg
        if tracker_from_head is None:
            raise ValueError("no head frame yet: the target cannot be placed")
        return r._robot_from_tracker_cal @ tracker_from_head @ r._head_from_image_reg

    def robot_from_target_fn(self, image_from_target: np.ndarray) -> Callable[[np.ndarray | None], np.ndarray]:
        """`robot_from_image(tracker_from_head) @ image_from_target` as a function of
        tracker_from_head, with the fixed products done once (for a per-cycle loop)."""
        r = self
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
        r = self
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
