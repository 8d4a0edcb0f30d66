"""Brainsight (Rogue Research): the tab-separated targets/samples export.

As the real exports show it (`reference/nnav/brainsight/`, Brainsight 2.3.5 and 2.4.9,
file versions 7 and 12): header lines `# Version: N`, `# Coordinate system: S`, `# Created
by: ...`, (`# X=right->left, ...` for Brainsight coordinates), `# Units|units: ...`,
`# Encoding: UTF-8`, `# Notes: ...`; then sections, each opened by a `# <Name>\t<column>...`
line: `Target Name`, `Sample Name`, `Electrode Name`, `Planned Landmark Name`,
`Session Landmark Name`, `Session Name`. Rows are tab-separated, `(null)` is a missing
value. A pose is `Loc. X/Y/Z` (mm) and `m0n0..m2n2`: `m<i>n<j>` is row j of column i, the
coil's x, y, z axes (z out of the head, y away from the handle; see `conventions`).

Coordinate systems:
- `NIfTI:Scanner`, `NIfTI:Aligned`, `NIfTI:Q:...`, `NIfTI:S:...`: the world of one of the
  NIfTI's transforms (scanner = xform code 1, aligned = code 2; Q/S: the qform or the
  sform). stimnav's image frame is the subject NIfTI's own affine, so with `--subject` the
  named transform is looked up in the header and `image = affine @ inv(named) @ p`
  (identity when they are the same transform, the usual case); without a subject the two
  are taken to agree and the import says so.
- `World`: the scanner's RAS world of a DICOM series (in the reference files it equals
  `NIfTI:Aligned` of the same series to the last digit), taken as the image's world.
- `Brainsight`: Brainsight's own volume coordinates (origin at a corner of the volume it
  loaded, X right->left, Y anterior->posterior). Mapping them needs that volume's geometry,
  which the file does not carry: refused, with the export setting that works instead.
"""

from __future__ import annotations

import datetime as dt
import math
from pathlib import Path

import numpy as np

from stimnav.planning.files.atomic_write import write_text
from stimnav.planning.files.bounded_read import read_text
from stimnav.planning.plan.formats.conventions import from_tool, to_tool
from stimnav.planning.plan.formats.records import FormatError, ImportedPose, ImportResult, SampleRecord

NULL = "(null)"
POSE_COLUMNS = ["Loc. X", "Loc. Y", "Loc. Z"] + [f"m{i}n{j}" for i in range(3) for j in range(3)]
HEADER_V12 = [
    "# Version: 12",
    "# Coordinate system: NIfTI:Scanner",
    "# Created by: Brainsight 2.4.9",
    "# Units: millimetres, degrees, milliseconds, and microvolts",
    "# Encoding: UTF-8",
    "# Notes: Each column is delimited by a tab. Each value within a column is delimited by a semicolon.",
]
TARGET_COLUMNS = ["Target Name"] + POSE_COLUMNS
SAMPLE_COLUMNS = (
    ["Sample Name", "Session Name", "Index", "Assoc. Target"] + POSE_COLUMNS
    + ["Dist. to Target", "Target Error", "Angular Error", "Twist Error", "Stim. Power A", "Stim. Pulse Interval",
       "Stim. Power B", "Date", "Time", "Creation Cause", "Crosshairs Driver", "Offset", "Comment", "EMG Start",
       "EMG End", "EMG Res.", "EMG Channels", "EMG Window Start", "EMG Window End"]
)
REFUSED = {
    "Brainsight": "Brainsight's own volume coordinates need the geometry of the volume Brainsight loaded, which the "
    "file does not carry; export again with Coordinate system NIfTI:Scanner (or NIfTI:Aligned)",
}


def looks_like(head: bytes) -> bool:
    return head.startswith(b"# Version:") and b"Coordinate system" in head[:400]


class _Row(list):
    """A table row's cells, with its line number in the file (for messages)."""

    def __init__(self, cells: list[str], line: int) -> None:
        super().__init__(cells)
        self.line = line


def parse(path: Path) -> tuple[dict[str, str], dict[str, tuple[list[str], list[list[str]]]]]:
    """Header key -> value, and section name -> (columns, rows)."""
    try:
        text = read_text(path)
    except UnicodeDecodeError:
        raise FormatError(f"{path.name} is not UTF-8 text; Brainsight exports are UTF-8 tab-separated text") from None
    lines = text.split("\n")
    if lines[-1].startswith("# ") and "\t" in lines[-1]:  # some exports lack the last line break; a cut one
        raise FormatError(f"{path.name} ends inside the '{lines[-1][2:].split(chr(9))[0]}' header line: the file is "
                          "truncated, export it again from Brainsight")
    if lines and lines[-1] == "":
        lines.pop()
    header: dict[str, str] = {}
    sections: dict[str, tuple[list[str], list[list[str]]]] = {}
    current: tuple[list[str], list[list[str]]] | None = None
    for n, raw in enumerate(lines, 1):
        line = raw.rstrip("\r")
        if not line.strip():
            continue
        if line.startswith("# "):
            body = line[2:]
            if "\t" in body:
                cols = body.split("\t")
                current = (cols, [])
                sections[cols[0]] = current
            elif current is None and ":" in body:
                k, v = body.split(":", 1)
                header[k.strip().lower()] = v.strip()
            continue
        if current is None:
            raise FormatError(f"{path.name} line {n}: data before any '# ... Name' column header; not a Brainsight export")
        cells = line.split("\t")
        if len(cells) != len(current[0]):
            raise FormatError(
                f"{path.name} line {n}: {len(cells)} values where the '{current[0][0]}' header has {len(current[0])}; "
                "the file is truncated or edited, export it again from Brainsight"
            )
        current[1].append(_Row(cells, n))
    if "version" not in header or "coordinate system" not in header:
        raise FormatError(f"{path.name}: no '# Version:' and '# Coordinate system:' header lines; not a Brainsight export")
    return header, sections


