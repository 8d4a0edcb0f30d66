"""The study's table: one row per participant and target, in the study file's order, written
as CSV and JSON, each whole or not at all (planning.files.atomic_write)."""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path

from stimnav.planning.files.atomic_write import write_text

# The columns, in order. Points are image mm (the participant's MRI) and MNI152 mm (through
# the participant's warp); `image_*` is the cortex point the target reaches, `scalp_*` the coil's
# entry above it; E is per A/us of coil current (the sphere model), and `mso_percent` the
# stimulator output that gives `field_v_m` there at `didt_max_a_per_us` for 100 %.
COLUMNS = (
    "id", "target", "status", "error", "coil",
    "image_x_mm", "image_y_mm", "image_z_mm", "mni_x_mm", "mni_y_mm", "mni_z_mm",
    "scalp_x_mm", "scalp_y_mm", "scalp_z_mm", "depth_mm", "axis_depth_mm",
    "e_v_m_per_a_us", "e_normal_v_m_per_a_us", "angle_deg", "field_v_m", "didt_max_a_per_us", "mso_percent",
    "headshape_status", "headshape_rms_mm", "subject_folder",
)


def empty_row(**given) -> dict:
    row = dict.fromkeys(COLUMNS)
    unknown = set(given) - set(COLUMNS)
    if unknown:
        raise KeyError(f"not a results column: {', '.join(sorted(unknown))}")
    row.update(given)
    return row


def _cell(v) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return f"{v:.6g}" if math.isfinite(v) else ""  # the JSON keeps every digit
    return str(v)


def write_results(rows: list[dict], out_dir: str | Path) -> tuple[Path, Path]:
    """`results.csv` and `results.json` in `out_dir` (JSON keeps the numbers unrounded)."""
    out_dir = Path(out_dir)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(COLUMNS)
    for r in rows:
        w.writerow([_cell(r.get(c)) for c in COLUMNS])
    csv_path = write_text(out_dir / "results.csv", buf.getvalue())
    clean = [{c: _json_value(r.get(c)) for c in COLUMNS} for r in rows]
    json_path = write_text(out_dir / "results.json", json.dumps({"columns": list(COLUMNS), "rows": clean}, indent=1) + "\n")
    return csv_path, json_path


def _json_value(v):
    return None if isinstance(v, float) and not math.isfinite(v) else v
