"""Aiming errors for a hand-held (or robot-held) tool: the live pose against the planned one,
split the way an operator acts on them.

Given the planned `image_from_tool` P and the live one L (tracker pose through the
registration), with the tool frame of ARCHITECTURE.md (origin at the coil's contact centre or the
transducer's focus, z into the head):

- scalp offset: the live origin's offset from the planned origin in the planned tangent
  plane (planned tool x/y components, mm) and its length, "distance along the scalp";
- depth: the offset along the planned z (mm, positive = deeper, into the head);
- tilt: the angle between the planned and live tool axes (z);
- self-rotation (twist): the rotation about the tool axis left after the tilt is removed,
  by the swing-twist split of P^-1 L about z (signed, degrees);
- line of stimulation: the distance from the target point to the live tool axis (the line
  the coil's field or the beam follows), and the target's depth along that axis.

A navigator shows these because each is fixed by a different hand motion (slide, press,
tip, turn); Kim & Lee 2016 (Sec. IV-B) report that operators who see all errors at
once still struggle to bring position and angle below 5 mm / 5 deg together.

Also returned: the plain 3-D position error and the full rotation angle, the figures of the
paper's Fig. 9.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np


@dataclass(frozen=True)
class AimingTolerance:
    """When the tool counts as on target. `twist_deg=None`: self-rotation does not matter
    (an axially symmetric transducer); `line_mm=None`: the line distance is shown, not gated."""

    scalp_mm: float = 2.0
    depth_mm: float = 2.0
    tilt_deg: float = 3.0
    twist_deg: float | None = 5.0
    line_mm: float | None = None

    def __post_init__(self) -> None:
        for name in ("scalp_mm", "depth_mm", "tilt_deg", "twist_deg", "line_mm"):
            v = getattr(self, name)
            if v is None and name in ("twist_deg", "line_mm"):
                continue
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"aiming tolerance {name} = {v!r} must be a positive number")


@dataclass(frozen=True)
class AimingErrors:
    scalp_x_mm: float  # live origin - planned origin, along planned tool x
    scalp_y_mm: float  # ... along planned tool y
    scalp_mm: float  # |(x, y)|: distance from the target along the scalp
    depth_mm: float  # along planned tool z, + = deeper
    tilt_deg: float  # angle between tool axes, [0, 180]
    twist_deg: float  # self-rotation about the axis, (-180, 180]
    line_mm: float  # distance from the target point to the live tool axis
    target_depth_mm: float  # target's coordinate along the live axis, from the live origin
    position_mm: float  # 3-D distance between origins
    angle_deg: float  # full rotation angle between the poses
    on_target: bool
    within: dict  # name -> bool for each gated error

    def as_dict(self) -> dict:
        return asdict(self)

    def worst(self, tol: AimingTolerance) -> str | None:
        """The error furthest beyond its tolerance (as a multiple of it), or None on target."""
        ratios = {k: v for k, v in _ratios(self, tol).items() if v > 1.0}
        return max(ratios, key=ratios.get) if ratios else None


def _check_pose(T, name: str) -> np.ndarray:
    T = np.asarray(T, dtype=float)
    if T.shape != (4, 4) or not np.isfinite(T).all():
        raise ValueError(f"{name} must be a finite 4x4 pose matrix")
    R = T[:3, :3]
    if np.abs(R.T @ R - np.eye(3)).max() > 1e-6 or np.linalg.det(R) < 0:
        raise ValueError(f"{name} is not a rigid transform (its rotation part is not orthonormal)")
    return T


def swing_twist_z(R: np.ndarray) -> tuple[float, float]:
    """Split a rotation R = swing @ twist, twist about z and swing about an axis in the x-y
    plane; returns (swing angle, twist angle) in radians, twist signed in (-pi, pi]."""
    # Quaternion of R (Shepperd's branch-free enough form through the trace and diagonal).
    w = math.sqrt(max(0.0, 1.0 + R[0, 0] + R[1, 1] + R[2, 2])) / 2.0
    z = math.sqrt(max(0.0, 1.0 - R[0, 0] - R[1, 1] + R[2, 2])) / 2.0
    z = math.copysign(z, R[1, 0] - R[0, 1]) if w > 1e-9 else z
    # twist quaternion = normalise(w, 0, 0, z); swing is then the tilt of the z axis.
    twist = 2.0 * math.atan2(z, w)
    if twist > math.pi:
        twist -= 2.0 * math.pi
    swing = math.acos(max(-1.0, min(1.0, float(R[2, 2]))))
    return swing, twist


def aiming_errors(
    planned_image_from_tool,
    live_image_from_tool,
    target_mm=None,
    tolerance: AimingTolerance | None = None,
) -> AimingErrors:
    """Errors of the live tool pose against the planned one (both image_from_tool, mm).

    target_mm: the brain target the line of stimulation must pass through (image mm); by
    default the planned tool origin (the transducer's focus).
    """
    P = _check_pose(planned_image_from_tool, "planned image_from_tool")
    L = _check_pose(live_image_from_tool, "live image_from_tool")
    tol = AimingTolerance() if tolerance is None else tolerance
    target = P[:3, 3] if target_mm is None else np.asarray(target_mm, float)
    if target.shape != (3,) or not np.isfinite(target).all():
        raise ValueError("target_mm must be a finite 3-vector (image mm)")
    d = P[:3, :3].T @ (L[:3, 3] - P[:3, 3])
    R_rel = P[:3, :3].T @ L[:3, :3]
    swing, twist = swing_twist_z(R_rel)
    # Tilt straight from the axes (same as the swing angle, better conditioned near 0).
    cz = float(np.clip(P[:3, 2] @ L[:3, 2], -1.0, 1.0))
    sz = float(np.linalg.norm(np.cross(P[:3, 2], L[:3, 2])))
    tilt = math.atan2(sz, cz)
    r = target - L[:3, 3]
    along = float(r @ L[:3, 2])
    line = float(np.linalg.norm(r - along * L[:3, 2]))
    ang = _angle(R_rel)
    vals = dict(
        scalp_x_mm=float(d[0]), scalp_y_mm=float(d[1]), scalp_mm=float(math.hypot(d[0], d[1])),
        depth_mm=float(d[2]), tilt_deg=math.degrees(tilt), twist_deg=math.degrees(twist),
        line_mm=line, target_depth_mm=along, position_mm=float(np.linalg.norm(d)), angle_deg=math.degrees(ang),
    )
    within = {
        "scalp_mm": vals["scalp_mm"] <= tol.scalp_mm,
        "depth_mm": abs(vals["depth_mm"]) <= tol.depth_mm,
        "tilt_deg": vals["tilt_deg"] <= tol.tilt_deg,
    }
    if tol.twist_deg is not None:
        within["twist_deg"] = abs(vals["twist_deg"]) <= tol.twist_deg
    if tol.line_mm is not None:
        within["line_mm"] = vals["line_mm"] <= tol.line_mm
    return AimingErrors(**vals, on_target=all(within.values()), within=within)


def _angle(R: np.ndarray) -> float:
    """Rotation angle of R in [0, pi], robust near 0 and pi (atan2 of sin and cos)."""
    s = 0.5 * math.sqrt((R[2, 1] - R[1, 2]) ** 2 + (R[0, 2] - R[2, 0]) ** 2 + (R[1, 0] - R[0, 1]) ** 2)
    c = 0.5 * (float(np.trace(R)) - 1.0)
    return math.atan2(s, c)


def _ratios(e: AimingErrors, tol: AimingTolerance) -> dict[str, float]:
    out = {
        "scalp_mm": e.scalp_mm / tol.scalp_mm,
        "depth_mm": abs(e.depth_mm) / tol.depth_mm,
        "tilt_deg": e.tilt_deg / tol.tilt_deg,
    }
    if tol.twist_deg is not None:
        out["twist_deg"] = abs(e.twist_deg) / tol.twist_deg
    if tol.line_mm is not None:
        out["line_mm"] = e.line_mm / tol.line_mm
    return out


def tolerance_ratios(e: AimingErrors, tol: AimingTolerance) -> dict[str, float]:
    """Each gated error as a multiple of its tolerance (<= 1: within)."""
    return _ratios(e, tol)
