"""Najafi 2009 4-DOF remote-centre-of-motion ultrasound wrist (Sec. 2.3-2.4).

Two six-bar pantographs turn about input axes X_t = (c_alpha, 0, -s_alpha) and
Y_t = (0, c_alpha, -s_alpha) through the remote centre O; each pantograph is a plane through
its input axis, and the probe axis is where the two planes meet (Sec. 2.1, Fig. 2-1b). A
universal telescoping joint turns the probe about its axis; a second one drives a ball screw
that slides the probe along it (palpation, Sec. 2.2.2-2.2.4).

Frames (thesis Fig. 2-7): the robot frame is {X0 Y0 Z0}, origin at O, Z0 along the probe
at the home position, pointing from the wrist toward the patient. The tool frame is the
thesis's moving frame {Xm Ym Zm} at the probe tip: z along the probe axis into the head;
palpation r moves the tip along z (r = 0: the tip on the remote centre).

Joints (the probe's own DOFs, Table 2-1): yaw beta1, pitch beta2 (+-25 deg each), rotation
theta3 about the probe axis (+-90 deg), palpation r (32 mm stroke, here -16..16 mm).
Forward kinematics, Eq. 2.1-2.8: R = Rot(S, beta2) Rot(X0, beta1) Rot(Z, theta3), tip at
R (0, 0, r), with S (Eq. 2.4) the normal of pantograph 1's plane. As an open chain for
Pinocchio this is Rx(beta1) Rz(g) Ry(beta2) Rz(theta3 - g) Tz(r): a passive "closure" joint
g(beta1) = atan2(-s_alpha s_beta1, c_alpha) puts the pitch axis on S (S = Rx(beta1) Rz(g) Y0).

Motors (Sec. 2.3): theta1m = theta1 = atan(tan(beta1) / c_alpha) (Eq. 2.2), theta2m =
theta2 (pantograph 2's input angle), theta3m and theta4m through the universal telescoping
joints (Eq. 2.9-2.12, 2.14), r = n P theta4 / (2 pi) with n = 1, P = 4 mm (Eq. 2.13).

Checked numerically (tests/robots/models/test_najafi2009.py):
- Eq. 2.2 and Eq. 2.4 hold exactly for the two-plane geometry above.
- Eq. 2.6a as printed (OCR) does not: it projects pantograph 2's direction onto plane 1
  instead of intersecting the planes, and disagrees with the mechanism's own symmetry
  (at beta1 = 0 pantograph 2 must obey Eq. 2.2's law, tan theta2 = tan beta2 / c_alpha). For
  alpha = 20 deg, beta1 = 0, theta2 = 21 deg it gives beta2 = 22.2 deg; the plane
  intersection gives 19.8 deg. Both agree at alpha = 0. We use the exact closure:
  tan theta2 = z_x / (s_alpha z_y + c_alpha z_z) for probe direction z, which reduces to
  Eq. 2.2's form at beta1 = 0; `beta2_eq26` keeps the printed formula for comparison.
- Eq. 2.11 gives phi2 as the interior angle of triangle ORQ at R (obtuse); the lower
  universal joint's deflection is pi - phi2. Used literally, cos(phi2) < 0 would reverse the
  probe rotation (theta3 = -theta3m at psi = 0); we use the deflection, so theta3 = theta3m
  when the wrist is straight, as the coaxial shafts require.

alpha (not stated in the thesis): 20 deg. The thesis simulates "the full range of motions of
all motors, i.e. from [-35, -35, -90, -90] to [35, 35, 90, 90] deg" (Fig. 2-9) for the
+-25 deg yaw/pitch of Table 2-1. With the two-plane closure, the +-25 deg box needs motor
angles up to 35.05 deg at alpha = 20 deg (exactly 35 deg at alpha = 19.92 deg); the corners
(+-25, +-25) set the bound, the single axes need only 26.4 deg. The other reading, Eq. 2.2
alone mapping 25 deg to 35 deg (alpha = 48.2 deg), would need 77 deg at the corners, the
probe line coming within 22 deg of an input axis, where that pantograph folds flat (the
singularity of Sec. 2.3); at alpha = 20 deg the closest approach is 47 deg. alpha = 20 deg puts the input shafts (192 mm footprint) 35 mm above O,
the remote centre "outside the wrist mechanism" (Sec. 2.1).

The positioning stage (the thesis's 3-DOF SCARA) is modelled as an XYZ carriage that is
not one of the robot's joints: it sets `head_from_robot` so that O sits on the scalp entry
point (`place_rcm_at`), with the wrist's mounting rotation fixed. Every reachable tool pose
then has its z axis through O; `ik` answers out_of_reach otherwise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from stimnav.registration.frames import rx, rz
from stimnav.robots.models import urdf_draw as ud
from stimnav.robots.models.base import IKResult, IKStatus, Joint, Robot, ServoGains, perturb_placements, pose_from_point_axis

# alpha: the +-25 deg yaw/pitch box fits the +-35 deg motor range of Fig. 2-9 (module notes)
ALPHA_DEG_DEFAULT = 20.0

# PD gains of the motor servos, Figs. 2-12..2-15: volts of motor command per unit of error
# in that DOF, and per unit/s of its rate.
PD_GAINS = {
    "yaw": {"kp_V_per_deg": 1.4, "kv_Vs_per_deg": 0.06},  # Fig. 2-12
    "pitch": {"kp_V_per_deg": 1.4, "kv_Vs_per_deg": 0.06},  # Fig. 2-13
    "palpation": {"kp_V_per_mm": 0.8, "kv_Vs_per_mm": 0.03},  # Fig. 2-14
    "roll": {"kp_V_per_deg": 0.3, "kv_Vs_per_deg": 0.03},  # Fig. 2-15 (rotation about the probe axis)
}

# Table 2-1 (range, motor, gear ratio, rated torque / force) and Sec. 2.4 (encoders).
ACTUATORS = {
    "yaw": {"motor": "Maxon RE 36", "gear_ratio": 111.0, "torque_mNm": 88.5},
    "pitch": {"motor": "Maxon RE 36", "gear_ratio": 111.0, "torque_mNm": 88.5},
    "roll": {"motor": "Maxon RE 25", "gear_ratio": 84.0, "torque_mNm": 29.3},
    "palpation": {"motor": "Maxon RE 25", "gear_ratio": 84.0, "force_N": 24.0},
}
ENCODER_COUNTS_PER_REV = 2000

# Default RCM: Colin27's scalp straight above the head centre (0, -18, 18) (image mm).
COLIN27_VERTEX_MM = (0.0, -18.0, 103.7)
# Default mount: the wrist above the head, Z0 pointing down (x right, y posterior).
MOUNT_DOWN = np.diag([1.0, -1.0, -1.0])


def _rot(u: np.ndarray, t: float) -> np.ndarray:
    """Rotation about unit axis u (Rodrigues; the matrix of Eq. 2.5)."""
    x, y, z = u
    c, s, v = math.cos(t), math.sin(t), 1.0 - math.cos(t)
    return np.array([
        [x * x * v + c, x * y * v - z * s, x * z * v + y * s],
        [x * y * v + z * s, y * y * v + c, y * z * v - x * s],
        [x * z * v - y * s, y * z * v + x * s, z * z * v + c],
    ])


def _cross(a, b) -> np.ndarray:
    """3-vector cross product (np.cross costs ~10x more for single vectors)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def _det3(R) -> float:
    return float(R[0] @ _cross(R[1], R[2]))


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def _ujoint(x: float, ratio_sin: float, ratio_cos: float) -> float:
    """Unwrapped atan2(ratio_sin sin x, ratio_cos cos x): the universal-joint law
    tan(y) = tan(x) ratio_sin / ratio_cos for any number of turns (Eq. 2.9, 2.14)."""
    return x + _wrap(math.atan2(ratio_sin * math.sin(x), ratio_cos * math.cos(x)) - x)


