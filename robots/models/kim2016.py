"""Kim & Lee 2016 wearable 5-DOF focused-ultrasound robot (Sec. III).

A symmetric spherical five-bar (SPM: actuated theta1, theta2; passive phi1 from the closure,
Eq. 8, "down-up" mode, + sign) carries an RRP arm (theta3, theta4, d) whose three axes meet
at P3, at the constant distance r = sqrt(d1^2 + d2^2) from the SPM centre P0 (Eq. 1). The
transducer's focus is P6 (Eq. 9).

Frames. The robot base frame is the paper's F0 (origin P0, z0 the theta1 axis, the theta2
axis Ry(eta) z0 in the x0-z0 plane). The paper's F6 has its z axis pointing from the focus
back to P3 (A56 translates by -d along z); our tool frame is F6 turned half a turn about
its x axis, so the tool z is the beam (from the transducer toward the focus), the paper's
s_d: robot_from_tool = A06 @ Rx(pi).

Checked numerically (tests/robots/models/test_kim2016.py): Eq. 8 as printed equals
n . w2 - cos(gamma) = 0 with the right leg's base axis u2 = Ry(eta) z0 and its elbow axis
w2 = Ry(eta) Rz(theta2) Ry(delta) z0; Eq. 15 is the "+" root of a3 c + a4 s = p3z - a5;
Eq. 17 is the "-" root of the right leg's elbow equation; and the "+" sign of Eq. 8 is
exactly the assembly mode where (w1 x n) . w2 < 0 (w1 = the phi1 axis, n = the common
distal axis). The inverse kinematics enumerates every branch of Eq. 12, 15, 17 and 23-24
and keeps the ones that this FK (with the + sign) reproduces.

d1, d2, psi and the base placement are not in the paper; they were chosen for the built-in
Colin27 head by the method of `robots/models/kim2016_design.py`; the values are kept in
`robots/models/kim2016_constants.py` (`benchmarks/design_kim2016.py` reruns the choice).
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin

from stimnav.registration.frames import make_pose, rx, ry, rz
from stimnav.robots.models.base import IKResult, IKStatus, Joint, Robot

# The design for the built-in head (Colin27, MNI-like image mm), kept in its own module so
# robots/ needs no mesh at run time; the method is in robots/models/kim2016_design.py:
#   d2 = 20 mm, r = 125 mm (P3 25+ mm outside the skin, stage d >= 60 mm), d1 = 123.39 mm,
#   psi = 307.66 deg; P0 = (-3.4, -29.0, 13.3) mm; F0's z0 (theta1 axis) points to the back
#   of the head, so the SPM's base servos sit behind it; arcs drawn at 135 mm.
# Joint limits (user units): the SPM ranges the strip needs plus 20 deg; the RRP tilts
# +-35 deg about P3 (normal incidence on the scalp departs < 20 deg from radial over the
# strip); d spans the stroke that puts the focus at cortical depth, plus 15 mm.
from stimnav.robots.models.kim2016_constants import (
    ARC_RADIUS_MM,
    D1_MM,
    D2_MM,
    DESIGN_POINTS_HEAD_MM,  # noqa: F401  (re-exported: the design points Q_i)
    HEAD_FROM_ROBOT,
    JOINT_LIMITS,
    P0_HEAD_MM,  # noqa: F401
    PSI_DEG,
)

_SINGULAR_TOL = 1e-6  # below this a singularity measure (see `singularity`) counts as singular
_JOINT_NAMES = ("theta1", "phi1", "theta3", "theta4", "d", "theta2", "phi2")  # URDF joints
_RX_PI = np.diag([1.0, -1.0, -1.0, 1.0])  # F6 -> tool: z along the beam

# Speed limits: the SPM and RRP are small servo-driven links of a 710 g head-worn device
# (servos of this class turn ~60 deg/s); a lead-screw stage carries the transducer.
SPEED_DEG_S = 60.0
SPEED_MM_S = 10.0


def _tz(v: float) -> np.ndarray:
    T = np.eye(4)
    T[2, 3] = v
    return T


def _tx(v: float) -> np.ndarray:
    T = np.eye(4)
    T[0, 3] = v
    return T


class ClosureError(ValueError):
    """theta1, theta2 do not assemble the five-bar (Eq. 8 has no real solution)."""


def closure_phi1(theta1: float, theta2: float, alpha: float, beta: float, gamma: float,
                 delta: float, eta: float) -> float:
    """Passive phi1 of the SPM from the actuated angles, Kim & Lee 2016 Eq. 8 (+ sign,
    the first, "down-up" mode). Radians. Raises ClosureError when the legs cannot meet."""
    ca, sa, cb, sb = math.cos(alpha), math.sin(alpha), math.cos(beta), math.sin(beta)
    cg, cd, sd = math.cos(gamma), math.cos(delta), math.sin(delta)
    ce, se = math.cos(eta), math.sin(eta)
    c1, s1, c2, s2 = math.cos(theta1), math.sin(theta1), math.cos(theta2), math.sin(theta2)
    P = sb * (cd * (-ce * sa + ca * c1 * se) + sd * (c2 * (ca * ce * c1 + sa * se) + ca * s1 * s2))
    Q = sb * (c1 * s2 * sd - s1 * (ce * c2 * sd + cd * se))
    R = cg - cb * (ca * (cd * ce - c2 * sd * se) + sa * (c1 * (ce * c2 * sd + cd * se) + sd * s1 * s2))
    rho = math.hypot(P, Q)
    if rho < 1e-12 or abs(R) > rho:
        raise ClosureError(
            f"theta1={math.degrees(theta1):.3f} deg, theta2={math.degrees(theta2):.3f} deg do not "
            "assemble the five-bar (Eq. 8 has no real phi1); move them closer together"
        )
    return _wrap(math.atan2(Q, P) + math.acos(R / rho))


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def _into(a: float, lo: float, hi: float) -> float | None:
    """a + 2 pi k inside [lo, hi] (the one nearest a), or None."""
    if lo <= a <= hi:
        return a
    b = a + 2.0 * math.pi * math.ceil((lo - a) / (2.0 * math.pi))
    return b if b <= hi else None


def paper_transforms(q: np.ndarray, p: dict[str, float]) -> list[np.ndarray]:
    """A01, A12, A23, A34, A45, A56 of Eq. 2-7 for actuated q = (theta1, theta2, theta3,
    theta4, d) [rad, mm], with phi1 from Eq. 8. `p`: radians and mm (see Kim2016.geometry)."""
    t1, t2, t3, t4, d = (float(v) for v in q)
    phi1 = closure_phi1(t1, t2, p["alpha"], p["beta"], p["gamma"], p["delta"], p["eta"])
    return [
        make_pose(rz(t1) @ ry(p["alpha"])),  # Eq. 2
        make_pose(rz(phi1) @ ry(p["beta"])),  # Eq. 3
        _tz(p["d1"]) @ make_pose(rz(p["psi"])) @ _tx(p["d2"]),  # Eq. 4
        make_pose(rx(t3)),  # Eq. 5
        make_pose(ry(t4)),  # Eq. 6
        _tz(-d),  # Eq. 7
    ]


def paper_fk(q: np.ndarray, p: dict[str, float]) -> np.ndarray:
    """A06 of Eq. 9 by direct evaluation of Eq. 2-8 (independent of Pinocchio)."""
    A = np.eye(4)
    for Ai in paper_transforms(q, p):
        A = A @ Ai
    return A


def spm_axes(theta1: float, theta2: float, phi1: float, p: dict[str, float]):
    """Unit axes of the SPM in F0: u1 (theta1), u2 (theta2), w1 (phi1), w2 (right elbow),
    n (the common distal axis, z of F2)."""
    a, b, dl, e = p["alpha"], p["beta"], p["delta"], p["eta"]
    u1 = np.array([0.0, 0.0, 1.0])
    u2 = np.array([math.sin(e), 0.0, math.cos(e)])
    w1 = np.array([math.cos(theta1) * math.sin(a), math.sin(theta1) * math.sin(a), math.cos(a)])
    w2 = (ry(e) @ rz(theta2) @ ry(dl))[:, 2]
    n = (rz(theta1) @ ry(a) @ rz(phi1) @ ry(b))[:, 2]
    return u1, u2, w1, w2, n


def _spm_scalar(g: dict[str, float], t1: float, t2: float, phi1: float):
    """Scalar (fast) w1, w2, n of `spm_axes` as 3-tuples."""
    ca, sa, cb, sb = math.cos(g["alpha"]), math.sin(g["alpha"]), math.cos(g["beta"]), math.sin(g["beta"])
    cd, sd, ce, se = math.cos(g["delta"]), math.sin(g["delta"]), math.cos(g["eta"]), math.sin(g["eta"])
    c1, s1, c2, s2 = math.cos(t1), math.sin(t1), math.cos(t2), math.sin(t2)
    cf, sf = math.cos(phi1), math.sin(phi1)
    nx0, ny0 = ca * cf * sb + sa * cb, sf * sb
    n = (c1 * nx0 - s1 * ny0, s1 * nx0 + c1 * ny0, -sa * cf * sb + ca * cb)
    w1 = (c1 * sa, s1 * sa, ca)
    w2 = (ce * c2 * sd + se * cd, s2 * sd, -se * c2 * sd + ce * cd)
    return w1, w2, n


def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _dot(a, b) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def transmissibility_index(theta1: float, theta2: float, p: dict[str, float]) -> float:
    """Moment-transmissibility index I = lambda_max / lambda_min of the SPM (Kim & Lee 2016
    Eq. 25-28). With the leg constraints w_i . n = cos(beta_i), differentiating gives
    J_x omega = J_q thetadot, J_x rows (n x w_i)^T, J_q = diag(-(u_i x w_i) . n); the
    lambdas are the singular values of J_q^-1 J_x (the square roots of the eigenvalues of
    J_q^-1 J_x J_x^T J_q^-1, Eq. 26-27). I >= 1; inf at a singularity."""
    phi1 = closure_phi1(theta1, theta2, p["alpha"], p["beta"], p["gamma"], p["delta"], p["eta"])
    u1, u2, w1, w2, n = spm_axes(theta1, theta2, phi1, p)
    jq = np.array([-np.dot(np.cross(u1, w1), n), -np.dot(np.cross(u2, w2), n)])
    if np.min(np.abs(jq)) < 1e-12:
        return math.inf
    jx = np.vstack([np.cross(n, w1), np.cross(n, w2)])
    sv = np.linalg.svd(jx / jq[:, None], compute_uv=False)
    return math.inf if sv[-1] < 1e-12 else float(sv[0] / sv[-1])


def transmissibility_map(robot: "Kim2016", n: int = 41) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The index I over an n x n grid of (theta1, theta2) inside the joint limits (the
    paper's Fig. 6(b) workspace map): (theta1 grid, theta2 grid, I), rad; NaN where the
    five-bar does not assemble."""
    t1 = np.linspace(robot.lower[0], robot.upper[0], n)
    t2 = np.linspace(robot.lower[1], robot.upper[1], n)
    out = np.full((n, n), np.nan)
    for i, a in enumerate(t1):
        for j, b in enumerate(t2):
            try:
                out[i, j] = transmissibility_index(a, b, robot.geometry)
            except ClosureError:
                pass
    return t1, t2, out


