"""stimnav's own CSV of a plan's poses, written (`export_csv`) and read back: one pose per row,
`m<row><col>` the entries of image_from_tool (image RAS mm)."""

from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np

from stimnav.planning.files.bounded_read import read_text
from stimnav.planning.files.atomic_write import atomic_open
from stimnav.planning.plan.formats.records import FormatError, ImportedPose, ImportResult
from stimnav.planning.plan.schema import Plan, Residuals

_M = [f"m{r}{c}" for r in range(4) for c in range(4)]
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


def looks_like(head: bytes) -> bool:
    return head.startswith(b"target,source,index,")


def read(path: str | Path) -> ImportResult:
    path = Path(path)
    res = ImportResult(kind="stimnav-csv", coordinate_system="image (RAS)")
    rows = list(csv.DictReader(io.StringIO(read_text(path), newline="")))
    for n, r in enumerate(rows, 2):
        try:
            T = np.array([float(r[k]) for k in _M]).reshape(4, 4)
            tgt = np.array([float(r[k]) for k in ("target_x_mm", "target_y_mm", "target_z_mm")])
        except (KeyError, TypeError, ValueError):
            raise FormatError(f"{path.name} line {n}: m00..m33 and target_x/y/z_mm must be numbers; the file is truncated or edited") from None
        if not (np.all(np.isfinite(T)) and np.all(np.isfinite(tgt))):
            raise FormatError(f"{path.name} line {n}: a pose or target value is not finite (nan or inf); fix that row or export it again")
        res.poses.append(ImportedPose(name=r["target"], image_from_tool=T, target_mm=tgt))
    return res


def export_csv(plan: Plan, path: str | Path) -> Path:
    """One row per pose; `m<row><col>` are the entries of image_from_tool (image RAS mm)."""
    path = Path(path)
    with atomic_open(path, "w", newline="") as f:  # whole or not at all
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


__all__ = ["CSV_FIELDS", "export_csv", "read"]