def _image_from_file(system: str, subject, res: ImportResult) -> np.ndarray:
    if system in REFUSED:
        raise FormatError(f"coordinate system {system!r}: {REFUSED[system]}")
    if system == "World":
        res.notes.append("World: the scanner RAS world, taken as the image's world")
        return np.eye(4)
    if not system.startswith("NIfTI:"):
        raise FormatError(
            f"coordinate system {system!r} is unknown to stimnav; export again with NIfTI:Scanner or NIfTI:Aligned"
        )
    parts = system.split(":")[1:]
    which = parts[0] if parts[0] in ("Q", "S") else None
    space = parts[-1]
    if space not in ("Scanner", "Aligned"):
        raise FormatError(
            f"coordinate system {system!r}: {space} is not a NIfTI world stimnav can map (give NIfTI:Scanner or NIfTI:Aligned)"
        )
    vol = None if subject is None else subject.volume
    if vol is None or vol.path is None:
        res.notes.append(f"{system}: no subject NIfTI given, its world taken as the image's (pass --subject to check the header)")
        return np.eye(4)
    M = nifti_image_from_world(vol.path, which, space, system)
    moved = float(np.abs(M - np.eye(4)).max())
    res.notes.append(f"{system}: mapped through {Path(vol.path).name}'s header, image = affine @ inv(that transform)"
                     + (" (the same transform: identity)" if moved < 1e-9 else f" (moves poses, max entry {moved:.3g})"))
    return M


def nifti_image_from_world(nifti_path: Path, which: str | None, space: str, system: str) -> np.ndarray:
    """stimnav image (the NIfTI's affine world) from the world Brainsight named."""
    import nibabel as nib

    hdr = nib.load(str(nifti_path)).header
    code = 1 if space == "Scanner" else 2
    forms = {"S": hdr.get_sform(coded=True), "Q": hdr.get_qform(coded=True)}
    order = [which] if which else ["S", "Q"]
    for k in order:
        M, c = forms[k]
        if M is not None and int(c) == code:
            affine = nib.load(str(nifti_path)).affine
            return affine @ np.linalg.inv(M)
    raise FormatError(
        f"coordinate system {system!r}: the subject's NIfTI ({Path(nifti_path).name}) has no "
        f"{'qform' if which == 'Q' else 'sform' if which == 'S' else 'sform or qform'} with code {code} "
        f"({space.lower()}); use the NIfTI Brainsight loaded, or export with the header's own space"
    )


def read(path: str | Path, subject=None) -> ImportResult:
    path = Path(path)
    header, sections = parse(path)
    system = header["coordinate system"]
    res = ImportResult(kind="brainsight", coordinate_system=system)
    try:
        image_from_file = _image_from_file(system, subject, res)
    except FormatError as e:
        raise FormatError(f"{path.name}: {e}") from None
    res.notes.append(f"Brainsight file version {header['version']}, {header.get('created by', 'unknown creator')}")
    cols, rows = sections.get("Target Name", ([], []))
    for r in rows:
        c = dict(zip(cols, r))
        T = _pose(c, path, c["Target Name"], r.line)
        if T is None:
            res.skipped.append({"name": c["Target Name"], "reason": "no position or orientation ((null))"})
            continue
        res.poses.append(ImportedPose(name=c["Target Name"], image_from_tool=image_from_file @ T))
    cols, rows = sections.get("Sample Name", ([], []))
    t0 = None
    missing = 0
    for r in rows:
        c = dict(zip(cols, r))
        T = _pose(c, path, c["Sample Name"], r.line)
        if T is None:
            missing += 1
        stamp = _timestamp(c)
        if stamp is not None and t0 is None:
            t0 = stamp
        power = c.get("Stim. Power A", c.get("Stim. Power"))
        res.samples.append(SampleRecord(
            name=c["Sample Name"], image_from_tool=None if T is None else image_from_file @ T,
            time_s=None if stamp is None else (stamp - t0).total_seconds(),
            intensity_pct_mso=_float(power, path, "Stim. Power", r.line),
            target=None if c.get("Assoc. Target", NULL) == NULL else c["Assoc. Target"],
            timestamp=None if stamp is None else stamp.isoformat(timespec="milliseconds"),
        ))
    if missing:
        res.skipped.append({"name": "samples without a pose", "count": missing, "reason": "position or matrix is (null)"})
    for name in ("Electrode Name", "Planned Landmark Name", "Session Landmark Name", "Session Name"):
        if sections.get(name, ([], []))[1]:
            res.notes.append(f"{len(sections[name][1])} '{name.removesuffix(' Name')}' rows not imported (not coil poses)")
    return res


