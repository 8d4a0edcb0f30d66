"""From targets to a plan: tool poses per target, grid node or path sample.

This is what the CLI (`stimnav plan`) and the UI call; it returns the one `Plan` model.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Sequence

import numpy as np

from stimnav.planning.placement.coil import CoilGeometry, CoilPlacement, place_coils
from stimnav.planning.targets.grids import make_grid
from stimnav.planning.placement.paths import plan_path
from stimnav.planning.plan.schema import (
    CoilTool,
    GridSpec,
    Metadata,
    PathSpec,
    Plan,
    PlanPose,
    Reachability,
    Residuals,
    SkullAlongBeam,
    SubjectRef,
    TransducerTool,
    now_iso,
    stimnav_version,
)
from stimnav.planning.placement.scalp import surface_of
from stimnav.planning.subject.model import Subject
from stimnav.planning.targets.target import Target, validate_targets
from stimnav.planning.placement.transducer import FocusMode, TransducerGeometry, place_transducer


@dataclass
class GridRequest:
    rows: int
    cols: int
    spacing_mm: float
    orientation_deg: float = 0.0
    seed: str | None = None  # default: the first target
    target_on: Literal["depth", "cortex"] = "depth"


@dataclass
class PathRequest:
    spacing_mm: float
    frequency_hz: float
    pulses_per_point: int
    samples_per_point: int = 1
    targets: list[str] | None = None  # default: every target, in order


def build_plan(
    subject: Subject,
    targets: Sequence[Target],
    tool: Literal["coil", "transducer"] = "coil",
    *,
    coil: CoilGeometry = CoilGeometry(),
    transducer: TransducerGeometry = TransducerGeometry(),
    focus_mode: FocusMode = "centroid",
    use_skull: bool = False,
    skull_entry: bool = False,
    grid: GridRequest | None = None,
    path: PathRequest | None = None,
    notes: str = "",
) -> Plan:
    if tool not in ("coil", "transducer"):
        raise ValueError(f"tool {tool!r}: use coil or transducer")
    if path is not None and tool != "coil":
        raise ValueError("continuous paths are planned for the coil (Zorn 2012); use --tool coil")
    targets = list(targets)
    validate_targets(targets, subject.skin)
    skin = surface_of(subject.skin)
    by_name = {t.name: t for t in targets}
    plan_targets = [_plan_target(t, tool) for t in targets]
    poses: list[PlanPose] = []
    grid_spec = path_spec = None
    skull = surface_of(subject.mesh("outer_skull")) if use_skull and subject.has_mesh("outer_skull") else None
    if use_skull and skull is None:
        raise ValueError(f"subject {subject.name!r} has no outer_skull mesh; drop the skull option")

    if tool == "coil":
        pts = np.array([t.point_mm for t in targets])
        pl = place_coils(skin, pts, np.array([t.angle_deg for t in targets]), coil)
        extra = [["entry ignored: a coil's axis is set by the scalp"] if t.entry_mm is not None else [] for t in targets]
        poses += _coil_poses(pl, [t.name for t in targets], pts, "target", extra)
        tool_model = CoilTool(radius_mm=coil.radius_mm, gap_mm=coil.gap_mm)
    else:
        if skull_entry and not (subject.has_mesh("outer_skull") and subject.has_mesh("inner_skull")):
            raise ValueError(f"subject {subject.name!r} has no outer/inner skull meshes; drop the skull-entry option")
        for t in targets:
            entry = t.entry
            if skull_entry and entry is None:
                entry = _skull_entry(subject, skin, t.point, transducer, focus_mode)
            p = place_transducer(
                skin, t.point, transducer, entry_mm=entry, focus_mode=focus_mode,
                angle_deg=t.angle_deg, skull=skull, skull_weight=1.0 if skull is not None else 0.0,
            )
            poses.append(_transducer_pose(t.name, "target", len(poses), t.point, p))
        tool_model = TransducerTool(
            frequency_khz=transducer.frequency_khz,
            focal_distance_mm=transducer.focal_distance_mm,
            focal_zone_length_mm=transducer.focal_zone_length_mm,
            focal_zone_width_mm=transducer.focal_zone_width_mm,
            aperture_mm=transducer.aperture_mm,
            min_standoff_mm=transducer.min_standoff_mm,
            max_standoff_mm=transducer.max_standoff_mm,
            focus_mode=focus_mode,
        )

    if grid is not None:
        seed = by_name.get(grid.seed or targets[0].name)
        if seed is None:
            raise ValueError(f"grid seed {grid.seed!r} is not one of the targets")
        g = make_grid(
            skin, seed.name, seed.point, grid.rows, grid.cols, grid.spacing_mm,
            angle_deg=seed.angle_deg, orientation_deg=grid.orientation_deg, geometry=coil,
            target_on=grid.target_on, cortex=subject.cortex if grid.target_on == "cortex" else None,
        )
        taken = set(by_name)
        for name, p in zip(g.names, g.targets_mm):
            if name in taken:
                raise ValueError(f"grid node name {name!r} clashes with a target; rename that target")
            plan_targets.append(Target(name=name, point_mm=p.tolist(), angle_deg=seed.angle_deg, tool=tool,
                                       notes=f"grid node around {seed.name}"))
        if tool == "coil":
            poses += _coil_poses(g.placement, g.names, g.targets_mm, "grid", start=len(poses))
        else:
            for name, p in zip(g.names, g.targets_mm):
                tp = place_transducer(skin, p, transducer, focus_mode=focus_mode, angle_deg=seed.angle_deg,
                                      skull=skull, skull_weight=1.0 if skull is not None else 0.0)
                poses.append(_transducer_pose(name, "grid", len(poses), p, tp))
        grid_spec = GridSpec(seed=seed.name, rows=grid.rows, cols=grid.cols, spacing_mm=grid.spacing_mm,
                             orientation_deg=grid.orientation_deg, target_on=grid.target_on)

    if path is not None:
        names = path.targets or [t.name for t in targets]
        missing = [n for n in names if n not in by_name]
        if missing:
            raise ValueError(f"path target {missing[0]!r} is not one of the targets")
        if len(names) < 2:
            raise ValueError("a path needs at least 2 targets in the targets file")
        pts = np.array([by_name[n].point_mm for n in names])
        pth = plan_path(
            skin, names, pts, [by_name[n].angle_deg for n in names], spacing_mm=path.spacing_mm,
            frequency_hz=path.frequency_hz, pulses_per_point=path.pulses_per_point,
            samples_per_point=path.samples_per_point, geometry=coil,
        )
        start = len(poses)
        sample_poses = _coil_poses(pth.placement, pth.names, pth.targets_mm, "path", start=start)
        for k, sp in enumerate(sample_poses):
            sp.time_s = float(pth.time_s[k])
            sp.arc_mm = float(pth.arc_mm[k])
            sp.speed_mm_s = float(pth.speed_mm_s)
        poses += sample_poses
        path_spec = PathSpec(
            targets=names, spacing_mm=path.spacing_mm, frequency_hz=path.frequency_hz,
            pulses_per_point=path.pulses_per_point, samples_per_point=path.samples_per_point,
            speed_mm_s=pth.speed_mm_s, length_mm=pth.length_mm, duration_s=pth.duration_s,
        )

    if tool == "transducer":
        _add_skull(poses, subject, transducer)
    folder = None if _is_builtin(subject) else str(subject.folder)
    return Plan(
        subject=SubjectRef(name=subject.name, folder=folder),
        tool=tool_model,
        targets=plan_targets,
        poses=poses,
        grid=grid_spec,
        path=path_spec,
        metadata=Metadata(created=now_iso(), stimnav_version=stimnav_version(), notes=notes),
    )


def add_reachability(plan: Plan, robot, image_from_head: np.ndarray | None = None, **kw) -> Plan:
    """A copy of the plan with `reach` filled for every pose (see planning.placement.reachability)."""
    from stimnav.planning.placement.reachability import check_reachability

    reach = check_reachability(robot, plan.pose_matrices(), image_from_head, **kw)
    out = plan.model_copy(deep=True)
    for p, r in zip(out.poses, reach):
        p.reach = Reachability(robot=robot.name, reachable=r.reachable, status=r.status, message=r.message)
    return out


def _is_builtin(subject: Subject) -> bool:
    from stimnav.assets import SUBJECTS_DIR

    try:
        return subject.folder.resolve().parent == SUBJECTS_DIR.resolve()
    except OSError:
        return False


def _plan_target(t: Target, tool: str) -> Target:
    return t.model_copy(update={"tool": tool})


def _num(v) -> float | None:
    v = float(v)
    return v if np.isfinite(v) else None


_COIL_KEYS = ("normal_angle_deg", "local_normal_angle_deg", "axis_to_target_mm", "scalp_gap_mm", "depth_mm", "clearance_mm")


def _coil_poses(
    pl: CoilPlacement, names: Sequence[str], targets_mm: np.ndarray, source: str,
    extra_warnings: Sequence[list[str]] | None = None, start: int = 0,
) -> list[PlanPose]:
    out = []
    for i, name in enumerate(names):
        w = list(pl.warnings[i]) + (list(extra_warnings[i]) if extra_warnings else [])
        out.append(
            PlanPose(
                target=name, source=source, index=start + i, image_from_tool=pl.image_from_tool[i].tolist(),
                target_mm=np.asarray(targets_mm[i], float).tolist(), contact_mm=pl.contact_mm[i].tolist(),
                angle_deg=float(pl.residuals["angle_deg"][i]),
                residuals=Residuals(**{k: _num(pl.residuals[k][i]) for k in _COIL_KEYS}),
                warnings=w,
            )
        )
    return out


def _skull_map(subject: Subject, skin, target_mm, transducer: TransducerGeometry, focus_mode: FocusMode):
    from stimnav.planning.dose.skull_beam import accessibility_map

    if not (subject.has_mesh("outer_skull") and subject.has_mesh("inner_skull")):
        raise ValueError(f"subject {subject.name!r} has no outer/inner skull meshes: no skull map")
    return accessibility_map(skin, surface_of(subject.mesh("outer_skull")), surface_of(subject.mesh("inner_skull")),
                             np.asarray(target_mm, float), transducer.reach_mm(focus_mode), transducer.frequency_khz)


def _skull_entry(subject: Subject, skin, target_mm, transducer: TransducerGeometry, focus_mode: FocusMode):
    """The skin entry whose beam meets both skull surfaces closest to normal, within the
    transducer's reach (planning.dose.skull_beam.accessibility_map)."""
    amap = _skull_map(subject, skin, target_mm, transducer, focus_mode)
    return amap.skin_entry_mm[amap.best]


