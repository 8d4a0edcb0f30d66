"""Targets: where to stimulate, from a click, coordinates or a CSV, in image mm.

A target is a point on or in the brain. Options:

- `entry_mm`: a second point that, with the target, defines the line of stimulation (the
  red and blue spheres of Kim & Lee 2016, Sec. III-D). For a transducer the beam
  runs from the entry through the target; a coil ignores it (its axis is set by the scalp).
- `angle_deg`: the tool's self-rotation (Zorn 2012, Sec. III-A: "any value should be
  reachable"). Convention, used by coil and transducer alike:

  * the *handle direction* is the tool frame's +x axis (for a coil: from the coil centre
    towards the handle; for a transducer: its connector/cable side);
  * `angle_deg` is the angle of the handle direction, in the plane perpendicular to the
    tool axis, from the *reference direction* = the posterior direction (image -y, towards
    the inion) projected on that plane;
  * positive angles turn counter-clockwise seen from outside the head looking in
    (right-hand rule about the outward normal). On the vertex (normal +z) +90 deg points
    the handle to the subject's right (+x).
  * Examples: the usual left-M1 orientation (handle backwards and 45 deg away from the
    midline, i.e. posterolateral) is `angle_deg = -45`; right M1 is `+45`.
  * Where the posterior direction is within ~11.5 deg of the tool axis (forehead,
    occiput) the reference is the superior direction (forehead) or inferior (occiput)
    projected instead — see `planning.placement.scalp.reference_direction`.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, Sequence

import numpy as np
import trimesh

ToolType = Literal["coil", "transducer"]
TOOL_TYPES = ("coil", "transducer")


class TargetError(ValueError):
    """A target is malformed or outside the head."""


@dataclass
class Target:
    name: str
    point_mm: np.ndarray
    entry_mm: np.ndarray | None = None
    angle_deg: float = 0.0
    tool: ToolType = "coil"
    notes: str = ""

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name.strip():
            raise TargetError("a target needs a non-empty name")
        self.point_mm = _vec3(self.point_mm, f"target {self.name!r} point")
        if self.entry_mm is not None:
            self.entry_mm = _vec3(self.entry_mm, f"target {self.name!r} entry")
            if np.linalg.norm(self.entry_mm - self.point_mm) < 1e-6:
                raise TargetError(f"target {self.name!r}: entry equals the target; give a distinct entry point")
        if not math.isfinite(float(self.angle_deg)):
            raise TargetError(f"target {self.name!r}: angle_deg must be a finite number")
        self.angle_deg = float(self.angle_deg)
        if self.tool not in TOOL_TYPES:
            raise TargetError(f"target {self.name!r}: tool must be coil or transducer (got {self.tool!r})")


def _vec3(v, what: str) -> np.ndarray:
    try:
        a = np.asarray(v, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise TargetError(f"{what} must be three numbers [x, y, z] mm") from None
    if a.shape != (3,):
        raise TargetError(f"{what} must be three numbers [x, y, z] mm (got {a.size})")
    if not np.all(np.isfinite(a)):
        raise TargetError(f"{what} must be finite (got NaN or inf)")
    return a


def target_from_coordinates(
    name: str, xyz_mm, *, entry_mm=None, angle_deg: float = 0.0, tool: ToolType = "coil", notes: str = ""
) -> Target:
    return Target(name, np.asarray(xyz_mm, float), entry_mm, angle_deg, tool, notes)


def pick(mesh: trimesh.Trimesh, ray_origin, ray_direction) -> np.ndarray:
    """The point where a ray (a click in the 3D view) first meets the mesh, image mm."""
    o = _vec3(ray_origin, "ray origin")
    d = _vec3(ray_direction, "ray direction")
    n = np.linalg.norm(d)
    if n < 1e-12:
        raise TargetError("ray direction must be non-zero")
    loc, _, _ = mesh.ray.intersects_location(o[None], (d / n)[None], multiple_hits=False)
    if len(loc) == 0:
        raise TargetError("the ray misses the surface: click on the mesh")
    return np.asarray(loc[0], float)


def target_from_click(
    mesh: trimesh.Trimesh, ray_origin, ray_direction, name: str, **kw
) -> Target:
    return target_from_coordinates(name, pick(mesh, ray_origin, ray_direction), **kw)


def read_targets_csv(path: str | Path, tool: ToolType = "coil") -> list[Target]:
    """`name,x,y,z[,entry_x,entry_y,entry_z][,angle_deg]` (image mm, deg). A header row
    starting with `name`, blank lines and `#` comments are allowed."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"targets file not found: {path}")
    out: list[Target] = []
    seen: dict[str, int] = {}
    with path.open(newline="", encoding="utf-8-sig") as f:  # Excel writes a BOM
        for lineno, row in enumerate(csv.reader(f), start=1):
            row = [c.strip() for c in row]
            if not row or not any(row) or row[0].startswith("#"):
                continue
            if lineno == 1 and row[0].lower() == "name":
                continue
            where = f"{path}:{lineno}"
            if len(row) not in (4, 5, 7, 8):
                raise TargetError(
                    f"{where}: {len(row)} fields; write name,x,y,z[,entry_x,entry_y,entry_z][,angle_deg]"
                )
            try:
                nums = [float(c) for c in row[1:]]
            except ValueError:
                bad = next(c for c in row[1:] if not _is_float(c))
                raise TargetError(f"{where}: {bad!r} is not a number (coordinates in mm, angle in deg)") from None
            if not all(math.isfinite(x) for x in nums):
                raise TargetError(f"{where}: coordinates must be finite numbers (got NaN or inf)")
            name = row[0]
            if not name:
                raise TargetError(f"{where}: empty target name")
            if name in seen:
                raise TargetError(f"{where}: target name {name!r} repeats line {seen[name]}; names must be unique")
            seen[name] = lineno
            entry = nums[3:6] if len(nums) >= 6 else None
            angle = nums[6] if len(nums) == 7 else (nums[3] if len(nums) == 4 else 0.0)
            try:
                out.append(Target(name, np.array(nums[:3]), None if entry is None else np.array(entry), angle, tool))
            except TargetError as e:
                raise TargetError(f"{where}: {e}") from None
    if not out:
        raise TargetError(f"{path}: no targets (write name,x,y,z per line)")
    return out


def _is_float(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False


def validate_targets(targets: Sequence[Target], skin: trimesh.Trimesh) -> None:
    """Every target (and no entry) must lie inside the head: raise naming the first bad one."""
    if not targets:
        raise TargetError("no targets given")
    names = [t.name for t in targets]
    if len(set(names)) != len(names):
        dup = next(n for n in names if names.count(n) > 1)
        raise TargetError(f"target name {dup!r} is used twice; names must be unique")
    pts = np.array([t.point_mm for t in targets])
    inside = np.asarray(skin.contains(pts), bool)
    if not inside.all():
        t = targets[int(np.flatnonzero(~inside)[0])]
        p = ", ".join(f"{x:.1f}" for x in t.point_mm)
        raise TargetError(
            f"target {t.name!r} at ({p}) mm is outside the head (not inside the skin surface): "
            "check the coordinates are image (RAS) mm of this subject"
        )


__all__ = [
    "TOOL_TYPES",
    "Target",
    "TargetError",
    "ToolType",
    "pick",
    "read_targets_csv",
    "target_from_click",
    "target_from_coordinates",
    "validate_targets",
]
