"""stimnav's own CSV of poses (`planning.plan.exports.export_csv`), read back: one pose per row
from the `m<row><col>` entries of image_from_tool."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from stimnav.planning.plan.formats.records import FormatError, ImportedPose, ImportResult

_M = [f"m{r}{c}" for r in range(4) for c in range(4)]


def looks_like(head: bytes) -> bool:
    return head.startswith(b"target,source,index,")


def read(path: str | Path) -> ImportResult:
    path = Path(path)
    res = ImportResult(kind="stimnav-csv", coordinate_system="image (RAS)")
    with path.open(newline="") as f:
        rows = list(csv.DictReader(f))
    for n, r in enumerate(rows, 2):
        try:
            T = np.array([float(r[k]) for k in _M]).reshape(4, 4)
            tgt = np.array([float(r[k]) for k in ("target_x_mm", "target_y_mm", "target_z_mm")])
        except (KeyError, TypeError, ValueError):
            raise FormatError(f"{path.name} line {n}: m00..m33 and target_x/y/z_mm must be numbers; the file is truncated or edited") from None
        res.poses.append(ImportedPose(name=r["target"], image_from_tool=T, target_mm=tgt))
    return res


__all__ = ["read"]