def beta2_eq26(beta1: float, theta2: float, alpha: float) -> float:
    """Eq. 2.6a-b exactly as printed (for comparison only; see the module notes)."""
    ca, sa = math.cos(alpha), math.sin(alpha)
    D = math.sqrt(1.0 - sa * sa * math.cos(beta1) ** 2)
    sx, sy, sz = sa * math.sin(beta1) / D, ca * math.cos(beta1) / D, ca * math.sin(beta1) / D
    num = ca * math.sin(theta2) - sa * ca * math.cos(theta2)
    den = sy * sa * math.sin(theta2) - sa * math.cos(theta2) * (sz * ca + sx * sa) + sy * math.cos(theta2) * ca**2
    ceta = math.sin(beta1) * (sx * sa + sz * ca) + sy * math.cos(beta1) * ca
    return math.atan(num / den) + math.acos(max(-1.0, min(1.0, ceta)))


# --- the joint servos (Sec. 2.4, Figs. 2-12..2-15; Sec. 4.2-4.3) ------------------------
# Each power train is a brushed DC motor behind an LSC current amplifier (the controller's
# voltage commands torque), driven at 1 kHz by the PD law
#     V = Kp (q_d - q) - Kv dq/dt,   |V| <= 10 V (the Q8 board's D/A range, Sec. 4.2),
# with the gains of `PD_GAINS`. The thesis gives no plant model, so each joint is
#     J q'' = g V - friction(q') - load
# (no viscous term: the thesis gives none, and a current amplifier cancels the back-EMF's
# braking). The torque (force) per volt g is Table 2-1's continuous motor torque x gear
# ratio at 10 V (yaw/pitch 88.5 mNm x 111, rotation 29.3 mNm x 84, palpation the measured
# 24 N). The inertia J is
# chosen so the thesis' gains give a damping ratio of 0.7 (where tuning "P for steady-state
# error, then D for the transient" lands); the resulting 0.07, 0.07, 0.02 kg m^2 and 1.4 kg
# are the order of the wrist's measured inertia matrix (Sec. 2.4: 0.04-0.08 kg m^2) and its
# 2.5 kg moving mass. Coulomb friction leaves the steady-state error the thesis notes
# (Sec. 4.3): about 0.1 deg / 0.1 mm. This is the wrist's one servo model: the simulated
# room (`servo_gains`) and tele-op (`robots.teleop.loop`) both run it in
# `robots.sim.hardware.JointServos`.
SERVO_VOLTS = 10.0
SERVO_ZETA = 0.7
# Coulomb friction as a fraction of the 10 V output: 0.4-0.9 % leaves ~0.05-0.17 deg / mm.
SERVO_FRICTION = {"yaw": 0.009, "pitch": 0.009, "roll": 0.005, "palpation": 0.004}


