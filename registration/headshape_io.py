"""Digitised head shapes in the formats labs have, as mm arrays.

- CSV: a header `x,y,z` or `name,x,y,z` (mm), optionally with an `on_hair` column (1/0,
  yes/no, true/false): the operator's "on hair" marks.
- Polhemus `.pos` (CTF/Brainstorm style): the first line holds the number of points; then one
  point a line, `label x y z` in cm, where the labels `nasion`/`nas`, `left`/`lpa` and
  `right`/`rpa` are the fiducials and numeric labels are head points.
- Polhemus Isotrak `.hsp` (head shape) and `.elp` (fiducials and electrodes): `//` comment
  lines; `%F x y z` lines are the fiducials in the order nasion, LPA, RPA; a `%N name` line
  names the coordinate line right after it (an electrode); other `%` lines and lines of one
  or two numbers (format codes, counts) are header; a line of three numbers is a head point,
  or, right after a `%N` line, that electrode.  The
  unit is metres in files from Polhemus/KIT systems; `unit="auto"` picks m, cm or mm by the
  points' median distance from their centroid (a head: ~0.08 m, ~8 cm, ~80 mm).
- MNE `.fif`: the `dig` points of the measurement info, read with `mne` (an optional extra:
  `pip install mne`), metres: cardinal points (nasion, LPA, RPA), EEG electrodes and extra
  head points; HPI coils are left out.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

UNITS = {"m": 1000.0, "cm": 10.0, "mm": 1.0}
TRUE_WORDS = {"1", "yes", "y", "true", "t", "hair"}
FALSE_WORDS = {"0", "no", "n", "false", "f", "", "bare"}
FIDUCIAL_ALIASES = {"nasion": "nasion", "nas": "nasion", "nz": "nasion", "left": "lpa", "lpa": "lpa",
                    "lpf": "lpa", "right": "rpa", "rpa": "rpa", "rpf": "rpa"}


class HeadShapeFileError(ValueError):
    """A head-shape file that cannot be read; the message names the file, the line and the fix."""


@dataclass(frozen=True)
class HeadShape:
    points_mm: np.ndarray  # (N, 3) head points
    on_hair: np.ndarray | None = None  # (N,) operator marks, when the file has them
    fiducials_mm: dict = field(default_factory=dict)  # nasion / lpa / rpa as digitised
    electrodes_mm: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    names: tuple[str, ...] = ()


def read_head_shape(path, unit: str = "auto") -> HeadShape:
    """Read a head-shape file by its extension (.csv, .pos, .hsp, .elp, .fif)."""
    path = Path(path)
    if not path.exists():
        raise HeadShapeFileError(f"head-point file not found: {path}")
    ext = path.suffix.lower()
    if unit not in ("auto", *UNITS):
        raise HeadShapeFileError(f"unit must be auto, m, cm or mm, got {unit!r}")
    if ext == ".csv":
        return _read_csv(path)
    if ext == ".pos":
        return _read_pos(path, unit)
    if ext in (".hsp", ".elp"):
        return _read_isotrak(path, unit)
    if ext == ".fif":
        return _read_fif(path)
    raise HeadShapeFileError(f"{path.name}: unknown head-shape format {ext or '(none)'}; "
                             "use .csv (x,y,z mm), Polhemus .pos/.hsp/.elp or MNE .fif")


MAX_FILE_BYTES = 64_000_000  # a head shape is thousands of points, a few MB at most


def _lines(path: Path) -> list[str]:
    size = Path(path).stat().st_size
    if size > MAX_FILE_BYTES:
        raise HeadShapeFileError(f"{Path(path).name} is {size / 1e6:.0f} MB, over the {MAX_FILE_BYTES / 1e6:.0f} MB a head shape takes; give the digitised points")
    return Path(path).read_text(encoding="utf-8-sig", errors="replace").splitlines()


def _read_csv(path: Path) -> HeadShape:
    try:
        rows = [r for r in csv.reader(_lines(path)) if r and any(c.strip() for c in r) and not r[0].lstrip().startswith("#")]
    except csv.Error as e:
        raise HeadShapeFileError(f"{Path(path).name}: not CSV ({e}); save it again as comma-separated text") from None
    if not rows:
        raise HeadShapeFileError(f"head-point file {path.name} is empty: expected a header x,y,z and one row per point")
    header = [h.strip().lower() for h in rows[0]]
    if header[-1:] == ["on_hair"]:
        core, hair_col = header[:-1], True
    else:
        core, hair_col = header, False
    if core not in (["x", "y", "z"], ["name", "x", "y", "z"]):
        raise HeadShapeFileError(f"head-point file {path.name}: the header must be x,y,z or name,x,y,z "
                                 f"(optionally ,on_hair), got {','.join(rows[0])}")
    named = core[0] == "name"
    pts, hair, names = [], [], []
    for i, r in enumerate(rows[1:], start=2):
        if len(r) != len(header):
            raise HeadShapeFileError(f"head-point file {path.name} line {i}: expected {len(header)} columns ({','.join(header)}), got {len(r)}")
        xyz = r[1:4] if named else r[0:3]
        try:
            pts.append([float(v) for v in xyz])
        except ValueError:
            raise HeadShapeFileError(f"head-point file {path.name} line {i}: x, y, z must be numbers in mm (got {','.join(xyz)})") from None
        names.append(r[0].strip() if named else f"p{i - 1}")
        if hair_col:
            word = r[-1].strip().lower()
            if word not in TRUE_WORDS | FALSE_WORDS:
                raise HeadShapeFileError(f"head-point file {path.name} line {i}: on_hair must be 1/0 or yes/no, got {r[-1]!r}")
            hair.append(word in TRUE_WORDS)
    if not pts:
        raise HeadShapeFileError(f"head-point file {path.name} has a header but no points")
    return HeadShape(np.array(pts, float), np.array(hair, bool) if hair_col else None, names=tuple(names))


def _read_pos(path: Path, unit: str) -> HeadShape:
    lines = [ln.strip() for ln in _lines(path) if ln.strip()]
    if not lines:
        raise HeadShapeFileError(f"{path.name} is empty: a .pos file starts with the number of points")
    try:
        count = int(lines[0].split()[0])
    except ValueError:
        raise HeadShapeFileError(f"{path.name} line 1: a .pos file starts with the number of points, got {lines[0]!r}") from None
    pts, fid = [], {}
    for i, ln in enumerate(lines[1:], start=2):
        parts = ln.split()
        if len(parts) < 4:
            raise HeadShapeFileError(f"{path.name} line {i}: expected 'label x y z' (cm), got {ln!r}")
        try:
            xyz = [float(v) for v in parts[-3:]]
        except ValueError:
            raise HeadShapeFileError(f"{path.name} line {i}: x, y, z must be numbers, got {ln!r}") from None
        label = " ".join(parts[:-3]).lower()
        if label in FIDUCIAL_ALIASES:
            fid[FIDUCIAL_ALIASES[label]] = xyz
        else:
            pts.append(xyz)
    if len(pts) + len(fid) != count and len(pts) != count:
        raise HeadShapeFileError(f"{path.name}: the first line says {count} points but the file has {len(pts) + len(fid)}; "
                                 "the file may be truncated")
    scale = UNITS["cm"] if unit == "auto" else UNITS[unit]
    return _scaled(path, pts, fid, [], scale)


def _read_isotrak(path: Path, unit: str) -> HeadShape:
    fid_order = ("nasion", "lpa", "rpa")
    pts, fids, elec, pending = [], [], [], None
    for i, raw in enumerate(_lines(path), start=1):
        ln = raw.strip()
        if not ln:
            continue
        name, pending = pending, None  # a %N name holds for the next line only
        if ln.startswith("//"):
            continue
        if ln.startswith("%"):
            key, _, rest = ln[1:].replace("\t", " ").partition(" ")
            key, rest = key.strip(), rest.strip()
            if key == "F":
                fids.append(_xyz(path, i, rest))
            elif key == "N":
                pending = rest or f"e{len(elec) + 1}"
            continue
        parts = ln.replace(",", " ").split()
        if len(parts) < 3 and all(_is_number(v) for v in parts):
            continue  # header: format code, revision, counts
        xyz = _xyz(path, i, ln)
        if name is not None:
            elec.append(xyz)
        else:
            pts.append(xyz)
    if len(fids) > 3:
        raise HeadShapeFileError(f"{path.name}: {len(fids)} %F fiducial lines; expected nasion, LPA, RPA (3)")
    fid = dict(zip(fid_order, fids))
    every = pts + fids + elec
    if not every:
        raise HeadShapeFileError(f"{path.name} holds no coordinates")
    scale = _auto_scale(np.array(every)) if unit == "auto" else UNITS[unit]
    return _scaled(path, pts, fid, elec, scale)


def _read_fif(path: Path) -> HeadShape:
    try:
        import mne
    except ImportError:
        raise HeadShapeFileError("reading .fif digitisations needs mne: pip install mne (an optional extra)") from None
    from mne.io.constants import FIFF

    try:
        info = mne.io.read_info(str(path), verbose="error")
    except Exception as e:  # mne raises many kinds for an unreadable file
        raise HeadShapeFileError(f"{path.name} is not a readable .fif file ({type(e).__name__}: {e})") from None
    pts, fid, elec = [], {}, []
    names = {FIFF.FIFFV_POINT_NASION: "nasion", FIFF.FIFFV_POINT_LPA: "lpa", FIFF.FIFFV_POINT_RPA: "rpa"}
    for d in info["dig"] or []:
        r = list(np.asarray(d["r"], float))
        if d["kind"] == FIFF.FIFFV_POINT_CARDINAL:
            fid[names.get(d["ident"], f"cardinal{d['ident']}")] = r
        elif d["kind"] == FIFF.FIFFV_POINT_EEG:
            elec.append(r)
        elif d["kind"] == FIFF.FIFFV_POINT_EXTRA:
            pts.append(r)
    return _scaled(path, pts, fid, elec, UNITS["m"])


def _xyz(path: Path, i: int, text: str) -> list[float]:
    parts = text.replace(",", " ").split()
    try:
        vals = [float(v) for v in parts]
    except ValueError:
        raise HeadShapeFileError(f"{path.name} line {i}: expected three numbers x y z, got {text!r}") from None
    if len(vals) != 3:
        raise HeadShapeFileError(f"{path.name} line {i}: expected three numbers x y z, got {len(vals)}")
    return vals


def _is_number(v: str) -> bool:
    try:
        float(v)
    except ValueError:
        return False
    return True


def _auto_scale(p: np.ndarray) -> float:
    """m, cm or mm by the spread of a head: median distance from the centroid ~0.08 m."""
    r = float(np.median(np.linalg.norm(p - p.mean(axis=0), axis=1))) if len(p) > 1 else float(np.linalg.norm(p))
    if r < 0.5:
        return UNITS["m"]
    if r < 30:
        return UNITS["cm"]
    return UNITS["mm"]


def _scaled(path, pts, fid, elec, scale) -> HeadShape:
    arr = np.array(pts, float).reshape(-1, 3) * scale
    if not np.all(np.isfinite(arr)):
        raise HeadShapeFileError(f"{Path(path).name}: NaN or infinite head-point coordinates")
    return HeadShape(arr, None, {k: np.array(v, float) * scale for k, v in fid.items()},
                     np.array(elec, float).reshape(-1, 3) * scale)