class Kim2016(Robot):
    name = "kim2016"
    mount_rule = "worn-least-spread"  # planning.placement.mounting
    title = "Kim & Lee 2016 wearable 5-DOF focused-ultrasound robot (SPM + RRP)"
    task = "focus_beam"
    tool = "transducer"
    mount = "head"  # worn with Velcro straps (Sec. IV-A), calibrated on the head marker
    # its base attachment is the dominant error, several mm and degrees (open loop 6.3 mm /
    # 6.9 deg, Sec. IV-B: "kinematic robot modeling error, registration error, and unstable
    # base attachment", Sec. III-E)
    hardware_errors = {"link_angle_deg": 0.5, "link_length_mm": 0.4, "joint_offset_deg": 0.5, "base_mm": 3.0,
                       "base_deg": 4.5, "backlash_deg": 0.05}

    def __init__(
        self,
        alpha_deg: float = 42.0,
        beta_deg: float = 80.0,
        gamma_deg: float = 80.0,
        delta_deg: float = 42.0,
        eta_deg: float = 20.0,
        d1_mm: float = D1_MM,
        d2_mm: float = D2_MM,
        psi_deg: float = PSI_DEG,
        head_from_robot: np.ndarray | None = None,
        joints: list[Joint] | None = None,
        focal_length_mm: float = 35.0,
        arc_radius_mm: float = ARC_RADIUS_MM,
    ) -> None:
        super().__init__(HEAD_FROM_ROBOT if head_from_robot is None else head_from_robot)
        vals = dict(alpha_deg=alpha_deg, beta_deg=beta_deg, gamma_deg=gamma_deg, delta_deg=delta_deg,
                    eta_deg=eta_deg, d1_mm=d1_mm, d2_mm=d2_mm, psi_deg=psi_deg)
        for k, v in vals.items():
            if not math.isfinite(float(v)):
                raise ValueError(f"kim2016 parameter {k} must be a finite number, got {v}")
        for k in ("alpha_deg", "beta_deg", "gamma_deg", "delta_deg"):
            if not 0.0 < vals[k] < 180.0:
                raise ValueError(f"kim2016 link angle {k} must lie in (0, 180) deg, got {vals[k]}")
        if math.hypot(d1_mm, d2_mm) <= 0.0:
            raise ValueError("kim2016 needs r = sqrt(d1^2 + d2^2) > 0 (Eq. 1)")
        self._user = {k: float(v) for k, v in vals.items()}
        r = math.radians
        self.geometry = dict(alpha=r(alpha_deg), beta=r(beta_deg), gamma=r(gamma_deg), delta=r(delta_deg),
                             eta=r(eta_deg), psi=r(psi_deg), d1=float(d1_mm), d2=float(d2_mm))
        self.r = math.hypot(d1_mm, d2_mm)  # Eq. 1
        self.focal_length_mm = float(focal_length_mm)  # transducer face to focus (drawing)
        self.arc_radius_mm = float(arc_radius_mm)  # the SPM arcs' radius (drawing)
        self.joints = list(joints) if joints is not None else [
            Joint(nm, kind, lo, hi, SPEED_MM_S if kind == "prismatic" else SPEED_DEG_S)
            for nm, kind, lo, hi in JOINT_LIMITS
        ]
        # limits with a 1e-9 tolerance, as plain floats for the IK's hot loop
        self._lo = [float(v) - 1e-9 for v in self.lower]
        self._hi = [float(v) + 1e-9 for v in self.upper]
        self._home = tuple(float(v) for v in self.home())
        self._precompute()
        self._build_pinocchio()

    # --- description -------------------------------------------------------------------
    def perturbed(self, rng: np.random.Generator, link_angle_deg: float, link_length_mm: float) -> "Kim2016":
        """The SPM's closure is analytic (Eq. 8): perturb the parameters it is built from."""
        p = self.params
        kw = {k: p[k] + rng.normal(0.0, link_angle_deg)
              for k in ("alpha_deg", "beta_deg", "gamma_deg", "delta_deg", "eta_deg", "psi_deg")}
        kw.update({k: p[k] + rng.normal(0.0, link_length_mm) for k in ("d1_mm", "d2_mm")})
        return Kim2016(**kw, head_from_robot=self.head_from_robot, joints=list(self.joints),
                       focal_length_mm=self.focal_length_mm)

    @property
    def params(self) -> dict[str, float]:
        return dict(self._user, r_mm=self.r)

    def _precompute(self) -> None:
        g = self.geometry
        self._ca, self._sa = math.cos(g["alpha"]), math.sin(g["alpha"])
        self._cb, self._sb = math.cos(g["beta"]), math.sin(g["beta"])
        self._cg = math.cos(g["gamma"])
        self._cd, self._sd = math.cos(g["delta"]), math.sin(g["delta"])
        self._ce, self._se = math.cos(g["eta"]), math.sin(g["eta"])
        self._cp, self._sp = math.cos(g["psi"]), math.sin(g["psi"])
        ca, sa, cb, sb, cp, sp = self._ca, self._sa, self._cb, self._sb, self._cp, self._sp
        d1, d2 = g["d1"], g["d2"]
        # Eq. 15's constants; a1 = k1 c(phi1) - k2 s(phi1) + k3, a2 = k2b c(phi1) + k4 s(phi1)
        self._a3 = -sa * sb * d1 - cb * cp * sa * d2
        self._a4 = sa * sp * d2
        self._a5 = ca * cb * d1 - ca * cp * sb * d2
        self._k1 = ca * sb * d1 + ca * cb * cp * d2
        self._k2 = ca * sp * d2
        self._k3 = cb * sa * d1 - cp * sa * sb * d2
        self._k4 = sb * d1 + cb * cp * d2
        self._k2b = sp * d2
        self._rho, self._mu = math.hypot(self._a3, self._a4), math.atan2(self._a4, self._a3)
        if self._rho < 1e-9:
            raise ValueError("kim2016 geometry is degenerate: phi1 does not move P3 off its cone "
                             "(a3 = a4 = 0 in Eq. 15); change d1, d2 or psi")

    def urdf(self) -> str:
        return build_urdf(self.geometry, self.focal_length_mm, visual=True, arc_radius_mm=self.arc_radius_mm)

    def urdf_configuration(self, q: np.ndarray) -> dict[str, float]:
        cfg = super().urdf_configuration(q)
        phi1 = self.phi1(q)
        cfg["phi1"] = phi1
        cfg["phi2"] = self._phi2(q[0], q[1], phi1)
        return cfg

    # --- kinematics ----------------------------------------------------------------------
    def phi1(self, q: np.ndarray) -> float:
        """The passive phi1 at q (Eq. 8, + sign), rad."""
        t1, t2 = self._unpack(q)[:2]
        return self._closure(t1, t2)

    def _phi2(self, theta1: float, theta2: float, phi1: float) -> float:
        """Right leg's passive angle: turns its distal arc onto n (drawing only).
        n in the right elbow's frame is Ry(-delta) Rz(-theta2) Ry(-eta) n."""
        n = _spm_scalar(self.geometry, theta1, theta2, phi1)[2]
        ce, se, cd, sd = self._ce, self._se, self._cd, self._sd
        c2, s2 = math.cos(theta2), math.sin(theta2)
        mx, my, mz = ce * n[0] - se * n[2], n[1], se * n[0] + ce * n[2]
        ax, ay = c2 * mx + s2 * my, -s2 * mx + c2 * my
        return math.atan2(ay, cd * ax - sd * mz)

    def _build_pinocchio(self) -> None:
        self._model = pin.buildModelFromXML(build_urdf(self.geometry, self.focal_length_mm, visual=False))
        self._data = self._model.createData()
        m = self._model
        self._tool_id = m.getFrameId("tool")
        names = _JOINT_NAMES
        self._iq = {nm: m.joints[m.getJointId(nm)].idx_q for nm in names}
        self._iv = {nm: m.joints[m.getJointId(nm)].idx_v for nm in names}
        self._jcols = [self._iv[nm] for nm in ("theta1", "phi1", "theta3", "theta4", "d")]
        self._jcols_leading = self._jcols == [0, 1, 2, 3, 4]
        self._chain = np.eye(5)
        order = sorted(names, key=lambda nm: self._iq[nm])
        assert [self._iq[nm] for nm in order] == list(range(m.nq)), "all joints must be 1-dof"
        self._perm = [names.index(nm) for nm in order]
        self._perm_identity = self._perm == list(range(len(names)))
        self._link_ids = {f.name: i for i, f in enumerate(m.frames) if f.type == pin.FrameType.BODY}

    def _unpack(self, q) -> tuple[float, float, float, float, float]:
        try:
            t1, t2, t3, t4, d = q.tolist() if isinstance(q, np.ndarray) else [float(v) for v in q]
        except (TypeError, ValueError):
            raise ValueError("kim2016 needs 5 joint values (theta1, theta2, theta3, theta4, d)") from None
        if not math.isfinite(t1 + t2 + t3 + t4 + d):
            raise ValueError("kim2016 joint values must be finite numbers (got NaN or inf)")
        return t1, t2, t3, t4, d

    def _closure(self, t1: float, t2: float, deriv: bool = False):
        """phi1 (Eq. 8, + sign) and, with `deriv`, d phi1 / d theta1, d theta2. The same
        closure as `closure_phi1`, written with w2 expressed in F1 (P = s_beta v_x,
        Q = s_beta v_y, R = c_gamma - c_beta v_z, v = A01^T w2) because it is cheaper; the
        derivatives by implicit differentiation of F = n . w2 - c_gamma = 0."""
        ca, sa, sb, cb = self._ca, self._sa, self._sb, self._cb
        ce, se, cd, sd = self._ce, self._se, self._cd, self._sd
        c1, s1, c2, s2 = math.cos(t1), math.sin(t1), math.cos(t2), math.sin(t2)
        w2x, w2y, w2z = ce * c2 * sd + se * cd, s2 * sd, -se * c2 * sd + ce * cd
        ux, uy = c1 * w2x + s1 * w2y, -s1 * w2x + c1 * w2y  # Rz(-theta1) w2
        vx, vz = ca * ux - sa * w2z, sa * ux + ca * w2z  # Ry(-alpha)
        P, Q, R = sb * vx, sb * uy, self._cg - cb * vz
        rho = math.hypot(P, Q)
        if rho < 1e-12 or abs(R) > rho:
            raise ClosureError(
                f"theta1={math.degrees(t1):.3f} deg, theta2={math.degrees(t2):.3f} deg do not assemble the "
                "five-bar (Eq. 8 has no real phi1); move them closer together")
        phi1 = _wrap(math.atan2(Q, P) + math.acos(R / rho))
        if not deriv:
            return phi1
        cf, sf = math.cos(phi1), math.sin(phi1)
        f_p = sb * (-sf * vx + cf * uy)  # dF/dphi1 = (w1 x n) . w2
        if abs(f_p) < 1e-12:
            raise ValueError("kim2016 SPM is at a parallel singularity (w1, w2, n coplanar): no Jacobian")
        nx0, ny0 = ca * cf * sb + sa * cb, sf * sb
        nx, ny, nz = c1 * nx0 - s1 * ny0, s1 * nx0 + c1 * ny0, -sa * cf * sb + ca * cb
        f_t1 = -ny * w2x + nx * w2y  # (u1 x n) . w2
        f_t2 = nx * (-ce * w2y) + ny * (ce * w2x - se * w2z) + nz * (se * w2y)  # n . (u2 x w2)
        return phi1, -f_t1 / f_p, -f_t2 / f_p

    def _pin_q(self, q, right_leg: bool = False, deriv: bool = False):
        """Pinocchio configuration of the open chain, phi1 from the closure (Eq. 8). The
        right leg's phi2 does not move the tool: computed only when drawing (`right_leg`)."""
        t1, t2, t3, t4, d = self._unpack(q)
        c = self._closure(t1, t2, deriv)
        phi1 = c[0] if deriv else c
        phi2 = self._phi2(t1, t2, phi1) if right_leg else 0.0
        vals = (t1, phi1, t3, t4, d, t2, phi2)  # the order of `_JOINT_NAMES`
        return np.array(vals if self._perm_identity else [vals[i] for i in self._perm]), c

    def fk_jacobian(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(robot_from_tool, 6x5 Jacobian) in one pass."""
        x, c = self._pin_q(q, deriv=True)
        m, dt = self._model, self._data
        J = pin.computeFrameJacobian(m, dt, x, self._tool_id, pin.LOCAL_WORLD_ALIGNED)
        T = pin.updateFramePlacement(m, dt, self._tool_id).homogeneous
        return T, self._actuated_jacobian(J, c[1], c[2])

    def fk(self, q: np.ndarray) -> np.ndarray:
        x, _ = self._pin_q(q)
        pin.forwardKinematics(self._model, self._data, x)
        return pin.updateFramePlacement(self._model, self._data, self._tool_id).homogeneous

    def fk_links(self, q: np.ndarray) -> dict[str, np.ndarray]:
        x, _ = self._pin_q(q, right_leg=True)
        pin.framesForwardKinematics(self._model, self._data, x)
        return {nm: self._data.oMf[i].homogeneous.copy() for nm, i in self._link_ids.items()}

    def closure_derivatives(self, q: np.ndarray) -> tuple[float, float]:
        """d phi1 / d theta1, d phi1 / d theta2 by implicit differentiation of the closure
        F = n(theta1, phi1) . w2(theta2) - cos(gamma) = 0 (Eq. 8), F_phi1 = (w1 x n) . w2."""
        t1, t2 = self._unpack(q)[:2]
        return self._closure(t1, t2, deriv=True)[1:]

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        x, c = self._pin_q(q, deriv=True)
        J = pin.computeFrameJacobian(self._model, self._data, x, self._tool_id, pin.LOCAL_WORLD_ALIGNED)
        return self._actuated_jacobian(J, c[1], c[2])

    def _actuated_jacobian(self, J: np.ndarray, dp1: float, dp2: float) -> np.ndarray:
        """Chain rule through the closure: Pinocchio's columns (theta1, phi1, theta3, theta4,
        d) times d(theta1, phi1, ...)/d(theta1, theta2, ...), i.e. the identity with row
        phi1 = (dp1, dp2, 0, 0, 0); theta2 moves the tool only through phi1."""
        C = self._chain
        C[1, 0], C[1, 1] = dp1, dp2
        return J[:, :5] @ C if self._jcols_leading else J[:, self._jcols] @ C

    def transmissibility(self, q: np.ndarray) -> float:
        return transmissibility_index(float(q[0]), float(q[1]), self.geometry)

    # --- inverse kinematics (Eq. 10-24) ------------------------------------------------------
    def ik_all(self, focus: np.ndarray, beam: np.ndarray) -> tuple[list[np.ndarray], str]:
        """Every joint solution (any limits) putting the focus P6 at `focus` with the beam
        along `beam` (robot frame), and, if there is none, why. Kim & Lee 2016 Eq. 10-24."""
        sols, why = self._ik_tuples(focus, beam)
        return [np.array(s[:5]) for s in sols], why

    def ik_paper(self, focus: np.ndarray, beam: np.ndarray) -> np.ndarray | None:
        """The paper's own branch (Eq. 12 "-", Eq. 15 "+", Eq. 17 as printed, Eq. 23-24
        principal values), if it exists and is in the Eq. 8 "+" mode; else None."""
        sols, _ = self._ik_tuples(focus, beam)
        return np.array(sols[0][:5]) if sols and sols[0][6] == 0 else None

    def _ik_tuples(self, focus, beam, lo=None, hi=None) -> tuple[list[tuple], str]:
        """Solutions as tuples (theta1, theta2, theta3, theta4, d, singularity measure,
        branch); branch = 8 i_t + 4 i_phi1 + 2 i_theta2 + i_rrp, 0 = the paper's branch.
        With limits `lo`, `hi` (internal units) branches outside them are pruned early and
        angles are taken modulo 2 pi into the limits; without, angles are in [-pi, pi)."""
        px, py, pz = (focus.tolist() if isinstance(focus, np.ndarray) else [float(v) for v in focus])
        sx, sy, sz = (beam.tolist() if isinstance(beam, np.ndarray) else [float(v) for v in beam])
        ns = math.sqrt(sx * sx + sy * sy + sz * sz)
        if not (math.isfinite(ns) and ns > 1e-12 and math.isfinite(px + py + pz)):
            raise ValueError("kim2016 IK needs a finite focus and a non-zero finite beam direction")
        sx, sy, sz = sx / ns, sy / ns, sz / ns
        r = self.r
        # Eq. 10-12: P3 = p + t s on the sphere |P3| = r, t < 0 (P3 behind the focus).
        ps = px * sx + py * sy + pz * sz
        disc = ps * ps + r * r - (px * px + py * py + pz * pz)
        if disc < 0.0:
            return [], (f"the beam line passes {math.sqrt(-disc + 0.0):.1f} mm too far from P0 to meet the "
                        f"sphere r = {r:.1f} mm that the RRP centre P3 moves on")
        sq = math.sqrt(disc)
        ts = [t for t in (-ps - sq, -ps + sq) if t < -1e-9]  # Eq. 12's "-" sign first
        if not ts:
            return [], "the focus lies outside the sphere r of P3 on the wrong side (d would be negative)"
        prune = lo is not None
        if prune:
            lo1, lo2, lo3, lo4, lod = lo
            hi1, hi2, hi3, hi4, hid = hi
        sols: list[tuple] = []
        why = ""
        ca, sa, cb, sb, cg = self._ca, self._sa, self._cb, self._sb, self._cg
        cp, sp, ce, se, cd, sd = self._cp, self._sp, self._ce, self._se, self._cd, self._sd
        k1, k2, k3, k4, k2b = self._k1, self._k2, self._k3, self._k4, self._k2b
        a5, rho, mu = self._a5, self._rho, self._mu
        atan2, cos, sin, hypot, acos = math.atan2, math.cos, math.sin, math.hypot, math.acos
        for it, t in enumerate(ts):
            d = -t  # Eq. 22: |P3 P6|
            if prune and not lod <= d <= hid:
                continue
            qx, qy, qz = px + t * sx, py + t * sy, pz + t * sz  # P3, Eq. 10
            k = (qz - a5) / rho
            if abs(k) > 1.0:
                why = "P3 would need a z0 height the left SPM leg cannot give (Eq. 15 has no real root)"
                continue
            eps = acos(k)
            for ip, phi1 in enumerate((mu + eps, mu - eps)):  # Eq. 15 is the "+" root; both solve
                cf, sf = cos(phi1), sin(phi1)
                a1 = k1 * cf - k2 * sf + k3
                a2 = k2b * cf + k4 * sf
                th1 = atan2(-a2 * qx + a1 * qy, a1 * qx + a2 * qy)  # Eq. 14
                if prune:
                    th1 = _into(th1, lo1, hi1)
                    if th1 is None:
                        continue
                c1, s1 = cos(th1), sin(th1)
                # n = z2 = R02 z (Eq. 16), R02 = Rz(th1) Ry(alpha) Rz(phi1) Ry(beta).
                nx0, ny0 = ca * cf * sb + sa * cb, sf * sb
                nx, ny, nz = c1 * nx0 - s1 * ny0, s1 * nx0 + c1 * ny0, -sa * cf * sb + ca * cb
                # Eq. 17: the right leg's elbow w2 . n = cos(gamma); n' = Ry(-eta) n.
                mx, mz = ce * nx - se * nz, se * nx + ce * nz
                b1 = (cg - cd * mz) / sd
                rm = hypot(mx, ny)
                if rm < 1e-12 or abs(b1) > rm:
                    why = "the right SPM leg cannot reach the distal axis this pose needs (Eq. 17 has no real root)"
                    continue
                zeta, e2 = atan2(ny, mx), acos(b1 / rm)
                w1x, w1y = c1 * sa, s1 * sa
                jq1 = -w1y * nx + w1x * ny  # (u1 x w1) . n
                # (w1 x n), for the assembly-mode test below.
                cx, cy, cz = w1y * nz - ca * ny, ca * nx - w1x * nz, w1x * ny - w1y * nx
                rrp = None
                for i2, th2 in enumerate((zeta - e2, zeta + e2)):  # Eq. 17 is the "-" root
                    if prune:
                        th2 = _into(th2, lo2, hi2)
                        if th2 is None:
                            continue
                    else:
                        th2 = _wrap(th2)
                    c2, s2 = cos(th2), sin(th2)
                    w2x, w2y, w2z = ce * c2 * sd + se * cd, s2 * sd, -se * c2 * sd + ce * cd
                    # Eq. 8's "+" sign is the mode with (w1 x n) . w2 < 0 (dF/dphi1 < 0).
                    fp = cx * w2x + cy * w2y + cz * w2z
                    if fp >= 0.0:
                        why = "the only SPM assemblies for this pose are in the other working mode (Eq. 8, - sign)"
                        continue
                    if rrp is None:
                        # Eq. 18-24 with p' = A03^-1 p6 = d (x3.s, y3.s, z3.s) as p6 - p3 = -t s;
                        # x3, y3 = R02 Rz(psi) x, y.
                        xx0, xy0, xz0 = ca * cf * cb - sa * sb, sf * cb, -sa * cf * cb - ca * sb
                        yx0, yy0, yz0 = -ca * sf, cf, sa * sf
                        xs = (c1 * xx0 - s1 * xy0) * sx + (s1 * xx0 + c1 * xy0) * sy + xz0 * sz  # x2 . s
                        ys = (c1 * yx0 - s1 * yy0) * sx + (s1 * yx0 + c1 * yy0) * sy + yz0 * sz  # y2 . s
                        bx, by = cp * xs + sp * ys, -sp * xs + cp * ys
                        bz = nx * sx + ny * sy + nz * sz
                        cth4 = hypot(by, bz)
                        th4a = atan2(-bx, cth4)  # Eq. 24
                        th3a = atan2(by, -bz)  # Eq. 23
                        rrp = []
                        for ir, (th3, th4) in enumerate(((th3a, th4a), (th3a + math.pi, math.pi - th4a))):
                            if prune:
                                th3, th4 = _into(th3, lo3, hi3), _into(th4, lo4, hi4)
                                if th3 is None or th4 is None:
                                    continue
                            else:
                                th3, th4 = _wrap(th3), _wrap(th4)
                            rrp.append((ir, th3, th4))
                    if not rrp:
                        continue
                    # Singularity measures: parallel (fp), each leg stretched/folded
                    # ((u_i x w_i) . n, the J_q of Eq. 25), RRP gimbal (cos theta4), d.
                    jq2 = (-ce * w2y) * nx + (ce * w2x - se * w2z) * ny + (se * w2y) * nz
                    sing = min(-fp, abs(jq1), abs(jq2), cth4, d)
                    t1o = th1 if prune else _wrap(th1)
                    for ir, th3, th4 in rrp:
                        sols.append((t1o, th2, th3, th4, d, sing, 8 * it + 4 * ip + 2 * i2 + ir))
        return sols, why

    def singularity(self, q: np.ndarray) -> str:
        """Why q is (too near) a singular configuration, or "" if it is not."""
        w1, w2, n = _spm_scalar(self.geometry, float(q[0]), float(q[1]), self.phi1(q))
        if abs(_dot(_cross(w1, n), w2)) < _SINGULAR_TOL:
            return "the SPM is at a parallel singularity (its elbow axes w1, w2 and the distal axis n are coplanar)"
        u2 = (self._se, 0.0, self._ce)
        if min(abs(_dot(_cross((0.0, 0.0, 1.0), w1), n)), abs(_dot(_cross(u2, w2), n))) < _SINGULAR_TOL:
            return "an SPM leg is fully stretched or folded (edge of the SPM workspace)"
        if abs(math.cos(q[3])) < _SINGULAR_TOL:
            return "theta4 = +-90 deg: the beam lies along the theta3 axis and theta3 is undetermined"
        if q[4] < _SINGULAR_TOL:
            return "d = 0: the focus sits on P3 and the beam direction is undetermined"
        return ""

    def ik(self, robot_from_tool: np.ndarray, near: np.ndarray | None = None) -> IKResult:
        T = np.asarray(robot_from_tool, float)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise ValueError("robot_from_tool must be a finite 4x4 matrix")
        return self.ik_focus(T[:3, 3], T[:3, 2], near)

    def ik_focus(self, focus_mm: np.ndarray, direction: np.ndarray, near: np.ndarray | None = None) -> IKResult:
        ref = self._home if near is None else self._unpack(near)
        inside, _ = self._ik_tuples(focus_mm, direction, self._lo, self._hi)
        if not inside:
            sols, why = self._ik_tuples(focus_mm, direction)
            if not sols:
                return IKResult(IKStatus.OUT_OF_REACH, message=f"kim2016 cannot reach this focus and beam: {why}")
            best = np.array(min(sols, key=lambda s: _joint_distance(s, ref))[:5])
            user = self.to_user(best)
            bad = [f"{j.name}={user[i]:.2f} {j.unit} (limits {j.lower:g}..{j.upper:g})"
                   for i, j in enumerate(self.joints) if not self._lo[i] <= best[i] <= self._hi[i]]
            return IKResult(IKStatus.JOINT_LIMIT,
                            message="kim2016 reaches this pose only outside its joint limits: " + "; ".join(bad))
        if len(inside) > 1:
            inside.sort(key=lambda s: _joint_distance(s, ref))
        regular = [np.array(s[:5]) for s in inside if s[5] > _SINGULAR_TOL]
        if not regular:
            return IKResult(IKStatus.SINGULAR, solutions=[np.array(s[:5]) for s in inside],
                            message=f"kim2016 reaches this pose only at a singularity: {self.singularity(inside[0][:5])}")
        return IKResult(IKStatus.OK, q=regular[0], solutions=regular)


def _joint_distance(a, b) -> float:
    # angles in rad and d in mm: weigh 1 rad like 50 mm so neither dominates
    return (2500.0 * ((a[0] - b[0]) ** 2 + (a[1] - b[1]) ** 2 + (a[2] - b[2]) ** 2 + (a[3] - b[3]) ** 2)
            + (a[4] - b[4]) ** 2)


# --- URDF ----------------------------------------------------------------------------------
def _arc_visuals(radius: float, angle: float, thickness: float, n: int = 6) -> str:
    """Cylinders along a spherical arc from z to Ry(angle) z, radius `radius` (in the
    link's x-z plane)."""
    out = []
    for i in range(n):
        a0, a1 = angle * i / n, angle * (i + 1) / n
        p0 = np.array([radius * math.sin(a0), 0, radius * math.cos(a0)])
        p1 = np.array([radius * math.sin(a1), 0, radius * math.cos(a1)])
        mid, ch = 0.5 * (p0 + p1), p1 - p0
        pitch = math.atan2(ch[0], ch[2])
        out.append(
            f'<visual><origin xyz="{mid[0]:.6f} {mid[1]:.6f} {mid[2]:.6f}" rpy="0 {pitch:.9f} 0"/>'
            f'<geometry><cylinder radius="{thickness:.3f}" length="{np.linalg.norm(ch) + 1.0:.6f}"/></geometry>'
            '<material name="arc"><color rgba="0.55 0.6 0.7 1"/></material></visual>'
        )
    return "".join(out)


def _box(xyz, size, rgba="0.3 0.3 0.35 1", rpy=(0, 0, 0)) -> str:
    return (f'<visual><origin xyz="{xyz[0]:.6f} {xyz[1]:.6f} {xyz[2]:.6f}" '
            f'rpy="{rpy[0]:.9f} {rpy[1]:.9f} {rpy[2]:.9f}"/>'
            f'<geometry><box size="{size[0]:.3f} {size[1]:.3f} {size[2]:.3f}"/></geometry>'
            f'<material name="m{abs(hash((tuple(xyz), tuple(size)))) % 10**8}"><color rgba="{rgba}"/></material></visual>')


def _cyl(z0: float, length: float, radius: float, rgba: str, xyz=(0.0, 0.0)) -> str:
    return (f'<visual><origin xyz="{xyz[0]:.6f} {xyz[1]:.6f} {z0 + 0.5 * length:.6f}" rpy="0 0 0"/>'
            f'<geometry><cylinder radius="{radius:.3f}" length="{length:.6f}"/></geometry>'
            f'<material name="c{abs(hash((z0, length, radius))) % 10**8}"><color rgba="{rgba}"/></material></visual>')


def build_urdf(g: dict[str, float], focal_length_mm: float = 35.0, visual: bool = True,
               arc_radius_mm: float = ARC_RADIUS_MM) -> str:
    """The open chain F0 -theta1- -phi1- F2 - F3 -theta3- -theta4- -d- F6 - tool, plus the
    right leg (theta2, passive phi2) as a second branch, lengths in mm. Frames named F2..F6
    equal the paper's; `tool` is F6 turned half a turn about x (z along the beam). The
    passive joints are revolute with wide limits: drive them from the closure. Visuals:
    the SPM's arcs at `arc_radius_mm` around P0 (servos under them), a strut down the
    distal axis n to the RRP block at P3, the transducer on the stage."""
    d1, d2 = g["d1"], g["d2"]
    psi = g["psi"]
    R = float(arc_radius_mm)
    big = 4.0 * math.pi

    def link(name: str, vis: str = "") -> str:
        return f'<link name="{name}">{vis if visual else ""}</link>'

    def joint(name, kind, parent, child, xyz=(0, 0, 0), rpy=(0, 0, 0), axis=(0, 0, 1), lim=(-big, big)):
        s = (f'<joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/>'
             f'<origin xyz="{xyz[0]:.17g} {xyz[1]:.17g} {xyz[2]:.17g}" rpy="{rpy[0]:.17g} {rpy[1]:.17g} {rpy[2]:.17g}"/>')
        if kind != "fixed":
            s += (f'<axis xyz="{axis[0]:g} {axis[1]:g} {axis[2]:g}"/>'
                  f'<limit lower="{lim[0]:.9g}" upper="{lim[1]:.9g}" effort="10" velocity="10"/>')
        return s + "</joint>"

    motor, pin_c = "0.15 0.15 0.18 1", "0.7 0.7 0.75 1"
    e = g["eta"]
    parts = [
        '<?xml version="1.0"?><robot name="kim2016">',
        link("F0", _cyl(R - 22.0, 22.0, 14.0, motor)  # theta1 servo on its axis, under the arc
             + _box((math.sin(e) * (R - 11.0), 0, math.cos(e) * (R - 11.0)), (30, 30, 22), motor,
                    rpy=(0, e, 0))),  # theta2 servo on the Ry(eta) axis
        joint("theta1", "revolute", "F0", "left_proximal"),
        link("left_proximal", _arc_visuals(R, g["alpha"], 4.0)),
        joint("phi1", "revolute", "left_proximal", "left_distal", rpy=(0, g["alpha"], 0)),
        link("left_distal", _cyl(R - 4.0, 16.0, 5.0, pin_c) + _arc_visuals(R + 8.0, g["beta"], 4.0)),
        joint("F2_fixed", "fixed", "left_distal", "F2", rpy=(0, g["beta"], 0)),
        link("F2", _cyl(d1, R + 20.0 - d1, 5.0, pin_c)  # the distal joint's strut down n to the RRP
             + _box((0.5 * d2 * math.cos(psi), 0.5 * d2 * math.sin(psi), d1), (abs(d2) + 10.0, 10.0, 10.0),
                    rpy=(0, 0, psi))),
        joint("F3_fixed", "fixed", "F2", "F3", xyz=(d2 * math.cos(psi), d2 * math.sin(psi), d1), rpy=(0, 0, psi)),
        link("F3", _box((0, 0, 0), (26, 18, 18))),  # theta3 servo, axis x3
        joint("theta3", "revolute", "F3", "F4", axis=(1, 0, 0)),
        link("F4", _box((0, 0, 0), (14, 26, 14), "0.25 0.25 0.3 1")),  # theta4 servo, axis y4
        joint("theta4", "revolute", "F4", "F5", axis=(0, 1, 0)),
        link("F5", _cyl(-6.0, 12.0, 4.0, "0.6 0.6 0.6 1")),
        joint("d", "prismatic", "F5", "F6", axis=(0, 0, -1), lim=(-1000.0, 1000.0)),
        # The transducer rides the stage; its face sits focal_length_mm behind the focus.
        link("F6", _cyl(focal_length_mm, 12.0, 20.0, "0.85 0.55 0.1 1")
             + _cyl(0.0, focal_length_mm, 0.8, "0.9 0.1 0.1 1")),
        joint("tool_fixed", "fixed", "F6", "tool", rpy=(math.pi, 0, 0)),
        link("tool"),
        # Right leg: drawn and moved, not part of the tool's chain.
        joint("theta2", "revolute", "F0", "right_proximal", rpy=(0, e, 0)),
        link("right_proximal", _arc_visuals(R, g["delta"], 4.0)),
        joint("phi2", "revolute", "right_proximal", "right_distal", rpy=(0, g["delta"], 0)),
        link("right_distal", _cyl(R - 4.0, 24.0, 5.0, pin_c) + _arc_visuals(R + 16.0, g["gamma"], 4.0)),
        "</robot>",
    ]
    return "".join(parts)