@dataclass(frozen=True)
class JointServoParams:
    """One joint's PD servo and plant in the thesis' units, converted to internal ones (rad
    or mm): kp [V/unit], kv [V s/unit], gain [N mm or N per V], inertia [kg mm^2 or kg],
    coulomb [N mm or N], v_max [V]."""

    kp: float
    kv: float
    gain: float
    inertia: float
    coulomb: float
    v_max: float = SERVO_VOLTS

    @property
    def accel_per_volt(self) -> float:
        # N mm / (kg mm^2) = 1e3 rad/s^2 and N / kg = 1e3 mm/s^2: the same factor for both kinds
        return 1000.0 * self.gain / self.inertia

    def natural_frequency(self) -> float:
        return math.sqrt(self.accel_per_volt * self.kp)

    def damping_ratio(self) -> float:
        return self.accel_per_volt * self.kv / (2.0 * self.natural_frequency())


def _thesis_servo(joint: str, zeta: float = SERVO_ZETA) -> JointServoParams:
    """A joint's servo from the thesis' tables: the PD gains (Figs. 2-12..2-15) and the
    actuator's output at 10 V (Table 2-1); the inertia that gives damping ratio `zeta`."""
    g, a = PD_GAINS[joint], ACTUATORS[joint]
    if "force_N" in a:
        kp, kv, out_10v = g["kp_V_per_mm"], g["kv_Vs_per_mm"], a["force_N"]
    else:
        deg = math.pi / 180.0
        kp, kv, out_10v = g["kp_V_per_deg"] / deg, g["kv_Vs_per_deg"] / deg, a["torque_mNm"] * a["gear_ratio"]
    gain = out_10v / SERVO_VOLTS
    # zeta = b kv / (2 sqrt(b kp)) with b = 1000 g / J  =>  b = (2 zeta)^2 kp / kv^2
    b = (2.0 * zeta) ** 2 * kp / kv**2
    return JointServoParams(kp, kv, gain, 1000.0 * gain / b, coulomb=SERVO_FRICTION[joint] * out_10v)


