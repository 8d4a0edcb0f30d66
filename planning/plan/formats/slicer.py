"""3D Slicer markups (`.mrk.json`), read back: the writer is `planning.plan.exports.slicer_markups`.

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

import numpy as np

from stimnav.planning.plan.formats.records import FormatError, ImportedPose, ImportResult

_M = {"LPS": np.diag([-1.0, -1.0, 1.0]), "RAS": np.eye(3)}


def looks_like(head: bytes) -> bool:
    return b'"markups"' in head and (b"@schema" in head or b"controlPoints" in head)


def read(path: str | Path) -> ImportResult:
    path = Path(path)
    try:
        raw = json.loads(path.read_text(encoding="utf-8"))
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
    M = _M[space]
    return M @ p, None if R is None else M @ R


__all__ = ["read"]
