"""The study file: a CSV with one row per participant, checked whole before any work.

Columns: `id`, `mri` (a T1: NIfTI, .mgz, a DICOM folder or a .zip of one), `targets` (10-10
names such as C3, presets such as m1-hand, or `mni:X;Y;Z`, separated by `|`), and optionally
`landmarks` (a file `stimnav subject build --landmarks` reads), `head_points` (a head-shape
file `stimnav register --head-points` reads, with its fiducials), `coil` (default fig8-70) and
`series` (the DICOM series number, for a folder holding several, as `subject build --series`).
Relative paths are relative to the study file's folder (a study travels with its data).

What can be told from the file alone is refused here in one line (a missing column, a
duplicate id, an unknown target name or coil, a missing file); what only the build finds (a
T1 that is not a head, a broken landmarks file) fails that participant alone, in its job.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path

from stimnav.planning.dose.coil_models import COILS
from stimnav.planning.files.bounded_read import read_text
from stimnav.planning.files.csv_rows import csv_rows
from stimnav.planning.targets.eeg import EegError, canonical_name, position_names
from stimnav.planning.targets.named import PRESETS

REQUIRED = ("id", "mri", "targets")
OPTIONAL = ("landmarks", "head_points", "coil", "series")
DEFAULT_COIL = "fig8-70"
# an id names the participant's folder: nothing a path could misread (no '/', '..', spaces)
ID_PATTERN = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$")
RESERVED = ("results.csv", "results.json")  # the table's files, beside the participants' folders


class StudyError(ValueError):
    """The study file cannot be run as written; one line naming the file, line and fix."""


@dataclass(frozen=True)
class TargetSpec:
    """One target of a participant: as written in the study (`text`), and what it is."""

    text: str  # as written, the name the results use
    kind: str  # "eeg", "preset" or "mni"
    name: str  # the 10-10 name (canonical), the preset, or "mni"
    mni_mm: tuple[float, float, float] | None = None


@dataclass(frozen=True)
class Participant:
    id: str
    mri: Path
    targets: tuple[TargetSpec, ...]
    landmarks: Path | None = None
    head_points: Path | None = None
    coil: str = DEFAULT_COIL
    series: int | None = None  # DICOM series number, for a folder holding several
    line: int = 0  # in the study file, for messages


@dataclass(frozen=True)
class Study:
    path: Path
    participants: tuple[Participant, ...]


def read_study(path: str | Path) -> Study:
    path = Path(path)
    label = f"study file {path.name}"
    text = read_text(path, encoding="utf-8-sig", errors="replace", what=label)
    rows = [(i, r) for i, r in enumerate(csv_rows(text.splitlines(), label), start=1)
            if r and any(c.strip() for c in r) and not r[0].lstrip().startswith("#")]
    if not rows:
        raise StudyError(f"{label} is empty: write a header id,mri,targets and one row per participant")
    header = [h.strip().lower() for h in rows[0][1]]
    missing = [c for c in REQUIRED if c not in header]
    if missing:
        raise StudyError(f"{label}: no column {', '.join(missing)}; the header needs id,mri,targets "
                         f"(optional: {','.join(OPTIONAL)})")
    unknown = [c for c in header if c not in REQUIRED + OPTIONAL]
    if unknown:
        raise StudyError(f"{label}: unknown column {unknown[0]!r}; the columns are {','.join(REQUIRED + OPTIONAL)}")
    twice = sorted({c for c in header if header.count(c) > 1})
    if twice:
        raise StudyError(f"{label}: column {twice[0]!r} appears twice; give each column once")
    base = path.resolve().parent
    seen: dict[str, int] = {}
    out = []
    for line, r in rows[1:]:
        if len(r) != len(header):
            raise StudyError(f"{label} line {line}: expected {len(header)} columns ({','.join(header)}), got {len(r)}")
        cell = {k: v.strip() for k, v in zip(header, r)}
        where = f"{label} line {line}"
        pid = cell["id"]
        if not ID_PATTERN.match(pid):
            raise StudyError(f"{where}: id {pid!r} names the participant's folder: use letters, digits, '.', '_' or '-' "
                             "(up to 64, starting with a letter or digit)")
        if pid.lower() in RESERVED:
            raise StudyError(f"{where}: id {pid!r} is the name of the study's own table in the output folder; rename the participant")
        if pid.lower() in seen:  # folders differing only by case collide on some file systems
            raise StudyError(f"{where}: id {pid!r} already on line {seen[pid.lower()]}; give each participant one row")
        seen[pid.lower()] = line
        coil = cell.get("coil") or DEFAULT_COIL
        if coil not in COILS:
            raise StudyError(f"{where}: unknown coil {coil!r}; use one of {', '.join(COILS)}")
        out.append(Participant(
            id=pid,
            mri=_file(base, cell["mri"], f"{where} ({pid}): mri", required=True),
            targets=_targets(cell["targets"], f"{where} ({pid})"),
            landmarks=_file(base, cell.get("landmarks", ""), f"{where} ({pid}): landmarks"),
            head_points=_file(base, cell.get("head_points", ""), f"{where} ({pid}): head_points"),
            coil=coil,
            series=_series(cell.get("series", ""), f"{where} ({pid})"),
            line=line,
        ))
    if not out:
        raise StudyError(f"{label} has a header but no participants")
    return Study(path, tuple(out))


def _file(base: Path, text: str, what: str, required: bool = False) -> Path | None:
    if not text:
        if required:
            raise StudyError(f"{what} is empty: give the T1 (NIfTI, .mgz, DICOM folder or .zip)")
        return None
    p = Path(text).expanduser()
    p = p if p.is_absolute() else base / p
    if not p.exists():
        raise StudyError(f"{what} {text!r}: no such file or folder ({p}); check the path (relative paths start at the study file's folder)")
    return p


def _series(text: str, where: str) -> int | None:
    if not text:
        return None
    if not text.isdigit():
        raise StudyError(f"{where}: series {text!r}: give the DICOM series number (a whole number, e.g. 19), or leave it empty")
    return int(text)


def _targets(text: str, where: str) -> tuple[TargetSpec, ...]:
    items = [t.strip() for t in text.split("|")]
    if not any(items):
        raise StudyError(f"{where}: no targets; write names such as C3|m1-hand|mni:-37;-21;58")
    out, seen = [], set()
    for t in items:
        if not t:
            raise StudyError(f"{where}: an empty target in {text!r}; separate targets with a single '|'")
        spec = parse_target(t, where)
        if spec.text in seen:
            raise StudyError(f"{where}: target {t!r} appears twice")
        seen.add(spec.text)
        out.append(spec)
    return tuple(out)


def parse_target(text: str, where: str = "target") -> TargetSpec:
    """`C3` (a 10-10 name, T3-T6 accepted), `m1-hand` / `beam-f3` (presets) or `mni:X;Y;Z`."""
    if text.lower().startswith("mni:"):
        bits = text[4:].split(";")
        try:
            xyz = tuple(float(b) for b in bits)
        except ValueError:
            xyz = ()
        if len(xyz) != 3 or not all(math.isfinite(v) for v in xyz):
            raise StudyError(f"{where}: target {text!r}: write an MNI point as mni:X;Y;Z in mm, e.g. mni:-37;-21;58")
        return TargetSpec(text, "mni", "mni", xyz)
    if text.lower() in PRESETS:
        return TargetSpec(text, "preset", text.lower())
    try:
        name = canonical_name(text, position_names())
    except EegError:
        raise StudyError(f"{where}: unknown target {text!r}: use a 10-10 name (C3, F3, FC1...), a preset "
                         f"({', '.join(PRESETS)}) or mni:X;Y;Z") from None
    return TargetSpec(text, "eeg", name)
