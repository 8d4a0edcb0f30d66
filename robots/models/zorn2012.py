"""Zorn et al. 2012 TMS robot (Sec. IV and V-B/C): spherical RRR arm, prismatic J4,
CG-CG-R wrist with a remote centre of motion at the coil centre.

Geometry (robot frame = arm frame: origin at the arm centre, x to the subject's right,
y anterior, z up, i.e. aligned with the image's RAS axes at the default placement):

- J1 (CG, the circular guide behind the subject): rotation about the antero-posterior line
  through the arm centre. Its axis lies in the mid-sagittal (vertical) plane, so the guide
  and its ball-screw drive sit behind the head (Sec. IV-B1c, IV-C2). J1 = 0 puts the J2
  axis vertical; J1 > 0 tilts it toward the subject's right: a2 = Ry(J1) z.
- Links 1, 2, 3 are 90 deg arcs (Sec. IV-B1b), so consecutive axes are orthogonal and every
  axis passes through the arm centre. J2 turns about a2; at J2 = 0 the J3 axis points
  backwards (link 2 folded over link 1). J3 turns the radial line of J4 about a3; at J3 = 0
  the J4 line is orthogonal to a2, and J3 tilts it toward a2 (J3 = 90 deg would put it on a2:
  the folded RR singularity of Sec. IV-B1a).
  In formulas: robot_from_link3 = Ry(J1) Rz(J2) Ry(J3), and the J4 line points along
  p = robot_from_link3 @ (-x).
- J4 (prismatic, rack and pinion, Sec. IV-C3): moves the wrist along p toward the arm
  centre. At J4 = 0 (its "upper position", Sec. V-C3) the coil centre is `rho0_mm` from the
  arm centre; the 80 mm stroke (Sec. IV-B2) brings it to rho0 - 80.
- Wrist CG-CG-R (Sec. IV-B3): J5 about the tool x axis, J6 about the new y axis, J7 about
  the coil normal. The axes of J5 and J6 meet at the coil centre (remote centre of motion),
  and J7 is the coil normal through it, so the wrist only turns the coil about its centre.
  At J5 = J6 = 0 the coil normal points at the arm centre.

Tool frame: the coil centre on its contact face; z along the coil normal into the head.

Redundancy (7 joints, 6-DOF task). Two resolutions, as in Sec. IV-C2 and V-B2:
- "fixed_j3" (default, the paper's first prototype: J3 is set by hand to a value chosen
  before the session, "as far as possible from the limits", and stays there): `choose_j3`
  picks that value for a set of poses; the other six joints then follow in closed form.
- "null_space": J3 varies continuously. The self-motion (1-D null space of the 6x7 task
  Jacobian) is followed by Newton steps on a joint-limit cost, re-projected exactly onto the
  task by the closed form at each step.

Chosen dimensions (the paper gives none; all are constructor parameters):
- head radius ~100 mm: Colin27's scalp lies 78-103 mm from (0, -18, 18) above the
  horizontal plane through that centre.
- rho0 = 150 mm: the retracted coil clears a 103 mm scalp by ~47 mm, and the 80 mm stroke
  reaches 70 mm, inside any adult scalp, so contact is always reachable (force control).
- arc radii 320/290/260 mm: each link smaller than the one carrying it (Sec. IV-B1b); the
  innermost clears the retracted wrist (rho0 + 95 = 245 mm) and stays > 100 mm off a
  103 mm scalp even with the head 50 mm off-centre, so the arm never touches the head;
  only the coil reaches it, along J4, which the force control governs.
- wrist guides of radius 95 mm (J5) and 80 mm (J6) around the coil centre: beyond the
  60 mm zone where the coil's field disturbs ferromagnetic parts (Sec. III-B).

Joint limits (chosen): J1 +-125 deg keeps the J2 end of link 1 no lower than 35 deg below
the horizontal (above the shoulders); J2 +-150 deg (the links may swing over the front at a
radius of 290 mm, far from the face); J3 +-75 deg keeps 15 deg from the folded/extended RR
singularities; J4 0..80 mm at <= 6 mm/s (Sec. IV-C1); J5, J6 +-40 deg (coil tangency on a
non-spherical head with the head centre up to 50 mm off the arm centre, Sec. IV-B3);
J7 +-180 deg ("any value should be reachable", Sec. III-A). Speeds: J4 6 mm/s (paper);
J1-J3 10 deg/s, J5-J6 15 deg/s, J7 30 deg/s (chosen: "limited for safety", Sec. V-C2).

With J3 held, the arm reaches J4 directions p with |p_y| <= cos(J3) (only J2 and J3 move
p out of the coronal plane), and J2 = +-90 deg is singular (p in the plane of the J1 and
J2 axes); `ik` reports both.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
import pinocchio as pin

from stimnav.registration.frames import ry, rz
from stimnav.robots.models import urdf_draw as ud
from stimnav.robots.models.base import IKResult, IKStatus, Joint, Robot, perturb_placements

Redundancy = Literal["fixed_j3", "null_space"]

# Colin27 head centre in image (MNI) coordinates, mm: the middle of the upper scalp.
COLIN27_HEAD_CENTRE_MM = (0.0, -18.0, 18.0)

# Tool axes in the link-3 frame at J5 = J6 = J7 = 0: x_tool = y3, y_tool = z3, z_tool = x3
# (x3 points from the J4 line toward the arm centre, i.e. into the head).
_R_WRIST0 = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])

_TWO_PI = 2.0 * math.pi
_NONE = np.empty((0, 7))
_EYE3 = np.eye(3)
_MARGIN_JOINTS = [0, 1, 2, 4, 5]  # J1, J2, J3, J5, J6
_COST_WEIGHTS = np.array([1.0, 1.0, 1.0, 0.0, 1.0, 1.0, 0.0])


def _wrap(a: float) -> float:
    return (a + math.pi) % _TWO_PI - math.pi


@dataclass(frozen=True)
class J3Choice:
    """The J3 value for a plan (fixed_j3 mode) and how well it serves the poses."""

    j3: float  # rad
    margin: float  # worst normalised distance to a joint limit over the poses (0..0.5)
    reachable: np.ndarray  # bool per pose

    @property
    def fraction(self) -> float:
        return float(np.mean(self.reachable)) if self.reachable.size else 0.0


def check_pose(T: np.ndarray) -> np.ndarray:
    T = np.asarray(T, float)
    if T.shape != (4, 4):
        raise ValueError(f"a tool pose must be a 4x4 matrix (got shape {T.shape})")
    if not np.all(np.isfinite(T)):
        raise ValueError("the tool pose contains NaN or inf; give finite numbers")
    R = T[:3, :3]
    (a, b, c), (d, e, f), (g, h, i) = R.tolist()
    det = a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)
    if det < 0 or np.abs(R.T @ R - _EYE3).max() > 1e-6:
        raise ValueError("the tool pose's 3x3 block is not a rotation; orthonormalise it")
    return T


class Zorn2012(Robot):
    name = "zorn2012"
    mount_rule = "floor-arm-centre"  # planning.placement.mounting
    mount_needs = ("coil_poses",)
    title = "Zorn et al. 2012 TMS robot (spherical RRR arm, prismatic J4, CG-CG-R RCM wrist)"
    task = "pose"
    tool = "coil"
    force_axis = 3  # J4, the prismatic approach joint, is force-controlled in contact (Sec. V-C3)
    held_joints = (2,)  # J3 is set by hand and held (fixed_j3, Sec. IV-C2)
    self_rotation_joint = 6  # J7 turns the coil about its axis
    # on the floor, calibrated to the tracker, with a wrist that does not match its model
    # (Sec. VI-D: "manufacturing and assembly imperfections", mean tangential error 5 mm open loop)
    hardware_errors = {"link_angle_deg": 0.8, "link_length_mm": 1.0, "joint_offset_deg": 0.4, "base_mm": 3.5,
                       "base_deg": 1.0}

    def __init__(
        self,
        head_from_robot: np.ndarray | None = None,
        *,
        head_centre_mm=COLIN27_HEAD_CENTRE_MM,
        rho0_mm: float = 150.0,
        stroke_mm: float = 80.0,
        arc_radii_mm: tuple[float, float, float] = (320.0, 290.0, 260.0),
        wrist_radii_mm: tuple[float, float] = (95.0, 80.0),
        j3_deg: float = 20.0,
        redundancy: Redundancy = "fixed_j3",
    ) -> None:
        if head_from_robot is None:
            c = np.asarray(head_centre_mm, float)
            if c.shape != (3,) or not np.all(np.isfinite(c)):
                raise ValueError("head_centre_mm must be three finite numbers (x, y, z in mm)")
            head_from_robot = np.eye(4)
            head_from_robot[:3, 3] = c
        super().__init__(head_from_robot)
        if not (stroke_mm > 0 and rho0_mm > stroke_mm):
            raise ValueError("need rho0_mm > stroke_mm > 0 (the stroke must not pass the arm centre)")
        if redundancy not in ("fixed_j3", "null_space"):
            raise ValueError("redundancy must be 'fixed_j3' or 'null_space'")
        self.rho0 = float(rho0_mm)
        self.stroke = float(stroke_mm)
        self.arc_radii = tuple(float(r) for r in arc_radii_mm)
        self.wrist_radii = tuple(float(r) for r in wrist_radii_mm)
        self.redundancy: Redundancy = redundancy
        self.joints = [
            Joint("J1", "revolute", -125.0, 125.0, 10.0),
            Joint("J2", "revolute", -150.0, 150.0, 10.0),
            Joint("J3", "revolute", -75.0, 75.0, 10.0),
            Joint("J4", "prismatic", 0.0, self.stroke, 6.0),  # Sec. IV-C1: 6 mm/s
            Joint("J5", "revolute", -40.0, 40.0, 15.0),
            Joint("J6", "revolute", -40.0, 40.0, 15.0),
            Joint("J7", "revolute", -180.0, 180.0, 30.0),
        ]
        self._lo = self.lower
        self._hi = self.upper
        self._span = self._hi - self._lo
        self._lo_list, self._hi_list = self._lo.tolist(), self._hi.tolist()
        self.set_j3(math.radians(j3_deg))
        self._urdf = self._build_urdf()
        self.model = pin.buildModelFromXML(self._urdf)
        self.data = self.model.createData()
        self._tool_id = self.model.getFrameId("coil")
        self._link_ids = {
            f.name: i for i, f in enumerate(self.model.frames) if f.type == pin.FrameType.BODY
        }

    # --- description -------------------------------------------------------------------
    def perturbed(self, rng: np.random.Generator, link_angle_deg: float, link_length_mm: float) -> "Zorn2012":
        """rho0 off by a length error, then every joint placement (`Robot.perturbed`)."""
        true = Zorn2012(self.head_from_robot, rho0_mm=self.rho0 + rng.normal(0.0, link_length_mm),
                        stroke_mm=self.stroke, arc_radii_mm=self.arc_radii, wrist_radii_mm=self.wrist_radii,
                        j3_deg=math.degrees(self.j3_fixed), redundancy=self.redundancy)
        return perturb_placements(true, rng, link_angle_deg, link_length_mm)

    def prepare_for(self, robot_from_targets: list[np.ndarray]) -> None:
        """J3 set by hand for the targets (`choose_j3`, applied)."""
        self.choose_j3(robot_from_targets, apply=True)

    @property
    def params(self) -> dict[str, float]:
        return {
            "arc1_deg": 90.0,
            "arc2_deg": 90.0,
            "arc3_deg": 90.0,
            "rho0_mm": self.rho0,
            "stroke_mm": self.stroke,
            "R1_mm": self.arc_radii[0],
            "R2_mm": self.arc_radii[1],
            "R3_mm": self.arc_radii[2],
            "wrist_j5_radius_mm": self.wrist_radii[0],
            "wrist_j6_radius_mm": self.wrist_radii[1],
            "j3_fixed_deg": math.degrees(self.j3_fixed),
        }

    def set_j3(self, j3: float) -> None:
        """Hold J3 at `j3` (rad) in fixed_j3 mode (the prototype's manual J3 setting)."""
        if not (self._lo[2] <= j3 <= self._hi[2]):
            raise ValueError(
                f"J3 = {math.degrees(j3):.1f} deg is outside its limits "
                f"[{self.joints[2].lower:g}, {self.joints[2].upper:g}] deg"
            )
        self.j3_fixed = float(j3)

    def urdf(self) -> str:
        return self._urdf

    def _build_urdf(self) -> str:
        R1, R2, R3 = self.arc_radii
        r5, r6 = self.wrist_radii
        lo, hi = self._lo, self._hi
        x, y, z = np.eye(3)
        h = math.pi / 2
        body = []
        # base: the J1 circular guide behind the head (a ring in a coronal plane) and its post
        body.append(ud.link("base", ud.arc(0.45 * R1, x, z, 0.0, 2 * math.pi, 20, 30, 16, "dark", centre=(0, -R1 - 30, 0))
                            + ud.box((0, -R1 - 30, -0.45 * R1 - 300), (80, 40, 600), material="dark")))
        # link 1: carriage at -y on the guide, 90 deg arc from the J1 axis (-y) to the J2 axis (z)
        body.append(ud.link("link1", ud.arc(R1, -y, z, 0.0, h, 60, 20, 8)
                            + ud.box((0, -R1 - 15, 0), (70, 30, 70), material="dark")))
        # link 2: arc from a2 (z) to a3 (-y)
        body.append(ud.link("link2", ud.arc(R2, z, -y, 0.0, h, 50, 18, 8)
                            + ud.cylinder((0, 0, R2 + 15), 30, 40, material="dark")))
        # link 3: arc from a3 (-y) to the J4 line (-x) plus the J4 rail along -x
        rail_in = self.rho0 - self.stroke + r5
        body.append(ud.link("link3", ud.arc(R3, -y, -x, 0.0, h, 40, 16, 8)
                            + ud.box((-(R3 + rail_in) / 2, 0, 25), (R3 - rail_in, 20, 12), material="dark")))
        # link 4: J4 carriage (origin at the coil centre) and the J5 guide around it
        body.append(ud.link("link4", ud.box((-r5 - 10, 0, 25), (20, 40, 30), material="dark")))
        # wrist: J5 guide arc (around tool x) and J6 guide arc (around tool y), behind the coil
        body.append(ud.link("wrist_base", ud.arc(r5, -z, y, -0.6, 0.6, 20, 10, 6, "blue")))
        body.append(ud.link("link5", ud.arc(r6, -z, x, -0.6, 0.6, 18, 8, 6, "blue")))
        body.append(ud.link("link6", ud.rod((0, 0, -r6), (0, 0, -20), 8, "blue")))
        # coil: figure-of-eight, two 35 mm wings side by side, contact face at z = 0
        body.append(ud.link("coil", ud.cylinder((37, 0, -8), 36, 16, material="orange")
                            + ud.cylinder((-37, 0, -8), 36, 16, material="orange")
                            + ud.rod((0, 0, -16), (0, -80, -30), 10, "orange")))
        body.append(ud.joint("J1", "revolute", "base", "link1", axis=y, lower=lo[0], upper=hi[0]))
        body.append(ud.joint("J2", "revolute", "link1", "link2", axis=z, lower=lo[1], upper=hi[1]))
        body.append(ud.joint("J3", "revolute", "link2", "link3", axis=y, lower=lo[2], upper=hi[2]))
        body.append(ud.joint("J4", "prismatic", "link3", "link4", xyz=(-self.rho0, 0, 0), axis=x,
                             lower=lo[3], upper=hi[3], velocity=6.0))
        body.append(ud.joint("wrist_mount", "fixed", "link4", "wrist_base", R=_R_WRIST0))
        body.append(ud.joint("J5", "revolute", "wrist_base", "link5", axis=x, lower=lo[4], upper=hi[4]))
        body.append(ud.joint("J6", "revolute", "link5", "link6", axis=y, lower=lo[5], upper=hi[5]))
        body.append(ud.joint("J7", "revolute", "link6", "coil", axis=z, lower=lo[6], upper=hi[6]))
        return ud.robot("zorn2012", "".join(body))

    # --- kinematics ---------------------------------------------------------------------
    def _q(self, q) -> np.ndarray:
        q = np.asarray(q, float)
        if q.shape != (7,):
            raise ValueError(f"zorn2012 has 7 joints (J1..J7); got {q.size} values")
        return q

    def fk(self, q: np.ndarray) -> np.ndarray:
        q = self._q(q)
        # joints, then only the tool frame (not every frame): a fresh 4x4 each call
        pin.forwardKinematics(self.model, self.data, q)
        return pin.updateFramePlacement(self.model, self.data, self._tool_id).homogeneous

    def fk_links(self, q: np.ndarray) -> dict[str, np.ndarray]:
        q = self._q(q)
        pin.framesForwardKinematics(self.model, self.data, q)
        return {name: self.data.oMf[i].homogeneous.copy() for name, i in self._link_ids.items()}

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        q = self._q(q)
        return pin.computeFrameJacobian(self.model, self.data, q, self._tool_id, pin.LOCAL_WORLD_ALIGNED)

    def fk_jacobian(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(robot_from_tool, 6x7 Jacobian) in one pass: the Jacobian's forward pass has
        already placed the joints, only the tool frame is left to update."""
        q = self._q(q)
        J = pin.computeFrameJacobian(self.model, self.data, q, self._tool_id, pin.LOCAL_WORLD_ALIGNED)
        return pin.updateFramePlacement(self.model, self.data, self._tool_id).homogeneous, J

    def coil_centre_direction(self, q: np.ndarray) -> np.ndarray:
        """Unit vector from the arm centre along the J4 line (outward) — closed form."""
        return (ry(q[0]) @ rz(q[1]) @ ry(q[2]))[:, 0] * -1.0

    def home(self) -> np.ndarray:
        """Coil over the vertex, J4 retracted (its upper position), J3 at the fixed value."""
        q3 = self.j3_fixed
        return np.array([math.pi / 2 - q3, 0.0, q3, 0.0, 0.0, 0.0, 0.0])

    # --- inverse kinematics ---------------------------------------------------------------
    def _margins(self, S: np.ndarray) -> np.ndarray:
        """Worst normalised distance to a joint limit, per row of S (negative: outside), over
        the joints the redundancy can move away from their limits: not J4 (set by the coil's
        distance from the arm centre) nor J7 (a full turn: its limit is the cable wrap)."""
        m = np.minimum(S - self._lo, self._hi - S) / (self._hi - self._lo)
        return np.min(m[..., _MARGIN_JOINTS], axis=-1)

    def _margin(self, q: np.ndarray) -> float:
        return float(self._margins(np.asarray(q, float)))

    def _solve_fixed(self, T: np.ndarray, q3: float) -> tuple[np.ndarray, str]:
        """Every joint vector (limits not checked) with J3 = q3 putting the tool at T, as rows.

        Closed form: |p| gives J4; the J4 line's direction gives J2 (from its y component,
        which only J2 and J3 change) then J1 (a rotation in the xz plane); the wrist is an
        XYZ Euler decomposition of the remaining rotation (J5, J6, J7 all through the coil
        centre). Returns (solutions, reason-if-none)."""
        p = T[:3, 3]
        rho = math.sqrt(p[0] * p[0] + p[1] * p[1] + p[2] * p[2])
        d = self.rho0 - rho
        if d < -1e-9 or d > self.stroke + 1e-9:
            return _NONE, (
                f"coil centre {rho:.1f} mm from the arm centre; J4's stroke covers "
                f"{self.rho0 - self.stroke:g}-{self.rho0:g} mm"
            )
        d = min(max(d, 0.0), self.stroke)
        px, py, pz = p[0] / rho, p[1] / rho, p[2] / rho
        c3, s3 = math.cos(q3), math.sin(q3)
        s2 = -py / c3
        if abs(s2) > 1.0 + 1e-12:
            return _NONE, (
                f"with J3 at {math.degrees(q3):.1f} deg the arm reaches directions within "
                f"{math.degrees(math.asin(min(1.0, c3))):.1f} deg of the coronal plane; this pose needs "
                f"{math.degrees(math.asin(min(1.0, abs(py)))):.1f} deg"
            )
        a = math.asin(max(-1.0, min(1.0, s2)))
        R = T[:3, :3].tolist()
        out = np.empty((4, 7))
        for k, q2 in enumerate((a, _wrap(math.pi - a))):
            c2, s2_ = math.cos(q2), math.sin(q2)
            ux, uz = -c3 * c2, s3
            q1 = _wrap(math.atan2(px, pz) - math.atan2(ux, uz))
            c1, s1 = math.cos(q1), math.sin(q1)
            # F3 = Ry(q1) Rz(q2) Ry(q3), written out; the wrist rotation is
            # W = (F3 R_WRIST0)^T R, whose rows are rows 1, 2, 0 of A = F3^T R.
            F = (
                (c1 * c2 * c3 - s1 * s3, -c1 * s2_, c1 * c2 * s3 + s1 * c3),
                (s2_ * c3, c2, s2_ * s3),
                (-s1 * c2 * c3 - c1 * s3, s1 * s2_, -s1 * c2 * s3 + c1 * c3),
            )

            def A(i, j):
                return F[0][i] * R[0][j] + F[1][i] * R[1][j] + F[2][i] * R[2][j]

            q6 = math.asin(max(-1.0, min(1.0, A(1, 2))))  # W[0, 2]
            q5 = math.atan2(-A(2, 2), A(0, 2))  # -W[1, 2], W[2, 2]
            q7 = math.atan2(-A(1, 1), A(1, 0))  # -W[0, 1], W[0, 0]
            out[2 * k] = (q1, q2, q3, d, q5, q6, q7)
            # the other wrist branch (|J6| > 90 deg): outside the limits, kept for the reason
            out[2 * k + 1] = (q1, q2, q3, d, _wrap(q5 + math.pi), _wrap(math.pi - q6), _wrap(q7 + math.pi))
        return out, ""

    @staticmethod
    def _sigmas(S: np.ndarray) -> np.ndarray:
        """|det| of the fixed-J3 arm's direction Jacobian (1 best, 0 singular: J2 = +-90 deg
        puts the J4 line in the plane of the J1 and J2 axes), per row."""
        return np.abs(np.cos(S[..., 1]) * np.cos(S[..., 2]))

    def _usable(self, S: np.ndarray, singular_tol: float = 1e-3) -> np.ndarray:
        inside = np.all((S >= self._lo - 1e-9) & (S <= self._hi + 1e-9), axis=1)
        return S[inside & (self._sigmas(S) > singular_tol)]

    def _pick(self, sols: np.ndarray, near: np.ndarray | None, reason: str) -> IKResult:
        if len(sols) == 0:
            return IKResult(IKStatus.JOINT_LIMIT if "J3 at" in reason else IKStatus.OUT_OF_REACH, message=reason)
        lo, hi = self._lo_list, self._hi_list
        rows = sols.tolist()
        inside = [r for r in rows if all(l - 1e-9 <= v <= u + 1e-9 for v, l, u in zip(r, lo, hi))]
        if not inside:
            # name the joints the least-bad solution breaks
            excess = np.sum(np.maximum(self._lo - sols, 0) + np.maximum(sols - self._hi, 0), axis=1)
            best = sols[int(np.argmin(excess))]
            bad = [
                f"{j.name}={v / j.scale:.1f} {j.unit} (limits {j.lower:g}..{j.upper:g})"
                for j, v, lo_, hi_ in zip(self.joints, best, self._lo, self._hi)
                if v < lo_ - 1e-9 or v > hi_ + 1e-9
            ]
            return IKResult(IKStatus.JOINT_LIMIT, message="every solution breaks a joint limit: " + ", ".join(bad))
        regular = [r for r in inside if abs(math.cos(r[1]) * math.cos(r[2])) > 1e-3]
        if not regular:
            return IKResult(IKStatus.SINGULAR, q=np.array(inside[0]), message=(
                "the J4 line lies in the plane of the J1 and J2 axes (J2 = +-90 deg): singular"))
        S = np.array(regular)
        if len(regular) == 1:
            order = [0]
        elif near is not None:
            order = np.argsort(np.sum(((S - near) / self._span) ** 2, axis=1), kind="stable")
        else:
            order = np.argsort(-self._margins(S), kind="stable")
        sols_sorted = [S[i] for i in order]
        return IKResult(IKStatus.OK, q=sols_sorted[0], solutions=sols_sorted)

    def ik(self, robot_from_tool: np.ndarray, near: np.ndarray | None = None,
           redundancy: Redundancy | None = None) -> IKResult:
        """Joints for a coil pose. Default redundancy: the robot's `redundancy`
        ("fixed_j3": J3 = `j3_fixed`, closed form; "null_space": J3 free, see module doc)."""
        T = check_pose(robot_from_tool)
        if near is not None:
            near = self._q(near)
        mode = redundancy or self.redundancy
        if mode == "fixed_j3":
            sols, reason = self._solve_fixed(T, self.j3_fixed)
            return self._pick(sols, near, reason)
        if mode == "null_space":
            return self._ik_null_space(T, near)
        raise ValueError("redundancy must be 'fixed_j3' or 'null_space'")

    # --- redundancy: continuous J3 through the null space ---------------------------------
    def _limit_cost_grad(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Gradient and diagonal Hessian of H = sum(w ((q - mid) / half_range)^2) (Liegeois),
        w = 0 for J4 and J7 (see `_margins`)."""
        mid = 0.5 * (self._lo + self._hi)
        half = 0.5 * (self._hi - self._lo)
        return 2.0 * _COST_WEIGHTS * (q - mid) / half**2, 2.0 * _COST_WEIGHTS / half**2

    def limit_cost(self, q: np.ndarray) -> float:
        """H(q), the joint-limit cost the null-space resolution lowers."""
        mid = 0.5 * (self._lo + self._hi)
        half = 0.5 * (self._hi - self._lo)
        return float(np.sum(_COST_WEIGHTS * ((np.asarray(q, float) - mid) / half) ** 2))

    def _best_fixed(self, T, q3, ref: np.ndarray | None):
        """The usable closed-form solution with J3 = q3: nearest `ref`, else the one
        farthest from the limits; None if there is none."""
        S, _ = self._solve_fixed(T, q3)
        S = self._usable(S) if len(S) else S
        if len(S) == 0:
            return None
        if ref is None:
            return S[int(np.argmax(self._margins(S)))].copy()
        return S[int(np.argmin(np.sum(((S - ref) / (self._hi - self._lo)) ** 2, axis=1)))].copy()

    def _ik_null_space(self, T: np.ndarray, near: np.ndarray | None, iters: int = 12) -> IKResult:
        lo3, hi3 = self._lo[2], self._hi[2]
        # start: the seed's J3 (continuity along a path), else the lowest-cost solution of a
        # coarse J3 sweep that includes the plan's fixed J3 (so H never ends above it)
        q = None
        if near is not None:
            q = self._best_fixed(T, float(np.clip(near[2], lo3, hi3)), near)
        if q is None:
            sweep = np.r_[np.linspace(lo3, hi3, 11), self.j3_fixed]
            cands = []
            for t in sweep:
                S, _ = self._solve_fixed(T, float(t))
                if len(S):
                    cands.extend(self._usable(S))
            if not cands:
                sols, reason = self._solve_fixed(T, 0.0)
                if len(sols) == 0 and "stroke" in reason:
                    return IKResult(IKStatus.OUT_OF_REACH, message=reason)
                return IKResult(IKStatus.JOINT_LIMIT, message="no J3 within its limits gives a solution inside the joint limits")
            q = min(cands, key=self.limit_cost).copy()
        # follow the self-motion: n spans the Jacobian's null space; a Newton step on the
        # limit cost along n sets the new J3; the closed form re-projects onto the task.
        for _ in range(iters):
            J = self.jacobian(q)
            n = np.linalg.svd(J)[2][-1]
            if abs(n[2]) < 1e-9:  # the self-motion does not move J3 (arm degenerate): stop
                break
            g, hdiag = self._limit_cost_grad(q)
            slope, curv = float(n @ g), float(n @ (hdiag * n))
            dq3 = -slope / curv * n[2]
            if 0.5 * slope * slope / curv < 1e-12 or abs(dq3) < 1e-8:
                break  # at the optimum along the self-motion (to ~1e-12 in H)
            H = self.limit_cost(q)
            q_new = None
            for _ in range(8):  # backtrack: stay feasible and make H fall
                q3 = float(np.clip(q[2] + dq3, lo3, hi3))
                cand = self._best_fixed(T, q3, q)
                if cand is not None and self.limit_cost(cand) < H:
                    q_new = cand
                    break
                dq3 *= 0.5
            if q_new is None:
                break
            moved = abs(q_new[2] - q[2])
            q = q_new
            if moved < 1e-7:
                break
        err = pin.log6(pin.SE3(self.fk(q)).actInv(pin.SE3(T))).vector
        if np.linalg.norm(err[:3]) > 1e-6 or np.linalg.norm(err[3:]) > 1e-9:
            return IKResult(IKStatus.NO_CONVERGENCE, message="null-space refinement left a task error")
        return IKResult(IKStatus.OK, q=q, solutions=[q])

    # --- the plan's J3 ---------------------------------------------------------------------
    def choose_j3(self, poses, step_deg: float = 2.0, apply: bool = False) -> J3Choice:
        """The J3 value (fixed_j3 mode) that reaches the most of `poses` (robot_from_tool
        4x4s) and, among those, keeps the joints farthest from their limits (Sec. V-B2).
        With `apply`, the robot then holds J3 there."""
        poses = [check_pose(T) for T in poses]
        if not poses:
            raise ValueError("choose_j3 needs at least one pose")
        best = None
        for q3 in np.arange(self._lo[2], self._hi[2] + 1e-12, math.radians(step_deg)):
            ok = np.zeros(len(poses), bool)
            margin = math.inf
            for i, T in enumerate(poses):
                s = self._best_fixed(T, float(q3), None)
                if s is not None:
                    ok[i] = True
                    margin = min(margin, self._margin(s))
            key = (int(ok.sum()), margin if ok.any() else -math.inf)
            if best is None or key > best[0]:
                best = (key, float(q3), ok)
        (_, margin), q3, ok = best
        if apply:
            self.set_j3(q3)
        return J3Choice(j3=q3, margin=float(margin) if ok.any() else 0.0, reachable=ok)
