"""Exports of a plan others can open: a CSV of poses and 3D Slicer markups (`.mrk.json`).

Both read the one `Plan` model; nothing here holds data the plan does not.

Slicer markups follow Slicer's published `markups-schema-v1.0.3.json`
(Slicer/Slicer, Modules/Loadable/Markups/Resources/Schema): top level `@schema` and
`markups`; each markup has `type` (Fiducial, Line, Curve, ...), `name`,
`coordinateSystem` (LPS or RAS), `coordinateUnits` (mm) and `controlPoints`, each with
`id`, `label`, `description`, `position` (3 numbers), `orientation` (9 numbers: a 3x3
matrix whose elements 0, 3, 6 are the object's x axis, i.e. the rotation flattened row
major), `selected`, `locked`, `visibility`, `positionStatus` (defined). We write LPS,
Slicer's default for files: image RAS (x, y, z) becomes (-x, -y, z) and each
orientation R becomes diag(-1, -1, 1) @ R.

What goes in: a `targets` point list (each target, oriented like its tool pose), a
`tool poses` point list (tool origins with the tool's orientation: x handle, z into the
head), one `Line` per pose from the tool origin to its target (the coil axis / beam),
and, when the plan has a path, a `Curve` through its samples.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Literal

import numpy as np

from stimnav.planning.plan.schema import Plan, PlanPose, Residuals

SLICER_SCHEMA_URL = (
    "https://raw.githubusercontent.com/slicer/slicer/master/Modules/Loadable/Markups/Resources/Schema/"
    "markups-schema-v1.0.3.json#"
)
_LPS_FROM_RAS = np.diag([-1.0, -1.0, 1.0])

RESIDUAL_FIELDS = list(Residuals.model_fields)
SKULL_FIELDS = ["thickness_mm", "incidence_outer_deg", "incidence_inner_deg", "path_mm", "transmission_estimate"]
CSV_FIELDS = (
    ["target", "source", "index", "x_mm", "y_mm", "z_mm", "target_x_mm", "target_y_mm", "target_z_mm",
     "contact_x_mm", "contact_y_mm", "contact_z_mm", "angle_deg", "time_s", "speed_mm_s", "arc_mm"]
    + RESIDUAL_FIELDS
    + [f"m{r}{c}" for r in range(4) for c in range(4)]
    + ["reachable", "reach_status", "warnings"]
    + [f"skull_{k}" for k in SKULL_FIELDS]
)


def export_csv(plan: Plan, path: str | Path) -> Path:
    """One row per pose; `m<row><col>` are the entries of image_from_tool (image RAS mm)."""
    path = Path(path)
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(CSV_FIELDS)
        for p in plan.poses:
            T = np.asarray(p.image_from_tool, float)
            res = p.residuals.model_dump()
            w.writerow(
                [p.target, p.source, p.index, *_fmt(T[:3, 3]), *_fmt(p.target_mm), *_fmt(p.contact_mm),
                 _f(p.angle_deg), _f(p.time_s), _f(p.speed_mm_s), _f(p.arc_mm)]
                + [_f(res[k]) for k in RESIDUAL_FIELDS]
                + [_f(v) for v in T.ravel()]
                + ["" if p.reach is None else str(p.reach.reachable).lower(),
                   "" if p.reach is None else p.reach.status, "; ".join(p.warnings)]
                + [_f(None if p.skull is None else getattr(p.skull, k)) for k in SKULL_FIELDS]
            )
    return path


def _f(v) -> str:
    return "" if v is None else repr(float(v))


def _fmt(v) -> list[str]:
    return [_f(x) for x in v]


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
    path.write_text(json.dumps(slicer_markups(plan, coordinate_system), indent=1) + "\n")
    return path


def export(plan: Plan, fmt: str, path: str | Path) -> Path:
    if fmt == "csv":
        return export_csv(plan, path)
    if fmt == "slicer":
        return export_slicer(plan, path)
    raise ValueError(f"export format {fmt!r}: use csv or slicer")


__all__ = ["CSV_FIELDS", "SLICER_SCHEMA_URL", "export", "export_csv", "export_slicer", "slicer_markups"]
