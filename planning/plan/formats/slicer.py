"""3D Slicer markups (`.mrk.json`) of a plan, written and read back.

Writing (`slicer_markups`, `export_slicer`) follows Slicer's published `markups-schema-v1.0.3.json`
(Slicer/Slicer, Modules/Loadable/Markups/Resources/Schema): top level `@schema` and
`markups`; each markup has `type` (Fiducial, Line, Curve, ...), `name`,
`coordinateSystem` (LPS or RAS), `coordinateUnits` (mm) and `controlPoints`, each with
`id`, `label`, `description`, `position` (3 numbers), `orientation` (9 numbers: a 3x3
matrix whose elements 0, 3, 6 are the object's x axis, i.e. the rotation flattened row
major), `selected`, `locked`, `visibility`, `positionStatus` (defined). We write LPS,
Slicer's default for files: image RAS (x, y, z) becomes (-x, -y, z) and each
orientation R becomes diag(-1, -1, 1) @ R. What goes in: a `targets` point list (each target,
oriented like its tool pose), a `tool poses` point list (tool origins with the tool's
orientation: x handle, z into the head), one `Line` per pose from the tool origin to its target
(the coil axis / beam), and, when the plan has a path, a `Curve` through its samples.

Reading:

Each Fiducial control point carries `position` and `orientation` (a 3x3 matrix flattened
row major, Slicer's markups schema v1.0.3) in the markup's `coordinateSystem` (LPS or
RAS). A pose is the point's frame: `image_from_tool` = [orientation | position], mapped
from LPS by diag(-1, -1, 1) on both. When the file holds stimnav's `tool poses` list only
that list is read (its `targets` list supplies each pose's target point); otherwise every
Fiducial point is a pose. Lines and curves are not poses and are skipped.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Literal

import numpy as np

from stimnav.planning.files.bounded_read import read_text
from stimnav.planning.files.atomic_write import write_text
from stimnav.planning.plan.formats.records import FormatError, ImportedPose, ImportResult
from stimnav.planning.plan.schema import Plan, PlanPose

SLICER_SCHEMA_URL = (
    "https://raw.githubusercontent.com/slicer/slicer/master/Modules/Loadable/Markups/Resources/Schema/"
    "markups-schema-v1.0.3.json#"
)
_LPS_FROM_RAS = np.diag([-1.0, -1.0, 1.0])

_M = {"LPS": np.diag([-1.0, -1.0, 1.0]), "RAS": np.eye(3)}


def looks_like(head: bytes) -> bool:
    return b'"markups"' in head and (b"@schema" in head or b"controlPoints" in head)


def read(path: str | Path) -> ImportResult:
    path = Path(path)
    try:
        raw = json.loads(read_text(path))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise FormatError(f"{path.name} is truncated or not JSON ({e}); save the markups again from Slicer") from None
    markups = raw.get("markups") if isinstance(raw, dict) else None
    if not isinstance(markups, list):
        raise FormatError(f"{path.name}: no 'markups' list; not a Slicer markups file")
    res = ImportResult(kind="slicer-markups", coordinate_system="")
    fiducials = [m for m in markups if isinstance(m, dict) and m.get("type") == "Fiducial"]
    tools = [m for m in fiducials if m.get("name") == "tool poses"]
    targets: dict[str, np.ndarray] = {}
    for m in fiducials:
        if m.get("name") == "targets" and tools:
            for cp in m.get("controlPoints", []):
                targets[cp.get("label", "")] = _point(cp, _space(m, path), path)[0]
    systems = set()
    for m in markups:
        if not isinstance(m, dict):
            raise FormatError(f"{path.name}: a markup is not an object")
        if m.get("type") != "Fiducial":
            res.skipped.append({"name": str(m.get("name", "")), "reason": f"a {m.get('type')} markup, not a pose"})
            continue
        if tools and m not in tools:
            continue
        space = _space(m, path)
        systems.add(space)
        for cp in m.get("controlPoints", []):
            label = str(cp.get("label") or cp.get("id") or f"point {len(res.poses)}")
            if tools:  # stimnav labels path samples "<name> t=<time>s"
                label = re.sub(r" t=-?[0-9.]+s$", "", label)
            p, R = _point(cp, space, path)
            if R is None:
                res.skipped.append({"name": label, "reason": "no orientation: a point, not a pose"})
                continue
            T = np.eye(4)
            T[:3, :3], T[:3, 3] = R, p
            res.poses.append(ImportedPose(name=label, image_from_tool=T, target_mm=targets.get(label)))
    res.coordinate_system = "/".join(sorted(systems)) or "RAS"
    res.notes.append("LPS mapped to image RAS as (-x, -y, z)" if "LPS" in systems else "RAS: the image's world")
    return res


def _space(m: dict, path: Path) -> str:
    s = m.get("coordinateSystem", "LPS")
    if s not in _M:
        raise FormatError(f"{path.name}: markup {m.get('name')!r} coordinateSystem {s!r}: stimnav reads LPS or RAS")
    if m.get("coordinateUnits", "mm") != "mm":
        raise FormatError(f"{path.name}: markup {m.get('name')!r} is in {m.get('coordinateUnits')}, not mm")
    return s


def _point(cp: dict, space: str, path: Path):
    try:
        p = np.asarray(cp["position"], float).reshape(3)
        o = cp.get("orientation")
        R = None if o is None else np.asarray(o, float).reshape(3, 3)
    except (KeyError, TypeError, ValueError):
        raise FormatError(f"{path.name}: control point {cp.get('label')!r} needs position [3] and orientation [9]") from None
    if not np.all(np.isfinite(p)) or (R is not None and not np.all(np.isfinite(R))):
        raise FormatError(f"{path.name}: control point {cp.get('label')!r}: position and orientation must be finite numbers")
    M = _M[space]
    return M @ p, None if R is None else M @ R


def slicer_markups(plan: Plan, coordinate_system: Literal["LPS", "RAS"] = "LPS") -> dict:
    if coordinate_system not in ("LPS", "RAS"):
        raise ValueError("coordinate system must be LPS or RAS")
    M = _LPS_FROM_RAS if coordinate_system == "LPS" else np.eye(3)

    def point(label: str, xyz, R, description: str = "", pid: str = "") -> dict:
        return {
            "id": pid or label,
            "label": label,
            "description": description,
            "associatedNodeID": "",
            "position": (M @ np.asarray(xyz, float)).tolist(),
            "orientation": (M @ np.asarray(R, float)).ravel().tolist(),
            "selected": True,
            "locked": True,
            "visibility": True,
            "positionStatus": "defined",
        }

    def markup(kind: str, name: str, points: list[dict], color) -> dict:
        return {
            "type": kind,
            "name": name,
            "coordinateSystem": coordinate_system,
            "coordinateUnits": "mm",
            "locked": True,
            "fixedNumberOfControlPoints": False,
            "labelFormat": "%N-%d",
            "controlPoints": points,
            "measurements": [],
            "display": {"visibility": True, "opacity": 1.0, "color": list(color), "selectedColor": list(color),
                        "pointLabelsVisibility": kind == "Fiducial", "glyphType": "Sphere3D", "glyphSize": 3.0},
        }

    first_pose: dict[str, PlanPose] = {}
    for p in plan.poses:
        first_pose.setdefault(p.target, p)
    targets = []
    for t in plan.targets:
        pose = first_pose.get(t.name)
        R = np.eye(3) if pose is None else np.asarray(pose.image_from_tool, float)[:3, :3]
        targets.append(point(t.name, t.point_mm, R, t.notes))
    tools, lines = [], []
    for p in plan.poses:
        T = np.asarray(p.image_from_tool, float)
        desc = ", ".join(f"{k}={v:.3f}" for k, v in p.residuals.model_dump().items() if v is not None)
        label = f"{p.target}" if p.source != "path" else f"{p.target} t={p.time_s:.2f}s"
        tools.append(point(label, T[:3, 3], T[:3, :3], desc, pid=str(p.index)))
        lines.append(
            markup("Line", f"axis {p.target}", [point(f"{p.target} tool", T[:3, 3], T[:3, :3]),
                                               point(f"{p.target} target", p.target_mm, T[:3, :3])], (0.2, 0.4, 1.0))
        )
    out = [markup("Fiducial", "targets", targets, (1.0, 0.2, 0.2)), markup("Fiducial", "tool poses", tools, (0.2, 0.8, 0.2))]
    out += lines
    samples = [p for p in plan.poses if p.source == "path"]
    if samples:
        pts = [point(p.target, np.asarray(p.image_from_tool)[:3, 3], np.asarray(p.image_from_tool)[:3, :3],
                     f"time_s={p.time_s}, speed_mm_s={p.speed_mm_s}") for p in samples]
        out.append(markup("Curve", "path", pts, (1.0, 0.8, 0.0)))
    return {"@schema": SLICER_SCHEMA_URL, "markups": out}


def export_slicer(plan: Plan, path: str | Path, coordinate_system: Literal["LPS", "RAS"] = "LPS") -> Path:
    path = Path(path)
    write_text(path, json.dumps(slicer_markups(plan, coordinate_system), indent=1) + "\n")  # atomic
    return path


__all__ = ["SLICER_SCHEMA_URL", "export_slicer", "read", "slicer_markups"]
