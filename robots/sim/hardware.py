"""Simulated robot hardware: a "true" robot that differs from the controller's nominal model,
joints driven by 1 kHz digital PD servos, encoders, backlash, and a scalp contact read by a
noisy, low-pass filtered force sensor.

The error model (`ErrorModel`, seeded) perturbs each robot's geometry the way the robot says
(`Robot.perturbed`: Kim & Lee 2016's link angles alpha..eta and lengths d1, d2, psi; Zorn's
rho0; for an open chain in Pinocchio every joint placement by a small rotation (link-angle
error) and translation (link-length / axis-offset error)); its sizes per robot are the
robot's `hardware_errors`. On top of that: a joint zero offset per joint (encoder
zero vs the link's true zero), a base attachment error (the true base frame vs where the
controller's calibration puts it) and backlash (a play of width b between the motor, which
the encoder reads, and the link). Sizes by default are those of a carefully built
prototype: tenths of a degree and of a millimetre per parameter, a few millimetres and a
degree or more at the base (Kim & Lee 2016 name "kinematic robot modeling error,
registration error, and unstable base attachment", Sec. III-E; Zorn 2012 the
wrist's "manufacturing and assembly imperfections", Sec. VI-D).

Servo (`JointServos`, the one joint servo model: tele-op's wrist runs it too): per joint,
at the fixed 1 kHz rate, u = kp (r - q) - kd v (an acceleration), clipped to +-a_max (the
torque limit), less an external load and the Coulomb friction where the robot has them,
velocity clipped to +-v_max (the rate limit), integrated exactly over the 1 ms tick
(zero-order hold; friction sticks and breaks away within the tick). The setpoint r is the
last SafeCommand (zero-order hold between commands). The ticks between events are stepped
in a compiled loop (numba): a few ticks cost well under a microsecond. Gains: the robot's
own (`Robot.servo_gains`: najafi2009 its DC-motor PD servos with the thesis' gains and
friction, Najafi 2009 Figs. 2-12..2-15 and Table 2-1, `robots.models.najafi2009`), else a
critically damped 4-5 Hz loop without friction.

Contact: the tool's origin (coil centre, transducer face) below a skin surface given by
the caller (`PlaneSkin`: a local tangent plane in the image frame, or any object with
`depth(points_image)`) produces f = k * depth + c * d(depth)/dt along the skin normal
(k = 2 N/mm: a scalp with hair, a few N/mm), read along the tool z by a force sensor with
0.1 N noise and a first-order 1 Hz low-pass filter (Najafi 2009, Sec. 2.4 footnote: noise
amplitude 0.1 N, 1 Hz filter).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Protocol

import numpy as np
from numba import njit

from stimnav.robots.models.base import Robot, ServoGains
from stimnav.robots.models.registry import ROBOTS
from stimnav.registration.frames import exp_so3, make_pose
from stimnav.robots.control.supervisor import check_safe

DT = 1e-3  # the servo rate: 1 kHz


# --- the error model ------------------------------------------------------------------
@dataclass(frozen=True)
class ErrorModel:
    """Standard deviations of the seeded errors (each drawn N(0, sd), backlash exact)."""

    link_angle_deg: float = 0.3  # constructor link angles and joint-placement rotations
    link_length_mm: float = 0.3  # constructor lengths and joint-placement translations
    joint_offset_deg: float = 0.2  # revolute encoder zero offsets
    joint_offset_mm: float = 0.1  # prismatic encoder zero offsets
    base_mm: float = 2.0  # base attachment / tracker_from_robot calibration error (per axis)
    base_deg: float = 0.7  # (per axis)
    backlash_deg: float = 0.03  # full play width, revolute
    backlash_mm: float = 0.02  # full play width, prismatic
    encoder_deg: float = 0.005  # encoder resolution (motor side, after the gear)
    encoder_mm: float = 0.001

    def __post_init__(self) -> None:
        for k, v in self.__dict__.items():
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"error model {k} = {v!r} must be a finite number >= 0")

    def scaled(self, s: float) -> "ErrorModel":
        """Every geometric error times s (encoder resolution kept): s = 0 is a perfect robot."""
        return replace(self, **{k: v * s for k, v in self.__dict__.items() if not k.startswith("encoder")})


def default_errors(robot: Robot | str) -> ErrorModel:
    """The error sizes of a built prototype of `robot` (a Robot or a registered name): its
    `hardware_errors` trait over the ErrorModel defaults."""
    if isinstance(robot, str):
        if robot not in ROBOTS:
            return ErrorModel()
        robot = ROBOTS[robot]
    return ErrorModel(**robot.hardware_errors)


def _perturbed_pose(rng: np.random.Generator, mm: float, deg: float) -> np.ndarray:
    return make_pose(exp_so3(rng.normal(0.0, math.radians(deg), 3)), rng.normal(0.0, mm, 3))


def perturb_pose(T: np.ndarray, mm: float, deg: float, seed: int | np.random.Generator = 0) -> np.ndarray:
    """T composed with a seeded random rigid error (per-axis sd `mm`, `deg`), e.g. a
    registration that is off by about that much."""
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    return np.asarray(T, float) @ _perturbed_pose(rng, mm, deg)


def true_robot(nominal: Robot, errors: ErrorModel, rng: np.random.Generator) -> Robot:
    """A robot of the nominal's kind whose geometry carries the model errors (`Robot.perturbed`)."""
    return nominal.perturbed(rng, errors.link_angle_deg, errors.link_length_mm)


