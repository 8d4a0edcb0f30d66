"""Files other navigators read and write: Localite, Brainsight, NaviNIBS, 3D Slicer, and
stimnav's CSV. Import: `detect`, `read_file` (an `ImportResult` in stimnav's convention),
`plan_from_import` (a `Plan` validated against the subject). Export: `export_plan`.

Per-pulse samples (#18) go through `SampleRecord` and the plain writers
`localite.write_trigger_markers(samples, path)` and `brainsight.write(targets, samples, path)`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from stimnav.planning.plan.formats import brainsight, localite, navinibs, slicer, stimnav_csv
from stimnav.planning.plan.formats.conventions import CONVENTIONS, from_tool, to_tool
from stimnav.planning.plan.formats.records import FormatError, ImportedPose, ImportResult, SampleRecord

KINDS = ("localite-instrument-markers", "localite-entry-target", "localite-trigger-markers", "brainsight",
         "navinibs", "slicer-markups", "stimnav-csv")
EXPORT_FORMATS = ("localite", "localite-triggers", "brainsight", "navinibs", "slicer", "csv")
OFF_SKIN_MM = 10.0  # coil centre farther than this from the skin along its axis: flagged
DEFAULT_DEPTH_MM = 20.0  # target below the skin contact when the file gives none


def detect(path: str | Path) -> str:
    """The kind of a navigator file, from its content (not its name)."""
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"file not found: {p}")
    if p.is_dir():
        if navinibs.looks_like(p, b""):
            return "navinibs"
        raise FormatError(f"{p} is a folder; give a file (or a NaviNIBS session folder holding {navinibs.CONFIG})")
    with p.open("rb") as f:
        head = f.read(8192)
    if not head.strip():
        raise FormatError(f"{p.name} is empty; give a Localite, Brainsight, NaviNIBS, Slicer or stimnav file")
    s = head.removeprefix(b"\xef\xbb\xbf").lstrip()
    if head.startswith(b"PK"):
        return "navinibs"
    if s.startswith(b"<"):
        tag = localite.parse_root(p).tag
        if tag not in localite.ROOTS:
            raise FormatError(
                f"{p.name}: XML with root <{tag}>, not a Localite InstrumentMarkerList, EntryTargetList or TriggerMarkerList"
            )
        return localite.ROOTS[tag]
    if brainsight.looks_like(s):
        return "brainsight"
    if stimnav_csv.looks_like(s):
        return "stimnav-csv"
    if s[:1] in (b"{", b"["):
        if b'"stimnav-plan"' in s:
            raise FormatError(f"{p.name} is a stimnav plan: it needs no import (load it with the Export panel or use it directly)")
        if slicer.looks_like(s):
            return "slicer-markups"
        if navinibs.looks_like(p, s):
            return "navinibs"
    raise FormatError(
        f"{p.name}: not a file stimnav imports (Localite InstrumentMarker/EntryTarget/TriggerMarker XML, Brainsight "
        ".txt export, NaviNIBS session or targets JSON, Slicer .mrk.json, stimnav CSV)"
    )


def read_file(path: str | Path, subject=None) -> ImportResult:
    kind = detect(path)
    if kind.startswith("localite"):
        return localite.read(path)
    if kind == "brainsight":
        return brainsight.read(path, subject)
    if kind == "navinibs":
        return navinibs.read(path)
    if kind == "slicer-markups":
        return slicer.read(path)
    return stimnav_csv.read(path)


# --- into stimnav ------------------------------------------------------------------------
def nearest_rotation(R: np.ndarray) -> tuple[np.ndarray, float]:
    """The rotation closest to R (polar decomposition) and how far it moved R's axes (deg):
    files with 3-4 printed decimals are orthonormal only to ~1e-3."""
    U, _, Vt = np.linalg.svd(R)
    Q = U @ np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))]) @ Vt
    cols = R / np.linalg.norm(R, axis=0, keepdims=True)
    moved = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->j", cols, Q), -1.0, 1.0))).max()
    return Q, float(moved)


def check_against_skin(subject, image_from_tool: np.ndarray) -> list[dict]:
    """Per pose (N, 4, 4): skin contact along the coil axis, the coil centre's gap to it,
    the tilt from the scalp patch normal, and warnings (a pose far off the skin)."""
    from stimnav.planning.placement.coil import DEFAULT_COIL_RADIUS_MM
    from stimnav.planning.placement.scalp import surface_of

    skin = surface_of(subject.skin)
    T = np.asarray(image_from_tool, float).reshape(-1, 4, 4)
    o, z = T[:, :3, 3], T[:, :3, 2] / np.linalg.norm(T[:, :3, 2], axis=1, keepdims=True)
    hit, _ = skin.first_hit(o - 200.0 * z, z)
    out = []
    patch = skin.patch_normal(np.where(np.isfinite(hit), hit, o), DEFAULT_COIL_RADIUS_MM)
    _, near = skin.vertex_tree.query(o)
    for i in range(len(T)):
        w = []
        if not np.all(np.isfinite(hit[i])):
            contact, gap, tilt = skin.vertices[near[i]], None, None
            w.append(f"the coil axis does not meet {subject.name}'s skin: the pose is far off this head "
                     "(wrong subject or coordinate system?)")
        else:
            contact = hit[i]
            gap = float((contact - o[i]) @ z[i])
            tilt = float(np.degrees(np.arccos(np.clip(-z[i] @ patch[i], -1, 1)))) if np.all(np.isfinite(patch[i])) else None
            if abs(gap) > OFF_SKIN_MM:
                w.append(f"coil centre {abs(gap):.1f} mm {'above' if gap > 0 else 'inside'} the skin along its axis "
                         f"(> {OFF_SKIN_MM:g} mm): wrong subject or coordinate system?")
        out.append({"contact_mm": np.asarray(contact, float), "scalp_gap_mm": gap, "normal_angle_deg": tilt, "warnings": w})
    return out


def entries_of(result: ImportResult, include_samples: bool | None = None) -> list[ImportedPose]:
    """The poses that become plan targets: the file's targets, and its tracked samples when
    asked (default: only when the file has no targets, e.g. TriggerMarkers)."""
    use_samples = (not result.poses) if include_samples is None else include_samples
    out = list(result.poses)
    if use_samples:
        out += [ImportedPose(name=s.name, image_from_tool=s.image_from_tool, notes="recorded sample")
                for s in result.tracked_samples()]
    return out


def plan_from_import(result: ImportResult, subject, source: str = "", include_samples: bool | None = None,
                     depth_mm: float = DEFAULT_DEPTH_MM):
    """A plan whose targets and poses are the imported poses: orientation and coil angle kept
    (the pose is only re-orthonormalised), each checked against the subject's skin."""
    from stimnav.planning.placement.coil import DEFAULT_COIL_RADIUS_MM
    from stimnav.planning.plan.schema import CoilTool, Metadata, Plan, PlanPose, Residuals, SubjectRef, now_iso, stimnav_version
    from stimnav.planning.targets.target import Target
    from stimnav.planning.plan.planner import _is_builtin
    from stimnav.planning.placement.scalp import angle_of

    poses = entries_of(result, include_samples)
    if not poses:
        raise FormatError(f"{source or 'the file'} ({result.kind}) holds no coil poses to plan"
                          + (f"; skipped: {result.skipped[0]['reason']}" if result.skipped else ""))
    fixed = []
    for p in poses:
        T = np.array(p.image_from_tool, float)
        R, moved = nearest_rotation(T[:3, :3])
        T[:3, :3] = R
        fixed.append((T, moved))
    checks = check_against_skin(subject, np.array([t for t, _ in fixed]))
    targets, plan_poses, seen = [], [], set()
    for i, (p, (T, moved), chk) in enumerate(zip(poses, fixed, checks)):
        name = _unique(p.name or f"pose {i + 1}", seen)
        o, z, x = T[:3, 3], T[:3, 2], T[:3, 0]
        if p.target_mm is not None:
            target = np.asarray(p.target_mm, float)
        else:
            base = o if chk["scalp_gap_mm"] is None else o + chk["scalp_gap_mm"] * z
            target = base + depth_mm * z
        angle = float(np.degrees(angle_of(-z[None], x[None])[0]))
        warns = list(chk["warnings"])
        if moved > 0.5:
            warns.append(f"the file's axes were {moved:.2f} deg from orthonormal; nearest rotation used")
        if not p.handle_known:
            warns.append("the file gives the coil axis only: handle at angle 0 (stimnav reference)")
        rel = target - o
        targets.append(Target(
            name=name, point_mm=target.tolist(), entry_mm=None if p.entry_mm is None else np.asarray(p.entry_mm, float).tolist(),
            angle_deg=angle, notes=f"imported from {result.kind}" + (f": {p.notes}" if p.notes else "")))
        plan_poses.append(PlanPose(
            target=name, source="target", index=i, image_from_tool=T.tolist(), target_mm=target.tolist(),
            contact_mm=chk["contact_mm"].tolist(), angle_deg=angle,
            residuals=Residuals(normal_angle_deg=chk["normal_angle_deg"], scalp_gap_mm=chk["scalp_gap_mm"],
                                depth_mm=float(np.linalg.norm(rel)),
                                axis_to_target_mm=float(np.linalg.norm(np.cross(rel, z)))),
            warnings=warns))
    folder = None if _is_builtin(subject) else str(subject.folder)
    return Plan(
        subject=SubjectRef(name=subject.name, folder=folder), tool=CoilTool(radius_mm=DEFAULT_COIL_RADIUS_MM, gap_mm=0.0),
        targets=targets, poses=plan_poses,
        metadata=Metadata(created=now_iso(), stimnav_version=stimnav_version(),
                          notes=f"imported from {source or result.kind} ({result.kind}, {result.coordinate_system})"))


