"""The hand-controller (master) of Najafi 2009, Ch. 3, and the operator who holds it.

The device has 4 DOF about a fixed centre of motion, one for each of the wrist's (Sec. 4.2,
Fig. 4-2: one-to-one position correspondence): yaw and pitch of the hand-grip inside a cone
of 70 deg vertex angle (Sec. 3.6, Appendix F: +-35 deg each), rotation about the grip axis
(+-30 deg, Appendix F) and a 32 mm slide along it, the only axis with force reflection
(Sec. 3.5). Joint order and units match the wrist: (yaw, pitch, roll) in rad, slide in mm,
slide 0 retracted, positive pushing toward the patient.

Grip orientation: `R = Rx(yaw) @ Ry(pitch) @ Rz(roll)`, the grip axis is R's z column
(pointing from the centre of motion toward the patient). Its tilt from the device's z axis
obeys cos(tilt) = cos(yaw) cos(pitch); the cone bounds the tilt.

Scripted operators stand in for the sonographer: `script(name)` gives the hand's intended
joint trajectory; `OperatorHand` couples the intended slide to the grip through a
spring-damper (the hand's impedance), so the reflected force really pushes the hand back
and a delayed force loop can go unstable, as it would with a person.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from stimnav.registration.frames import rx, ry, rz

YAW, PITCH, ROLL, SLIDE = 0, 1, 2, 3
DOF_NAMES = ("yaw", "pitch", "roll", "palpation")


@dataclass(frozen=True)
class HandController:
    """Workspace of the hand-controller (Appendix F, technical specifications)."""

    cone_vertex_deg: float = 70.0  # Sec. 3.6: cone with vertex angle as much as 70 deg
    roll_range_deg: float = 30.0  # +-30 deg
    slide_mm: float = 32.0  # Sec. 3.6: 32 mm sliding motion
    slide_mass_kg: float = 0.2  # moving mass felt along the slide (452 g moving elements in all)
    slide_damping_ns_mm: float = 0.002  # cable drive and friction

    @property
    def max_tilt(self) -> float:
        return math.radians(self.cone_vertex_deg / 2.0)

    @property
    def lower(self) -> np.ndarray:
        t, r = self.max_tilt, math.radians(self.roll_range_deg)
        return np.array([-t, -t, -r, 0.0])

    @property
    def upper(self) -> np.ndarray:
        t, r = self.max_tilt, math.radians(self.roll_range_deg)
        return np.array([t, t, r, self.slide_mm])

    def tilt(self, q: np.ndarray) -> float:
        c = math.cos(q[YAW]) * math.cos(q[PITCH])
        return math.acos(max(-1.0, min(1.0, c)))

    def clamp(self, q) -> np.ndarray:
        """The nearest reachable configuration: box limits, then the cone (scaling yaw and
        pitch together, so the grip keeps its direction of tilt)."""
        q = np.asarray(q, float)
        if q.shape != (4,) or not all(math.isfinite(v) for v in q):
            raise ValueError("a hand-controller configuration is 4 finite numbers (yaw, pitch, roll rad, slide mm)")
        t, r = self.max_tilt, math.radians(self.roll_range_deg)
        yaw, pitch = min(max(float(q[0]), -t), t), min(max(float(q[1]), -t), t)
        roll, slide = min(max(float(q[2]), -r), r), min(max(float(q[3]), 0.0), self.slide_mm)
        if math.cos(yaw) * math.cos(pitch) < math.cos(t):
            # bisection on a common scale of (yaw, pitch): the tilt grows monotonically with it
            lo, hi = 0.0, 1.0
            for _ in range(40):
                mid = 0.5 * (lo + hi)
                if math.cos(yaw * mid) * math.cos(pitch * mid) < math.cos(t):
                    hi = mid
                else:
                    lo = mid
            yaw, pitch = yaw * lo, pitch * lo
        return np.array([yaw, pitch, roll, slide])

    # --- the grip as a pose (for drawing and for the browser handle) --------------------
    @staticmethod
    def rotation(q: np.ndarray) -> np.ndarray:
        return rx(q[YAW]) @ ry(q[PITCH]) @ rz(q[ROLL])

    def centre_from_grip(self, q: np.ndarray, grip_length_mm: float = 60.0) -> np.ndarray:
        """Pose of the grip's tip: on the grip axis, `grip_length_mm + slide` from the centre."""
        T = np.eye(4)
        T[:3, :3] = self.rotation(q)
        T[:3, 3] = T[:3, 2] * (grip_length_mm + q[SLIDE])
        return T

    def from_pose(self, centre_from_grip: np.ndarray, grip_length_mm: float = 60.0) -> np.ndarray:
        """Project a free 6-DOF pose (e.g. a dragged handle) onto the device's 4 DOF: the
        grip axis from the rotation, roll about it, the slide from the distance along it."""
        T = np.asarray(centre_from_grip, float)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise ValueError("the handle pose must be a finite 4x4 matrix")
        u, _, vt = np.linalg.svd(T[:3, :3])
        R = u @ vt
        z = R[:, 2]
        pitch = math.asin(max(-1.0, min(1.0, z[0])))
        yaw = math.atan2(-z[1], z[2])
        R_rest = (rx(yaw) @ ry(pitch)).T @ R  # a pure Rz(roll) up to round-off
        roll = math.atan2(R_rest[1, 0], R_rest[0, 0])
        slide = float(np.dot(T[:3, 3], z)) - grip_length_mm
        return self.clamp(np.array([yaw, pitch, roll, slide]))


    def from_tip(self, tip_mm, roll: float = 0.0, grip_length_mm: float = 60.0) -> np.ndarray:
        """Joints from where the grip's tip is (centre frame) - how a hand moves a grip that
        pivots about a fixed centre: the direction gives yaw and pitch, the distance the
        slide; roll is given separately."""
        p = np.asarray(tip_mm, float)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ValueError("the grip tip must be three finite numbers (mm)")
        r = float(np.linalg.norm(p))
        if r < 1e-9:
            raise ValueError("the grip tip cannot sit on the centre of motion")
        z = p / r
        pitch = math.asin(max(-1.0, min(1.0, z[0])))
        yaw = math.atan2(-z[1], z[2])
        return self.clamp(np.array([yaw, pitch, roll, r - grip_length_mm]))


