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

import math
from pathlib import Path
from typing import Annotated, Literal, Sequence

import numpy as np
import trimesh
from pydantic import AfterValidator, AliasChoices, BaseModel, ConfigDict, Field, model_validator
from pydantic.json_schema import SkipJsonSchema

from stimnav.planning.files.bounded_read import read_text
from stimnav.planning.files.csv_rows import csv_rows

ToolType = Literal["coil", "transducer"]
TOOL_TYPES = ("coil", "transducer")
SURFACES = ("cortex", "skin", "other")


class TargetError(ValueError):
    """A target is malformed or outside the head."""


# A point this far out is no place on or near a head (which spans about +-150 mm); beyond it a
# value like 1e308 would overflow every product an export makes.
MAX_COORD_MM = 1e4


def _finite(v: list[float]) -> list[float]:
    if not all(math.isfinite(x) for x in v):
        raise ValueError("must be finite numbers (no NaN or inf)")
    if max(abs(float(x)) for x in v) > MAX_COORD_MM:
        raise ValueError(f"must be within +-{MAX_COORD_MM:g} mm of the image origin (a head spans about +-150 mm)")
    return v


Vec3 = Annotated[list[float], Field(min_length=3, max_length=3), AfterValidator(_finite)]
_FIELDS = ("name", "point_mm", "entry_mm", "angle_deg", "tool", "notes")


class Target(BaseModel):
    """Where to stimulate, in image mm: the one target type of the planner, the app's session
    and the plan file. `point_mm` is the target (the session file calls it `position_mm`);
    `surface` says how it was placed (on the cortex, under a scalp point, from a file) and is
    the session's, not written to plan files. Built from Python, a bad target raises
    TargetError with one line; read from a file, the file's reader names the field."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, populate_by_name=True, validate_assignment=True)

    name: str = Field(min_length=1)
    point_mm: Vec3 = Field(validation_alias=AliasChoices("point_mm", "position_mm"))
    entry_mm: Vec3 | None = Field(None, description="second point of the line of stimulation")
    angle_deg: float = Field(0.0, description="self-rotation of the handle, see planning.targets.target")
    tool: ToolType = "coil"
    notes: str = ""
    surface: SkipJsonSchema[Literal["cortex", "skin", "other"]] = Field("other", exclude=True)

    def __init__(self, *args, **kw) -> None:
        if len(args) > len(_FIELDS):
            raise TypeError(f"Target takes at most {len(_FIELDS)} positional arguments ({', '.join(_FIELDS)})")
        kw.update(zip(_FIELDS, args))
        if "position_mm" in kw:
            kw["point_mm"] = kw.pop("position_mm")
        super().__init__(**_checked(kw))

    @model_validator(mode="after")
    def _distinct_entry(self) -> "Target":
        if self.entry_mm is not None and np.linalg.norm(np.subtract(self.entry_mm, self.point_mm)) < 1e-6:
            raise ValueError("entry equals the target; give a distinct entry point")
        return self

    @property
    def point(self) -> np.ndarray:
        return np.asarray(self.point_mm, float)

    @property
    def entry(self) -> np.ndarray | None:
        return None if self.entry_mm is None else np.asarray(self.entry_mm, float)


def _checked(kw: dict) -> dict:
    """The constructor's arguments checked with one-line messages, points as lists of floats."""
    name = kw.get("name")
    if not isinstance(name, str) or not name.strip():
        raise TargetError("a target needs a non-empty name")
    kw["point_mm"] = _vec3(kw.get("point_mm"), f"target {name!r} point (point_mm)").tolist()
    if kw.get("entry_mm") is not None:
        e = _vec3(kw["entry_mm"], f"target {name!r} entry (entry_mm)")
        if np.linalg.norm(e - np.asarray(kw["point_mm"])) < 1e-6:
            raise TargetError(f"target {name!r}: entry equals the target; give a distinct entry point")
        kw["entry_mm"] = e.tolist()
    try:
        angle = float(kw.get("angle_deg", 0.0))
    except (TypeError, ValueError):
        raise TargetError(f"target {name!r}: angle_deg must be a number") from None
    if not math.isfinite(angle):
        raise TargetError(f"target {name!r}: angle_deg must be a finite number")
    kw["angle_deg"] = angle
    if kw.get("tool", "coil") not in TOOL_TYPES:
        raise TargetError(f"target {name!r}: tool must be coil or transducer (got {kw['tool']!r})")
    if kw.get("surface", "other") not in SURFACES:
        raise TargetError(f"target {name!r}: surface must be one of {', '.join(SURFACES)} (got {kw['surface']!r})")
    return kw


def _vec3(v, what: str) -> np.ndarray:
    try:
        a = np.asarray(v, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise TargetError(f"{what} must be three numbers [x, y, z] mm") from None
    if a.shape != (3,):
        raise TargetError(f"{what} must be three numbers [x, y, z] mm (got {a.size})")
    if not np.all(np.isfinite(a)):
        raise TargetError(f"{what} must be finite (got NaN or inf)")
    if np.abs(a).max() > MAX_COORD_MM:
        raise TargetError(f"{what} must be within +-{MAX_COORD_MM:g} mm of the image origin (a head spans about +-150 mm)")
    return a


def target_from_coordinates(
    name: str, xyz_mm, *, entry_mm=None, angle_deg: float = 0.0, tool: ToolType = "coil", notes: str = ""
) -> Target:
    return Target(name, xyz_mm, entry_mm, angle_deg, tool, notes)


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
    text = read_text(path, encoding="utf-8-sig", what=str(path))  # utf-8-sig: Excel writes a BOM
    for lineno, row in enumerate(csv_rows(text.splitlines(), str(path)), start=1):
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
            out.append(Target(name, nums[:3], entry, angle, tool))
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