def _unique(name: str, seen: set) -> str:
    out, k = name, 2
    while out in seen:
        out, k = f"{name} #{k}", k + 1
    seen.add(out)
    return out


# --- out of stimnav ----------------------------------------------------------------------
def plan_poses(plan) -> list[ImportedPose]:
    return [ImportedPose(name=p.target, image_from_tool=np.asarray(p.image_from_tool, float),
                         target_mm=np.asarray(p.target_mm, float)) for p in plan.poses]


def plan_samples(plan) -> list[SampleRecord]:
    return [SampleRecord(name=p.target, image_from_tool=np.asarray(p.image_from_tool, float), time_s=p.time_s,
                         target=p.target) for p in plan.poses]


def export_plan(plan, fmt: str, path: str | Path) -> Path:
    """Write a plan's poses for another navigator: localite (InstrumentMarkers),
    localite-triggers (TriggerMarkers, one per pose), brainsight (targets), navinibs
    (.navinibs session with targets), slicer (markups), csv."""
    path = Path(path)
    if fmt == "slicer":
        return slicer.export_slicer(plan, path)
    if fmt == "csv":
        return stimnav_csv.export_csv(plan, path)
    if fmt == "localite":
        return localite.write_instrument_markers(plan_poses(plan), path)
    if fmt == "localite-triggers":
        return localite.write_trigger_markers(plan_samples(plan), path)
    if fmt == "brainsight":
        return brainsight.write(plan_poses(plan), [], path)
    if fmt == "navinibs":
        return navinibs.write(plan_poses(plan), [], path, subject_id=plan.subject.name)
    raise FormatError(f"export format {fmt!r}: use one of {', '.join(EXPORT_FORMATS)}")