def _float(v: str | None, path: Path, what: str, line: int | None = None) -> float | None:
    if v is None or v == NULL:
        return None
    where = f"{path.name} line {line}" if line is not None else path.name
    try:
        x = float(v)
    except ValueError:
        raise FormatError(f"{where}: {what} value {v!r} is not a number") from None
    if not math.isfinite(x):  # float() takes 'nan' and 'inf'; a pose of them is no pose
        raise FormatError(f"{where}: {what} value {v!r} is not a finite number; fix that row or export it again from Brainsight")
    return x


def _pose(c: dict, path: Path, name: str, line: int | None = None) -> np.ndarray | None:
    vals = [c.get(k) for k in POSE_COLUMNS]
    if any(v is None for v in vals):
        raise FormatError(f"{path.name}: {name}: columns {POSE_COLUMNS} expected; not a Brainsight pose table")
    if any(v == NULL for v in vals):
        return None
    nums = [_float(v, path, f"{name} {k}", line) for k, v in zip(POSE_COLUMNS, vals)]
    T = np.eye(4)
    T[:3, 3] = nums[:3]
    T[:3, :3] = np.array(nums[3:]).reshape(3, 3).T  # m<i>n<j>: column i, row j
    return to_tool(T, "brainsight")


def _timestamp(c: dict) -> dt.datetime | None:
    d, t = c.get("Date", NULL), c.get("Time", NULL)
    if d == NULL or t == NULL:
        return None
    try:
        return dt.datetime.fromisoformat(f"{d}T{t}")
    except ValueError:
        return None


# --- writing -----------------------------------------------------------------------------
def _pose_cells(image_from_tool: np.ndarray) -> list[str]:
    B = from_tool(image_from_tool, "brainsight")
    return [repr(float(v)) for v in B[:3, 3]] + [repr(float(B[j, i])) for i in range(3) for j in range(3)]


def brainsight_text(targets: list[ImportedPose], samples: list[SampleRecord] = (), session: str = "Session 1",
                    coordinate_system: str = "NIfTI:Scanner") -> str:
    """A version-12 export (the newest structure in the reference files): header, targets,
    and samples when there are any. Numbers carry every digit (a round trip is exact)."""
    head = list(HEADER_V12)
    head[1] = f"# Coordinate system: {coordinate_system}"
    out = head + ["# " + "\t".join(TARGET_COLUMNS)]
    for p in targets:
        out.append("\t".join([p.name] + _pose_cells(p.image_from_tool)))
    if samples:
        out.append("# " + "\t".join(SAMPLE_COLUMNS))
        for i, s in enumerate(samples, 1):
            c = dict.fromkeys(SAMPLE_COLUMNS, NULL)
            c.update({"Sample Name": s.name, "Session Name": session, "Index": str(i), "Creation Cause": "Remote",
                      "Crosshairs Driver": "Coil 1", "Offset": "0.0000"})
            if s.target:
                c["Assoc. Target"] = s.target
            if s.image_from_tool is not None:
                c.update(zip(POSE_COLUMNS, _pose_cells(s.image_from_tool)))
            if s.intensity_pct_mso is not None:
                c["Stim. Power A"] = repr(float(s.intensity_pct_mso))
            stamp = _stamp_of(s)
            if stamp is not None:
                c["Date"], c["Time"] = stamp.date().isoformat(), stamp.time().isoformat(timespec="milliseconds")
            out.append("\t".join(c[k] for k in SAMPLE_COLUMNS))
    return "\n".join(out) + "\n"


def _stamp_of(s: SampleRecord) -> dt.datetime | None:
    if s.timestamp:
        try:
            return dt.datetime.fromisoformat(s.timestamp)
        except ValueError:
            pass
    if s.time_s is not None:  # no wall clock: time from a nominal midnight start
        return dt.datetime(2000, 1, 1) + dt.timedelta(seconds=float(s.time_s))
    return None


def write(targets: list[ImportedPose], samples: list[SampleRecord], path: str | Path,
          coordinate_system: str = "NIfTI:Scanner") -> Path:
    """Targets and per-pulse samples as a Brainsight export (for #18's stimulation records).
    Poses are in the subject NIfTI's world; `coordinate_system` names it for Brainsight."""
    path = Path(path)
    write_text(path, brainsight_text(targets, samples, coordinate_system=coordinate_system))
    return path


__all__ = ["SAMPLE_COLUMNS", "TARGET_COLUMNS", "brainsight_text", "nifti_image_from_world", "parse", "read", "write"]