@dataclass
class OperatorHand:
    """The operator's hand on the slide: a spring-damper toward the intended slide position
    (hand stiffness and damping of a light grip; assumed values, the thesis gives none). The
    other three DOF follow the hand exactly (no force is reflected on them, Sec. 3.5)."""

    stiffness_n_mm: float = 0.6
    damping_ns_mm: float = 0.004

    def force(self, x_intent: float, v_intent: float, x: float, v: float) -> float:
        return self.stiffness_n_mm * (x_intent - x) + self.damping_ns_mm * (v_intent - v)


# --- scripted operators --------------------------------------------------------------------
# A script maps time (s) to the hand's intended (yaw, pitch, roll rad, slide mm), given the
# slide at which the probe touches the scalp (`contact_mm`), and lasts `duration_s`; each ends
# with a still hold so that stability and steady-state errors can be judged.

@dataclass(frozen=True)
class Script:
    name: str
    duration_s: float
    hold_s: float  # the final still period
    fn: Callable[[float], np.ndarray]

    def __call__(self, t: float) -> np.ndarray:
        return self.fn(min(max(t, 0.0), self.duration_s))


def _smooth(t: float, t0: float, t1: float) -> float:
    """0 before t0, 1 after t1, a cosine ramp between (smooth velocity for the hand)."""
    if t <= t0:
        return 0.0
    if t >= t1:
        return 1.0
    return 0.5 - 0.5 * math.cos(math.pi * (t - t0) / (t1 - t0))


def _window_sine(t: float, t0: float, t1: float, amp: float, cycles: float) -> float:
    if t <= t0 or t >= t1:
        return 0.0
    return amp * math.sin(2 * math.pi * cycles * (t - t0) / (t1 - t0))