THESIS_SERVOS: dict[str, JointServoParams] = {j: _thesis_servo(j) for j in ("yaw", "pitch", "roll", "palpation")}


def najafi_gains(robot: Robot) -> ServoGains:
    """The wrist's servos (`THESIS_SERVOS`) as the accelerations the servo model integrates.
    No rate limit but the 10 V drive's: the motors' no-load speeds (thousands of rpm behind
    the 84:1 and 111:1 gears) lie far above the probe speeds the supervisor lets through."""
    ps = [THESIS_SERVOS[j.name] for j in robot.joints]
    b = np.array([p.accel_per_volt for p in ps])
    return ServoGains(
        kp=b * [p.kp for p in ps], kd=b * [p.kv for p in ps], a_max=b * [p.v_max for p in ps],
        v_max=np.full(robot.dof, np.inf), coulomb=np.array([1000.0 * p.coulomb / p.inertia for p in ps]),
        accel_per_load=np.array([1000.0 / p.inertia for p in ps]))


class Najafi2009(Robot):
    name = "najafi2009"
    mount_rule = "rcm-on-entry"  # planning.placement.mounting
    mount_needs = ("entry_mm",)
    title = "Najafi 2009 4-DOF RCM parallel ultrasound wrist"
    task = "pose"
    tool = "transducer"
    teleoperated = True  # driven from the hand-controller (Ch. 3-4, robots.teleop)
    closed_loop_unavailable = ("a 4-DOF remote-centre wrist: the tracker closed loop cannot correct a pose off its "
                               "remote centre")

    def __init__(
        self,
        head_from_robot: np.ndarray | None = None,
        *,
        alpha_deg: float = ALPHA_DEG_DEFAULT,
        OR_mm: float = 420.0,
        OQ_mm: float = 688.0,
        screw_pitch_mm: float = 4.0,
        screw_starts: int = 1,
        palpation_mm: tuple[float, float] = (-16.0, 16.0),
        rcm_tol_mm: float = 1e-6,
    ) -> None:
        if head_from_robot is None:
            head_from_robot = self.carriage_placement(COLIN27_VERTEX_MM)
        super().__init__(head_from_robot)
        if not (0.0 <= alpha_deg < 90.0):
            raise ValueError("alpha_deg must be in [0, 90) degrees")
        if not (0.0 < OR_mm < OQ_mm):
            raise ValueError("need 0 < OR_mm < OQ_mm (Sec. 2.3: OR is designed shorter than OQ)")
        if not (screw_pitch_mm > 0 and screw_starts >= 1):
            raise ValueError("the ball screw needs a positive pitch and at least one start")
        self.alpha = math.radians(alpha_deg)
        self.OR, self.OQ = float(OR_mm), float(OQ_mm)
        self.pitch_mm, self.starts = float(screw_pitch_mm), int(screw_starts)
        self.rcm_tol = float(rcm_tol_mm)
        self.joints = [
            # Ranges: Table 2-1. Speeds: the probe's maximum velocities during examination
            # (abstract and Sec. 5.1: pitch 27, yaw 32, rotation 68 deg/s, palpation 3 mm/s).
            Joint("yaw", "revolute", -25.0, 25.0, 32.0),
            Joint("pitch", "revolute", -25.0, 25.0, 27.0),
            Joint("roll", "revolute", -90.0, 90.0, 68.0),
            Joint("palpation", "prismatic", float(palpation_mm[0]), float(palpation_mm[1]), 3.0),
        ]
        self._lo, self._hi = self.lower, self.upper
        ca, sa = math.cos(self.alpha), math.sin(self.alpha)
        self.X_t = np.array([ca, 0.0, -sa])  # pantograph 1 input axis
        self.Y_t = np.array([0.0, ca, -sa])  # pantograph 2 input axis
        self._urdf = self._build_urdf()
        self.model = pin.buildModelFromXML(self._urdf)
        self.data = self.model.createData()
        self._tool_id = self.model.getFrameId("probe")
        self._link_ids = {
            f.name: i for i, f in enumerate(self.model.frames) if f.type == pin.FrameType.BODY
        }

    # --- placement by the XYZ carriage ------------------------------------------------------
    @staticmethod
    def carriage_placement(entry_point_mm, mount_rotation: np.ndarray | None = None) -> np.ndarray:
        """head_from_robot putting the remote centre O on `entry_point_mm` (head frame), with
        the wrist mounted at `mount_rotation` (default: above the head, Z0 pointing down)."""
        e = np.asarray(entry_point_mm, float)
        if e.shape != (3,) or not np.all(np.isfinite(e)):
            raise ValueError("the entry point must be three finite numbers (x, y, z in mm)")
        R = MOUNT_DOWN if mount_rotation is None else np.asarray(mount_rotation, float)
        if R.shape != (3, 3) or np.abs(R.T @ R - np.eye(3)).max() > 1e-6 or np.linalg.det(R) < 0:
            raise ValueError("mount_rotation must be a 3x3 rotation matrix")
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, e
        return T

    def place_rcm_at(self, entry_point_mm) -> None:
        """Drive the XYZ carriage so O sits on the entry point; the mounting rotation stays."""
        self.head_from_robot = self.carriage_placement(entry_point_mm, self.head_from_robot[:3, :3])

    # --- traits -------------------------------------------------------------------------
    def servo_gains(self) -> ServoGains:
        return najafi_gains(self)

    def perturbed(self, rng: np.random.Generator, link_angle_deg: float, link_length_mm: float) -> "Najafi2009":
        """alpha tilts both input axes (an assembly angle; the pantograph arms set no pose),
        then every joint placement (`Robot.perturbed`)."""
        true = Najafi2009(self.head_from_robot, alpha_deg=self.params["alpha_deg"] + rng.normal(0.0, link_angle_deg),
                          OR_mm=self.OR, OQ_mm=self.OQ)
        return perturb_placements(true, rng, link_angle_deg, link_length_mm)

    def aim_at_plan(self, image_from_tools, contacts):
        """The wrist's tool is the probe tip on the skin: aim it at each pose's skin entry
        along the beam, the remote centre at the first entry, the wrist along its beam."""
        poses = [np.array(T, float) for T in image_from_tools]
        for T, (c, _) in zip(poses, contacts):
            T[:3, 3] = c
        self.head_from_robot = self.carriage_placement(contacts[0][0], poses[0][:3, :3])
        return poses

    # --- description ----------------------------------------------------------------------
    @property
    def params(self) -> dict[str, float]:
        return {
            "alpha_deg": math.degrees(self.alpha),
            "OR_mm": self.OR,
            "OQ_mm": self.OQ,
            "P_mm": self.pitch_mm,
            "n": float(self.starts),
            "palpation_stroke_mm": self.joints[3].upper - self.joints[3].lower,
        }

    def urdf(self) -> str:
        return self._urdf

    def urdf_configuration(self, q: np.ndarray) -> dict[str, float]:
        q = self._q(q)
        g = self.closure(q[0])
        return {"yaw": q[0], "yaw_closure": g, "pitch": q[1], "roll": q[2] - g, "palpation": q[3]}

    def _build_urdf(self) -> str:
        x, y, z = np.eye(3)
        b = 96.0 / math.cos(self.alpha)  # input shafts at the 192 mm footprint's edge
        hb = b * math.sin(self.alpha)
        lo, hi = self._lo, self._hi
        gmax = abs(self.closure(math.radians(25.0))) + 0.05
        base = (
            ud.arc(100, x, y, 0.0, 2 * math.pi, 10, 12, 16, "dark", centre=(0, 0, -hb))  # circular frame
            + ud.box((90, 90, -(hb + self.OQ) / 2), (12, 12, self.OQ - hb), material="dark")
            + ud.box((-90, -90, -(hb + self.OQ) / 2), (12, 12, self.OQ - hb), material="dark")
            + ud.box((0, 0, -self.OQ - 30), (192, 192, 60), material="dark")  # actuator housing
            + ud.rod(0.7 * b * self.X_t, 1.1 * b * self.X_t, 10, "blue")  # pantograph input shafts
            + ud.rod(0.7 * b * self.Y_t, 1.1 * b * self.Y_t, 10, "blue")
        )
        body = [
            ud.link("base", base),
            ud.link("yaw_link"),
            ud.link("closure_link"),
            # end links of the pantographs carrying the combinatory module, down to joint R
            ud.link("pitch_link", ud.cylinder((0, 0, -self.OR + 130), 28, 260, material="blue")
                    + ud.cylinder((0, 0, -self.OR), 18, 30, material="dark")),
            ud.link("probe_mount"),
            # the probe: tip at the frame origin, body behind it, a cable stub showing its roll
            ud.link("probe", ud.cylinder((0, 0, -60), 20, 120, material="orange")
                    + ud.box((26, 0, -90), (12, 10, 30), material="orange")),
            ud.joint("yaw", "revolute", "base", "yaw_link", axis=x, lower=lo[0], upper=hi[0]),
            ud.joint("yaw_closure", "revolute", "yaw_link", "closure_link", axis=z, lower=-gmax, upper=gmax),
            ud.joint("pitch", "revolute", "closure_link", "pitch_link", axis=y, lower=lo[1], upper=hi[1]),
            ud.joint("roll", "revolute", "pitch_link", "probe_mount", axis=z, lower=lo[2] - gmax, upper=hi[2] + gmax),
            ud.joint("palpation", "prismatic", "probe_mount", "probe", axis=z, lower=lo[3], upper=hi[3]),
        ]
        return ud.robot("najafi2009", "".join(body))

    # --- kinematics -------------------------------------------------------------------------
    def _q(self, q) -> np.ndarray:
        q = np.asarray(q, float)
        if q.shape != (4,):
            raise ValueError(f"najafi2009 has 4 joints (yaw, pitch, roll, palpation); got {q.size} values")
        return q

    def closure(self, beta1: float) -> float:
        """The passive angle g(beta1) that puts the open chain's pitch axis on S (Eq. 2.4)."""
        return math.atan2(-math.sin(self.alpha) * math.sin(beta1), math.cos(self.alpha))

    def _closure_rate(self, beta1: float) -> float:
        ta = math.tan(self.alpha)
        s = ta * math.sin(beta1)
        return -ta * math.cos(beta1) / (1.0 + s * s)

    def _pin_q(self, q: np.ndarray) -> np.ndarray:
        g = self.closure(q[0])
        return np.array([q[0], g, q[1], q[2] - g, q[3]])

    def fk(self, q: np.ndarray) -> np.ndarray:
        q = self._q(q)
        # joints, then only the tool frame (not every frame): a fresh 4x4 each call
        pin.forwardKinematics(self.model, self.data, self._pin_q(q))
        return pin.updateFramePlacement(self.model, self.data, self._tool_id).homogeneous

    def fk_links(self, q: np.ndarray) -> dict[str, np.ndarray]:
        q = self._q(q)
        pin.framesForwardKinematics(self.model, self.data, self._pin_q(q))
        return {name: self.data.oMf[i].homogeneous.copy() for name, i in self._link_ids.items()}

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        q = self._q(q)
        J = pin.computeFrameJacobian(self.model, self.data, self._pin_q(q), self._tool_id, pin.LOCAL_WORLD_ALIGNED)
        return self._actuated_jacobian(J, q)

    def fk_jacobian(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(robot_from_tool, 6x4 Jacobian) in one pass: the Jacobian's forward pass has
        already placed the joints, only the tool frame is left to update."""
        q = self._q(q)
        J = pin.computeFrameJacobian(self.model, self.data, self._pin_q(q), self._tool_id, pin.LOCAL_WORLD_ALIGNED)
        T = pin.updateFramePlacement(self.model, self.data, self._tool_id).homogeneous
        return T, self._actuated_jacobian(J, q)

    def _actuated_jacobian(self, J: np.ndarray, q: np.ndarray) -> np.ndarray:
        dg = self._closure_rate(q[0])
        # chain rule through the closure: d(pinocchio q)/d(q)
        E = np.array([[1, 0, 0, 0], [dg, 0, 0, 0], [0, 1, 0, 0], [-dg, 0, 1, 0], [0, 0, 0, 1]], float)
        return J @ E

    def S_axis(self, beta1: float) -> np.ndarray:
        """Eq. 2.4: the normal of pantograph 1's plane, about which beta2 turns the probe."""
        ca, sa = math.cos(self.alpha), math.sin(self.alpha)
        D = math.sqrt(1.0 - sa * sa * math.cos(beta1) ** 2)
        return np.array([sa * math.sin(beta1), ca * math.cos(beta1), ca * math.sin(beta1)]) / D

    def fk_thesis(self, q: np.ndarray) -> np.ndarray:
        """Eq. 2.1-2.8 evaluated directly (no Pinocchio), for checks."""
        b1, b2, t3, r = self._q(q)
        R = _rot(self.S_axis(b1), b2) @ rx(b1) @ rz(t3)  # Eq. 2.7
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, R @ np.array([0.0, 0.0, r])  # Eq. 2.8
        return T

    # --- motor space ------------------------------------------------------------------------
    def plane_normals(self, theta1: float, theta2: float) -> tuple[np.ndarray, np.ndarray]:
        """Unit normals of the two pantograph planes at input angles theta1, theta2."""
        ca, sa = math.cos(self.alpha), math.sin(self.alpha)
        n1 = np.array([sa * math.sin(theta1), math.cos(theta1), ca * math.sin(theta1)])  # Rot(X_t, theta1) Y0
        n2 = np.array([math.cos(theta2), -sa * math.sin(theta2), -ca * math.sin(theta2)])  # Rot(Y_t, theta2) X0
        return n1, n2

    def _ujoint_angles(self, cos_psi: float) -> tuple[float, float]:
        """cos of the upper (phi1, Eq. 2.10) and lower (pi - phi2, Eq. 2.11) universal-joint
        deflections for a probe tilted psi from Z0 (Eq. 2.12: cos psi = z . Z0)."""
        sin_psi = math.sqrt(max(0.0, 1.0 - cos_psi * cos_psi))
        QR = math.sqrt(self.OR**2 + self.OQ**2 - 2.0 * self.OR * self.OQ * cos_psi)
        s1, s2 = sin_psi * self.OR / QR, sin_psi * self.OQ / QR
        return math.sqrt(1.0 - s1 * s1), math.sqrt(max(0.0, 1.0 - s2 * s2))

    def motors_from_joints(self, q: np.ndarray) -> np.ndarray:
        """Motor angles (theta1m, theta2m, theta3m, theta4m), rad, for joints q."""
        b1, b2, t3, r = self._q(q)
        ca, sa = math.cos(self.alpha), math.sin(self.alpha)
        z = _rot(self.S_axis(b1), b2) @ np.array([0.0, -math.sin(b1), math.cos(b1)])
        th1 = math.atan2(math.sin(b1), ca * math.cos(b1))  # Eq. 2.2
        th2 = math.atan2(z[0], sa * z[1] + ca * z[2])  # z in pantograph 2's plane
        c1, c2 = self._ujoint_angles(z[2])
        th3m = math.atan2(math.sin(t3) * c2, math.cos(t3) * c1)  # Eq. 2.9 inverted
        th4 = 2.0 * math.pi * r / (self.starts * self.pitch_mm)  # Eq. 2.13 inverted
        th4m = _ujoint(th4, c2, c1)  # Eq. 2.14 inverted
        return np.array([th1, th2, th3m, th4m])

    def joints_from_motors(self, m) -> np.ndarray:
        """Joints (yaw, pitch, roll, palpation) for motor angles m (rad)."""
        m = np.asarray(m, float)
        if m.shape != (4,) or not np.all(np.isfinite(m)):
            raise ValueError("najafi2009 has 4 motors; give 4 finite angles")
        th1, th2, th3m, th4m = m
        ca = math.cos(self.alpha)
        b1 = math.atan2(ca * math.sin(th1), math.cos(th1))  # Eq. 2.2
        n1, n2 = self.plane_normals(th1, th2)
        z = _cross(n1, n2)
        z /= math.sqrt(float(z @ z))
        if z[2] < 0:
            z = -z
        Z1 = np.array([0.0, -math.sin(b1), math.cos(b1)])  # Eq. 2.1 applied to Z0
        b2 = math.atan2(float(z @ _cross(n1, Z1)), float(z @ Z1))  # z = Rot(S, b2) Z1, S = n1
        c1, c2 = self._ujoint_angles(z[2])
        t3 = math.atan2(math.sin(th3m) * c1, math.cos(th3m) * c2)  # Eq. 2.9
        th4 = _ujoint(th4m, c1, c2)  # Eq. 2.14
        r = self.starts * self.pitch_mm * th4 / (2.0 * math.pi)  # Eq. 2.13
        return np.array([b1, b2, t3, r])

    # --- inverse kinematics -----------------------------------------------------------------
    def ik_focus(self, focus_mm, direction, near: np.ndarray | None = None) -> IKResult:
        """Tip at `focus_mm`, probe axis along `direction` (robot frame); the rotation about
        the axis is free here, so it is kept at `near`'s roll (0 without a seed)."""
        T = pose_from_point_axis(np.asarray(focus_mm, float), direction)
        z = T[:3, 2]
        if z[2] > 1e-9:  # give the pose the roll asked for; ik() reports any other problem
            ca, sa = math.cos(self.alpha), math.sin(self.alpha)
            b1 = math.atan2(-ca * z[1], sa * z[0] + ca * z[2])
            S = self.S_axis(b1)
            Z1 = np.array([0.0, -math.sin(b1), math.cos(b1)])
            b2 = math.atan2(float(z @ _cross(S, Z1)), float(z @ Z1))
            roll = 0.0 if near is None else float(self._q(near)[2])
            T[:3, :3] = self.fk_thesis(np.array([b1, b2, roll, 0.0]))[:3, :3]
        return self.ik(T, near)

    def ik(self, robot_from_tool: np.ndarray, near: np.ndarray | None = None) -> IKResult:
        """Joints for a probe-tip pose (robot frame, origin O). The probe axis must pass
        through O; the solution is unique on the reachable hemisphere, so `near` is unused."""
        T = np.asarray(robot_from_tool, float)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise ValueError("the tool pose must be a finite 4x4 matrix")
        R, p = T[:3, :3], T[:3, 3]
        if np.abs(R.T @ R - np.eye(3)).max() > 1e-6 or _det3(R) < 0:
            raise ValueError("the tool pose's 3x3 block is not a rotation; orthonormalise it")
        z = R[:, 2]
        r = float(p @ z)
        e = p - r * z
        miss = math.sqrt(float(e @ e))
        if miss > self.rcm_tol:
            return IKResult(IKStatus.OUT_OF_REACH, message=(
                f"the probe axis passes {miss:.3g} mm from the remote centre; it must pass through "
                "it (move the carriage with place_rcm_at to the entry point)"))
        if z[2] <= 1e-9:
            return IKResult(IKStatus.OUT_OF_REACH, message=(
                "the probe would point away from the patient (beyond the pantographs' hemisphere)"))
        ca, sa = math.cos(self.alpha), math.sin(self.alpha)
        b1 = math.atan2(-ca * z[1], sa * z[0] + ca * z[2])  # z in pantograph 1's plane (z . S = 0)
        S = self.S_axis(b1)
        Z1 = np.array([0.0, -math.sin(b1), math.cos(b1)])
        b2 = math.atan2(float(z @ _cross(S, Z1)), float(z @ Z1))
        M = (_rot(S, b2) @ rx(b1)).T @ R
        t3 = math.atan2(M[1, 0], M[0, 0])
        q = np.array([b1, b2, t3, r])
        if not self.within_limits(q):
            bad = [
                f"{j.name}={v / j.scale:.1f} {j.unit} (limits {j.lower:g}..{j.upper:g})"
                for j, v, lo, hi in zip(self.joints, q, self._lo, self._hi)
                if v < lo - 1e-9 or v > hi + 1e-9
            ]
            return IKResult(IKStatus.JOINT_LIMIT, message="the only solution breaks a joint limit: " + ", ".join(bad))
        return IKResult(IKStatus.OK, q=q, solutions=[q.copy()])