# --- servo gains ----------------------------------------------------------------------
def default_gains(robot: Robot) -> ServoGains:
    """The servos the robot was built with (`Robot.servo_gains`), else a critically damped
    4.5 Hz position loop."""
    g = robot.servo_gains()
    if g is not None:
        return g
    wn = 2.0 * math.pi * 4.5  # critically damped 4.5 Hz position loop
    n = robot.dof
    amax = np.array([8.0 if j.kind == "revolute" else 300.0 for j in robot.joints])  # rad/s^2, mm/s^2
    return ServoGains(np.full(n, wn * wn), np.full(n, 2.0 * wn), amax, 1.5 * robot.max_speed)


@njit(cache=True)
def _slide(v, f, c, h):
    """(v', dq) over h under the drive f and Coulomb friction c (accelerations), exact for a
    constant f: friction opposes sliding, holds a joint at rest while |f| <= c, and stops a
    moving joint without reversing it (it breaks away the other way only if |f| > c)."""
    if v == 0.0:
        if abs(f) <= c:
            return 0.0, 0.0
        a = f - math.copysign(c, f)
        return a * h, 0.5 * a * h * h
    a = f - math.copysign(c, v)
    vn = v + a * h
    if vn * v > 0.0:
        return vn, 0.5 * (v + vn) * h
    ts = -v / a  # it stops within the tick (a opposes v, so a != 0)
    dq = 0.5 * v * ts
    if abs(f) <= c:
        return 0.0, dq
    a = f - math.copysign(c, f)
    rest = h - ts
    return a * rest, dq + 0.5 * a * rest * rest


@njit(cache=True)
def _servo_ticks(q, v, r, n, kp, kd, a_max, v_max, coulomb, accel_per_load, load, h):
    """n ticks of the PD servos, in place on q and v; returns how many ticks a limit bound.
    Per tick and joint: u = kp (r - q) - kd v clipped to +-a_max, held over the tick; the
    joint accelerates by u - accel_per_load * load less the Coulomb friction; v' clipped to
    +-v_max. Without friction, v' = v + u h and q' = q + (v + v') h / 2 (exact for the held u
    when nothing clips)."""
    bound = 0
    for _ in range(n):
        hit = False
        for j in range(q.shape[0]):
            u = kp[j] * (r[j] - q[j]) - kd[j] * v[j]
            if u > a_max[j]:
                u = a_max[j]
                hit = True
            elif u < -a_max[j]:
                u = -a_max[j]
                hit = True
            f = u - accel_per_load[j] * load[j]
            if coulomb[j] == 0.0:
                vn = v[j] + f * h
                dq = 0.5 * (v[j] + vn) * h
            else:
                vn, dq = _slide(v[j], f, coulomb[j], h)
            if vn > v_max[j] or vn < -v_max[j]:
                vn = v_max[j] if vn > 0.0 else -v_max[j]
                dq = 0.5 * (v[j] + vn) * h
                hit = True
            q[j] += dq
            v[j] = vn
        if hit:
            bound += 1
    return bound


@njit(cache=True)
def _take_up_play(q_out, q, half):
    """Backlash, in place on the link side q_out: it stays within +-half of the motor q."""
    for j in range(q.shape[0]):
        lo, hi = q[j] - half[j], q[j] + half[j]
        if q_out[j] < lo:
            q_out[j] = lo
        elif q_out[j] > hi:
            q_out[j] = hi


@njit(cache=True)
def _quantised(q, res):
    out = np.empty_like(q)
    for j in range(q.shape[0]):
        out[j] = np.rint(q[j] / res[j]) * res[j]
    return out


