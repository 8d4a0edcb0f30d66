"""One participant of a study, start to finish, as a plain function (`run_participant`) that
any worker can run: build the subject from the T1 (planning.subject.build, as `stimnav subject
build`), place each named target on it (planning.targets.named, as `stimnav targets`), the
depths, the coil's E-field there and the %MSO for the wanted field (planning.dose, as `stimnav
efield --position ... --field-v-m ...`), and, given a head-shape file, how well it fits this
head (registration.headshape, as `stimnav register --head-points`).

The participant's folder `OUT/<id>/` holds `subject/` (the subject folder), `build.json` (what
it was built from), `targets.csv` (for `stimnav plan --targets`) and, written last, the
completion record `result.json`: the inputs' key and the participant's rows. A participant
whose record matches its row in the study is finished (`finished_record`); one whose subject
was built from the same inputs keeps it (a changed target list redoes the targets, not the
build). A failure writes `failed.json` instead and is tried again next run.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import time
import traceback
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from stimnav.planning.files.atomic_write import write_text
from stimnav.planning.study.results import empty_row
from stimnav.planning.study.study_file import Participant, TargetSpec

RECORD = "result.json"
FAILED = "failed.json"
BUILD_RECORD = "build.json"
SUBJECT_DIR = "subject"
RECORD_FORMAT = "stimnav-batch-participant"
RECORD_VERSION = 1


@dataclass(frozen=True)
class DoseOptions:
    field_v_m: float = 100.0  # the wanted |E| at the target, for the %MSO
    didt_max_a_per_us: float = 100.0  # the stimulator's dI/dt with the coil at 100 % output


def _stamp(path: Path | None) -> list | None:
    """What identifies a file's content cheaply: its path, size and modification time (for a
    DICOM folder, those of every file in it). A changed input changes the key, and redoes."""
    if path is None:
        return None
    p = Path(path).resolve()
    if p.is_dir():
        files = sorted(f for f in p.rglob("*") if f.is_file())
        return [str(p), [[str(f.relative_to(p)), f.stat().st_size, f.stat().st_mtime_ns] for f in files]]
    st = p.stat()
    return [str(p), st.st_size, st.st_mtime_ns]


def _digest(obj) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True).encode()).hexdigest()


def build_key(p: Participant) -> str:
    return _digest({"mri": _stamp(p.mri), "series": p.series, "landmarks": _stamp(p.landmarks)})


def row_key(p: Participant, options: DoseOptions) -> str:
    return _digest({"build": build_key(p), "targets": [t.text for t in p.targets], "coil": p.coil,
                    "head_points": _stamp(p.head_points), "field_v_m": options.field_v_m,
                    "didt_max_a_per_us": options.didt_max_a_per_us})


def _read_json(path: Path) -> dict | None:
    try:
        d = json.loads(path.read_text())
    except (OSError, ValueError):
        return None  # absent, or cut short by a kill: not finished
    return d if isinstance(d, dict) else None


def finished_record(p: Participant, out_dir: str | Path, options: DoseOptions) -> dict | None:
    """The participant's completion record when it was finished from these very inputs."""
    d = _read_json(Path(out_dir) / p.id / RECORD)
    if d and d.get("format") == RECORD_FORMAT and d.get("version") == RECORD_VERSION and d.get("key") == row_key(p, options):
        return d
    return None


def run_participant(p: Participant, out_dir: str | Path, options: DoseOptions = DoseOptions()) -> dict:
    """Do the participant; return its record ({"id", "status": "done"|"failed", "error",
    "rows", "seconds", "warnings"}). Never raises for the participant's own problems: the
    record says what went wrong, so one bad participant cannot stop a study."""
    t0 = time.perf_counter()
    folder = Path(out_dir) / p.id
    try:
        folder.mkdir(parents=True, exist_ok=True)
        done = finished_record(p, out_dir, options)
        if done is not None:
            return done
        (folder / RECORD).unlink(missing_ok=True)  # from other inputs: no longer true
        subject, built = _subject(p, folder)
        rows, notes = _rows(p, subject, folder, options)
    except Exception as e:  # the participant's problem, whatever it is: its rows say why, the study goes on
        error = _message(e)
        rec = {"format": RECORD_FORMAT, "version": RECORD_VERSION, "id": p.id, "status": "failed", "error": error,
               "seconds": {"total": time.perf_counter() - t0}, "warnings": [],
               "rows": [empty_row(id=p.id, target=t.text, status="failed", error=error, coil=p.coil) for t in p.targets]}
        if not isinstance(e, (ValueError, OSError)):
            rec["traceback"] = traceback.format_exc()  # a bug in stimnav: keep what a report needs
        try:
            write_text(folder / FAILED, json.dumps(rec, indent=1) + "\n")
        except OSError:
            pass  # the folder itself is the problem; the record still goes back to the caller
        return rec
    rec = {"format": RECORD_FORMAT, "version": RECORD_VERSION, "key": row_key(p, options), "id": p.id,
           "status": "done", "error": None, "rows": rows, "warnings": notes,
           "seconds": {"build": built, "total": time.perf_counter() - t0}}
    (folder / FAILED).unlink(missing_ok=True)
    write_text(folder / RECORD, json.dumps(rec, indent=1) + "\n")  # last: the participant is finished
    return rec


def _message(e: BaseException) -> str:
    text = " ".join((str(e) or type(e).__name__).split())
    if isinstance(e, OSError) and e.filename and str(e.filename) not in text:
        text = f"{e.filename}: {text}"
    return text if isinstance(e, (ValueError, OSError)) else f"internal error: {type(e).__name__}: {text}"