def result_json(result: ImportResult, subject=None) -> dict:
    """The import as JSON: kind, poses [{name, role, image_from_tool}], skipped, notes (and,
    with a subject, each pose's skin check)."""
    rows = [(p.name, "target", p.image_from_tool) for p in result.poses]
    rows += [(s.name, "sample", s.image_from_tool) for s in result.tracked_samples()]
    checks = check_against_skin(subject, np.array([r[2] for r in rows])) if subject is not None and rows else None
    poses = []
    for i, (name, role, T) in enumerate(rows):
        d = {"name": name, "role": role, "image_from_tool": np.asarray(T, float).tolist()}
        if checks is not None:
            d["scalp_gap_mm"] = checks[i]["scalp_gap_mm"]
            d["warnings"] = checks[i]["warnings"]
        poses.append(d)
    return {"kind": result.kind, "coordinate_system": result.coordinate_system, "poses": poses,
            "samples": len(result.samples), "skipped": result.skipped, "notes": result.notes}


__all__ = ["CONVENTIONS", "EXPORT_FORMATS", "FormatError", "ImportResult", "ImportedPose", "KINDS", "SampleRecord",
           "check_against_skin", "detect", "export_plan", "from_tool", "nearest_rotation", "plan_from_import",
           "read_file", "result_json", "to_tool"]