class JointServos:
    """The one joint servo model (the simulated room's hardware and tele-op's wrist): n
    joints, state (q, v) of the motor side, setpoint r (held between commands), external
    `load` per joint (N or N mm, pushing back positive; held too). `advance` updates q and v
    in place; `step` is one tick of a loop that runs the servos itself (tele-op)."""

    def __init__(self, gains: ServoGains, q0: np.ndarray, dt: float = DT) -> None:
        self.g = gains
        self.dt = float(dt)
        self.q = np.array(q0, float)
        n = len(self.q)
        self.v = np.zeros(n)
        self.r = self.q.copy()
        self.load = np.zeros(n)
        self._kp, self._kd = np.array(gains.kp, float), np.array(gains.kd, float)
        self._amax, self._vmax = np.array(gains.a_max, float), np.array(gains.v_max, float)
        self._coulomb = np.zeros(n) if gains.coulomb is None else np.array(gains.coulomb, float)
        self._accel_per_load = np.zeros(n) if gains.accel_per_load is None else np.array(gains.accel_per_load, float)
        for name, x in (("kp", self._kp), ("kd", self._kd), ("a_max", self._amax), ("v_max", self._vmax),
                        ("coulomb", self._coulomb), ("accel_per_load", self._accel_per_load)):
            if x.shape != (n,):
                raise ValueError(f"servo {name} needs one value per joint ({n})")
        self.saturated_ticks = 0  # ticks in which a rate or torque limit bound

    def advance(self, n: int) -> None:
        if n > 0:
            r = self.r if type(self.r) is np.ndarray and self.r.dtype == np.float64 else np.asarray(self.r, float)
            if r is self.q:  # q is updated in place
                r = r.copy()
            self.saturated_ticks += _servo_ticks(self.q, self.v, r, int(n), self._kp, self._kd, self._amax,
                                                 self._vmax, self._coulomb, self._accel_per_load, self.load, self.dt)

    def step(self, r: np.ndarray, load: np.ndarray | None = None) -> np.ndarray:
        """One tick toward setpoint r under `load` (None: none); returns q."""
        self.r = r
        self.load[:] = 0.0 if load is None else load
        self.advance(1)
        return self.q


# --- contact ----------------------------------------------------------------------------
class Skin(Protocol):
    def depth(self, p_image: np.ndarray) -> tuple[float, np.ndarray]:
        """(depth of p below the skin in mm, > 0 inside; outward unit normal there)."""


@dataclass(frozen=True)
class PlaneSkin:
    """The scalp near a target as its tangent plane: a point and the outward normal (image mm)."""

    point_mm: np.ndarray
    normal: np.ndarray

    def __post_init__(self) -> None:
        n = np.asarray(self.normal, float)
        if n.shape != (3,) or not np.isfinite(n).all() or np.linalg.norm(n) < 1e-9:
            raise ValueError("skin plane normal must be a non-zero 3-vector")
        object.__setattr__(self, "normal", n / np.linalg.norm(n))
        object.__setattr__(self, "point_mm", np.asarray(self.point_mm, float))

    def depth(self, p_image):
        return _plane_depth(self.point_mm, self.normal, np.asarray(p_image, dtype=float)), self.normal


@njit(cache=True)
def _plane_depth(point, normal, p):
    return (point[0] - p[0]) * normal[0] + (point[1] - p[1]) * normal[1] + (point[2] - p[2]) * normal[2]


@dataclass
class ContactModel:
    stiffness_n_per_mm: float = 2.0
    damping_ns_per_mm: float = 0.05

    def force(self, depth_mm: float, rate_mm_s: float) -> float:
        if depth_mm <= 0:
            return 0.0
        return max(0.0, self.stiffness_n_per_mm * depth_mm + self.damping_ns_per_mm * rate_mm_s)