def skull_maps(subject: Subject, targets: Sequence[Target], transducer: TransducerGeometry = TransducerGeometry(),
               focus_mode: FocusMode = "centroid") -> dict:
    """Target name -> its skull accessibility map (PlanTUS-like; planning.dose.skull_beam)."""
    skin = surface_of(subject.skin)
    return {t.name: _skull_map(subject, skin, t.point, transducer, focus_mode) for t in targets}


def _add_skull(poses: list[PlanPose], subject: Subject, transducer: TransducerGeometry) -> None:
    """The skull along each beam (planning.dose.skull_beam), when the subject has both skull meshes."""
    if not poses or not (subject.has_mesh("outer_skull") and subject.has_mesh("inner_skull")):
        return
    from stimnav.planning.dose.skull_beam import skull_crossings

    T = np.array([p.image_from_tool for p in poses], float)
    t = np.array([p.target_mm for p in poses], float)
    cr = skull_crossings(surface_of(subject.mesh("outer_skull")), surface_of(subject.mesh("inner_skull")),
                         t, T[:, :3, 2], transducer.frequency_khz)
    for i, p in enumerate(poses):
        row = cr.row(i)
        ok = np.all(np.isfinite(cr.entry_mm[i])) and np.all(np.isfinite(cr.exit_mm[i]))
        p.skull = SkullAlongBeam(**row, entry_mm=cr.entry_mm[i].tolist() if ok else None,
                                 exit_mm=cr.exit_mm[i].tolist() if ok else None)
        if not ok:
            p.warnings.append("the beam axis misses the skull meshes: no skull figures for this pose")
        elif row["incidence_outer_deg"] is not None and row["incidence_outer_deg"] > 20.0:
            p.warnings.append(f"beam meets the outer skull {row['incidence_outer_deg']:.0f} deg off normal: "
                              "transmission drops steeply above ~20 deg")


def _transducer_pose(name: str, source: str, index: int, target_mm, p) -> PlanPose:
    r = dict(p.residuals)
    angle = r.pop("angle_deg")
    return PlanPose(
        target=name, source=source, index=index, image_from_tool=p.image_from_tool.tolist(),
        target_mm=np.asarray(target_mm, float).tolist(), contact_mm=np.asarray(p.entry_mm, float).tolist(),
        angle_deg=float(angle), residuals=Residuals(**{k: _num(v) for k, v in r.items()}), warnings=list(p.warnings),
    )


__all__ = ["GridRequest", "PathRequest", "add_reachability", "build_plan", "skull_maps"]