def _subject(p: Participant, folder: Path):
    """The participant's subject: the one built before from the same inputs, or a new build.
    Returns (subject, build seconds; 0 when reused)."""
    from stimnav.planning.subject.build import build_subject
    from stimnav.planning.subject.model import MANIFEST, load_subject

    sub = folder / SUBJECT_DIR
    key = build_key(p)
    before = _read_json(folder / BUILD_RECORD)
    if before and before.get("key") == key and (sub / MANIFEST).is_file():
        return load_subject(sub), 0.0
    (folder / BUILD_RECORD).unlink(missing_ok=True)
    shutil.rmtree(sub, ignore_errors=True)  # built from other inputs (or cut short)
    t0 = time.perf_counter()
    report = build_subject(p.mri, sub, name=p.id, series=p.series, landmarks=p.landmarks)
    seconds = time.perf_counter() - t0
    write_text(folder / BUILD_RECORD, json.dumps({"key": key, "mri": str(p.mri), "seconds": report.seconds,
                                                  "warnings": report.warnings}, indent=1) + "\n")
    return report.subject, seconds


def _site(subject, t: TargetSpec):
    from stimnav.planning.targets import named as nt

    if t.kind == "eeg":
        return nt.eeg_target(subject, t.name)
    if t.kind == "preset":
        return nt.preset_target(subject, t.name)
    return nt.mni_target(subject, t.mni_mm, t.text)


def _rows(p: Participant, subject, folder: Path, options: DoseOptions) -> tuple[list[dict], list[str]]:
    from stimnav.planning.dose.coil_models import get_coil
    from stimnav.planning.dose.efield import plan_efield
    from stimnav.planning.dose.sphere import mso_percent
    from stimnav.planning.targets.named import in_mni, write_targets_csv

    coil = get_coil(p.coil)
    shape = _headshape(subject, p.head_points) if p.head_points is not None else {}
    rows, sites = [], []
    for t in p.targets:
        base = dict(id=p.id, target=t.text, coil=p.coil, subject_folder=str(folder / SUBJECT_DIR), **shape)
        try:  # a target this head cannot take (an MNI point outside it) fails its row alone
            site = _site(subject, t)
            cortex = np.asarray(site.target().point_mm, float)
            dose = plan_efield(subject, cortex, coil)  # as `stimnav efield --position/--mni/--preset` does
            e = float(np.linalg.norm(dose.e_at_target))
            mni = in_mni(subject, [site])[0]["cortex_mm"]
        except ValueError as err:
            rows.append(empty_row(**base, status="failed", error=_message(err)))
            continue
        sites.append(site)
        rows.append(empty_row(
            **base, status="done",
            **dict(zip(("image_x_mm", "image_y_mm", "image_z_mm"), map(float, cortex))),
            **dict(zip(("mni_x_mm", "mni_y_mm", "mni_z_mm"), map(float, mni))),
            **dict(zip(("scalp_x_mm", "scalp_y_mm", "scalp_z_mm"), map(float, site.entry_mm))),
            depth_mm=site.depth_mm, axis_depth_mm=site.axis_depth_mm,
            e_v_m_per_a_us=e, e_normal_v_m_per_a_us=dose.e_normal_inward, angle_deg=float(dose.angle_deg),
            field_v_m=options.field_v_m, didt_max_a_per_us=options.didt_max_a_per_us,
            mso_percent=mso_percent(e, options.field_v_m, options.didt_max_a_per_us),
        ))
    if sites:  # the file `stimnav plan --targets` reads, for the targets this head took
        write_targets_csv(sites, folder / "targets.csv")
    notes = list((_read_json(folder / BUILD_RECORD) or {}).get("warnings", []))
    if shape.get("headshape_status") not in (None, "fits"):
        notes.append(f"head shape {p.head_points.name}: {shape['headshape_status']}")
    return rows, notes


def _headshape(subject, path: Path) -> dict:
    """How the participant's digitised head shape fits the built head: the landmark fit of its
    fiducials, then the head-shape registration; a refusal (another head, another unit) is the
    finding here, not a failure of the participant."""
    from stimnav.registration.headshape import register_head_shape
    from stimnav.registration.headshape_io import read_head_shape
    from stimnav.registration.points import fit_points

    head = read_head_shape(path)
    names = [k for k in ("nasion", "lpa", "rpa") if k in head.fiducials_mm]
    if len(names) < 3 or len(head.points_mm) == 0:
        raise ValueError(f"head_points {path.name}: needs the nasion, lpa and rpa fiducials and head points "
                         f"(found fiducials {', '.join(names) or 'none'}, {len(head.points_mm)} points)")
    missing = [k for k in names if k not in subject.landmarks]
    if missing:
        raise ValueError(f"head_points {path.name}: the subject has no {', '.join(missing)} landmark to match the fiducials")
    image_lm = {k: np.asarray(v, float) for k, v in subject.landmarks.items()}
    tracker_lm = {k: np.asarray(head.fiducials_mm[k], float) for k in names}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        fit = fit_points({k: image_lm[k] for k in names}, tracker_lm, labels=("image", "head-point fiducial"))
        try:
            shape = register_head_shape(fit.a_from_b, head.points_mm, subject.skin, image_lm, tracker_lm,
                                        on_hair=head.on_hair,
                                        electrodes_tracker=head.electrodes_mm if len(head.electrodes_mm) else None)
        except ValueError as e:
            return {"headshape_status": f"refused: {_message(e)}", "headshape_rms_mm": None}
    rms = shape.refinement.inlier_rms_after_mm
    return {"headshape_status": "fits", "headshape_rms_mm": float(rms) if np.isfinite(rms) else None}