class ForceSensor:
    """A one-axis load cell: noise uniform within +-noise_n (the thesis' measured amplitude),
    then a first-order low-pass filter with cut-off `cutoff_hz` (Najafi 2009, Sec. 2.4
    footnote: 0.1 N, 1 Hz). The one force sensor model of the simulated room and of tele-op.

    `read(t, f)`: a reading at time t (the room's control cycles; the filter starts at the
    first reading). `sample(f)`: a reading of a loop that samples every `dt` (tele-op's
    1 kHz; the filter runs from `filtered`, 0 N at rest). `spikes`: (start_s, end_s, force_n)
    added faults, for fault injection (read only)."""

    def __init__(self, noise_n: float = 0.1, cutoff_hz: float = 1.0, seed: int | np.random.Generator = 0,
                 spikes: tuple[tuple[float, float, float], ...] = (), dt: float = DT) -> None:
        if not (noise_n >= 0 and cutoff_hz > 0 and dt > 0):
            raise ValueError("force sensor needs noise >= 0, cut-off > 0 Hz, dt > 0")
        self.noise_n = float(noise_n)
        self.cutoff_hz = float(cutoff_hz)
        self.dt = float(dt)
        self.rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
        self._own_rng = not isinstance(seed, np.random.Generator)
        self.spikes = tuple(spikes)
        self.filtered = 0.0
        self.raw = 0.0
        self._t: float | None = None
        self._u = np.empty(0)
        self._ui = 0
        self._a_dt, self._a = -1.0, 0.0
        self._a_fixed = 1.0 - math.exp(-2.0 * math.pi * self.cutoff_hz * self.dt)

    def _noisy(self, true_force_n: float) -> float:
        u = self._u
        if self._ui >= len(u):  # uniforms drawn in blocks: the same stream as one at a time
            # (a generator shared with other models: one at a time, to keep the interleaving)
            u = self._u = self.rng.random(256 if self._own_rng else 1)
            self._ui = 0
        raw = true_force_n + self.noise_n * (2.0 * u[self._ui] - 1.0)
        self._ui += 1
        return raw

    def read(self, t: float, true_force_n: float) -> float:
        """Sample at t; returns the filtered reading."""
        raw = self._noisy(true_force_n)
        for a, b, f in self.spikes:
            if a <= t < b:
                raw += f
        self.raw = raw
        if self._t is None:
            self.filtered = raw
        else:
            dt = t - self._t if t > self._t else 0.0
            if dt != self._a_dt:  # the sample interval is nearly always the control period
                self._a_dt, self._a = dt, 1.0 - math.exp(-2.0 * math.pi * self.cutoff_hz * dt)
            self.filtered += self._a * (raw - self.filtered)
        self._t = t
        return self.filtered

    def sample(self, true_force_n: float) -> float:
        """One reading of a loop that samples every `dt`; returns the filtered reading (the
        exact discretisation of 1 / (1 + s / wc) for a zero-order-held input)."""
        self.raw = raw = self._noisy(true_force_n)
        self.filtered += self._a_fixed * (raw - self.filtered)
        return self.filtered


# --- the simulated robot ----------------------------------------------------------------
class SimulatedRobot:
    """The hardware: true kinematics, servos, backlash, encoders. It accepts only
    SafeCommands (`apply`, via `check_safe`); `advance(ticks)` runs the 1 kHz servos."""

    def __init__(self, nominal: Robot, errors: ErrorModel | None = None, seed: int | np.random.Generator = 0,
                 gains: ServoGains | None = None, q0: np.ndarray | None = None) -> None:
        self.nominal = nominal
        self.errors = default_errors(nominal) if errors is None else errors
        rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
        e = self.errors
        self.true = true_robot(nominal, e, rng)
        scale = np.array([math.radians(e.joint_offset_deg) if j.kind == "revolute" else e.joint_offset_mm
                          for j in nominal.joints])
        self.offsets = rng.normal(0.0, 1.0, nominal.dof) * scale
        # the true base in the frame the controller's calibration gives it
        self.base_error = _perturbed_pose(rng, e.base_mm, e.base_deg)
        self.backlash = np.array([math.radians(e.backlash_deg) if j.kind == "revolute" else e.backlash_mm
                                  for j in nominal.joints])
        self._half_play = 0.5 * self.backlash
        self.encoder_res = np.array([math.radians(e.encoder_deg) if j.kind == "revolute" else e.encoder_mm
                                     for j in nominal.joints])
        q0 = nominal.home() if q0 is None else np.asarray(q0, float)
        self.servos = JointServos(default_gains(nominal) if gains is None else gains, q0)
        self.q_out = q0.copy()  # link side, after the play
        self.tick = 0
        self.commands = 0
        self._fk_tick = -1
        self._fk = np.eye(4)

    @property
    def t(self) -> float:
        return self.tick * DT

    def apply(self, cmd) -> None:
        """The joint layer's only input: a supervisor-issued SafeCommand."""
        self.servos.r = check_safe(cmd)  # a fresh read-only float64 array: no copy needed
        self.commands += 1

    def advance(self, ticks: int) -> None:
        if ticks <= 0:
            return
        self.servos.advance(ticks)
        self.tick += ticks
        # backlash: the link follows the motor only once the play is taken up (applied at
        # event times, 1-20 ms apart: reversals between two events are not resolved)
        _take_up_play(self.q_out, self.servos.q, self._half_play)

    def q_measured(self) -> np.ndarray:
        """Encoder reading (motor side, quantised)."""
        return _quantised(self.servos.q, self.encoder_res)

    def q_link(self) -> np.ndarray:
        """The links' true joint values (in the true model's convention)."""
        return self.q_out + self.offsets

    def robot_from_tool(self) -> np.ndarray:
        """True tool pose in the frame the calibration calls the robot base (base error included)."""
        return self.base_error @ self.true_base_from_tool()

    def true_base_from_tool(self) -> np.ndarray:
        """The true model's forward kinematics of the links' joints, from its own base (which
        sits at `base_error` in the calibrated base frame); cached per tick."""
        if self._fk_tick != self.tick:
            self._fk = self.true.fk(self.q_link())
            self._fk_tick = self.tick
        return self._fk