def kidney_scan(contact_mm: float, speed: float = 1.0) -> Script:
    """As in the thesis' kidney examination (Figs. 4-7..4-11): approach and press 2.5 mm into
    the scalp, a pitch sweep (+-6 deg), a yaw sweep (+-6 deg), a rotation sweep (+-20 deg), a
    slow palpation (+-1 mm), hold. At speed 1 every motion stays within the najafi2009
    wrist's joint speed limits (5 deg/s yaw and pitch, 18 deg/s roll, 3.2 mm/s palpation), so
    the tracking error is the servo's and the link's, not the speed limiter's. `speed` > 1
    compresses time."""
    k = 1.0 / speed
    d = math.radians
    seg = [1.0, 2.0, 8.0, 8.0, 8.0, 4.0, 1.5]  # hold, press, pitch, yaw, roll, palpate, hold
    b = np.cumsum([0.0] + [s * k for s in seg])
    press = 2.5

    def fn(t: float) -> np.ndarray:
        slide = contact_mm - 1.0 + (1.0 + press) * _smooth(t, b[1], b[2])
        slide += _window_sine(t, b[5], b[6], 1.0, 1.0)
        pitch = _window_sine(t, b[2], b[3], d(6.0), 1.0)
        yaw = _window_sine(t, b[3], b[4], d(6.0), 1.0)
        roll = _window_sine(t, b[4], b[5], d(20.0), 1.0)
        return np.array([yaw, pitch, roll, slide])

    return Script("kidney-scan", float(b[-1]), seg[-1] * k, fn)


def step(contact_mm: float, speed: float = 1.0) -> Script:
    """Steps on every axis at 0.3 s (yaw +2, pitch -2, roll +5 deg, slide +1 mm, in free space
    5 mm above the scalp), held to the end: step responses like Figs. 2-12..2-15. The
    supervisor turns each step into a ramp at the joint's speed limit."""
    k = 1.0 / speed
    t0 = 0.3 * k
    base = np.array([0.0, 0.0, 0.0, contact_mm - 6.0])
    target = base + np.array([math.radians(2), math.radians(-2), math.radians(5), 1.0])

    def fn(t: float) -> np.ndarray:
        return target.copy() if t >= t0 else base.copy()

    return Script("step", 2.0 * k, 1.5 * k, fn)


def sinusoid(contact_mm: float, speed: float = 1.0) -> Script:
    """Pressed 1.5 mm into the scalp, one 4 s period of sines on every axis (yaw 3 deg, pitch
    1.5 deg at twice the rate, roll 10 deg, slide 0.5 mm: within the speed limits), then a hold."""
    k = 1.0 / speed
    t_press, t_end, t_hold = 1.5 * k, 5.5 * k, 1.5 * k
    w0 = 2 * math.pi / (4.0 * k)

    def fn(t: float) -> np.ndarray:
        s = contact_mm - 1.0 + 2.5 * _smooth(t, 0.2 * k, t_press)
        if t_press < t < t_end:
            w = w0 * (t - t_press)
            return np.array([math.radians(3) * math.sin(w), math.radians(1.5) * math.sin(2 * w),
                             math.radians(10) * math.sin(w), s + 0.5 * math.sin(w)])
        return np.array([0.0, 0.0, 0.0, s])

    return Script("sinusoid", t_end + t_hold, t_hold, fn)


def press(contact_mm: float, speed: float = 1.0) -> Script:
    """Straight down onto the scalp and hold 3 mm in (force reflection and stability)."""
    k = 1.0 / speed

    def fn(t: float) -> np.ndarray:
        return np.array([0.0, 0.0, 0.0, contact_mm - 1.0 + 4.0 * _smooth(t, 0.3 * k, 2.3 * k)])

    return Script("press", 4.5 * k, 2.0 * k, fn)


SCRIPTS: dict[str, Callable[..., Script]] = {
    "kidney-scan": kidney_scan,
    "step": step,
    "sinusoid": sinusoid,
    "press": press,
}


def script(name: str, contact_mm: float, speed: float = 1.0) -> Script:
    if name not in SCRIPTS:
        raise ValueError(f"unknown master script {name!r}: use one of {', '.join(SCRIPTS)}")
    if not (isinstance(speed, (int, float)) and math.isfinite(speed) and speed > 0):
        raise ValueError(f"script speed {speed!r} must be a positive number")
    return SCRIPTS[name](contact_mm, speed)
