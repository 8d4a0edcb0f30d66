"""The app's side of other navigators' files: an uploaded Localite / Brainsight / NaviNIBS /
Slicer file becomes the session's plan (through the same checked path as a stimnav plan
upload, so a bad file changes nothing), and the plan is handed out in their formats."""

from __future__ import annotations

from stimnav.app.uploads import UploadError, check_size, safe_name
from stimnav.planning.plan.formats import FormatError, plan_from_import, read_file
from stimnav.planning.plan.formats import export_plan

EXPORT_NAMES = {"localite": "InstrumentMarkers.xml", "localite-triggers": "TriggerMarkers.xml",
                "brainsight": "brainsight.txt", "navinibs": "session.navinibs", "slicer": "plan.mrk.json",
                "csv": "plan.csv"}
MAX_IMPORT_MB = 20.0


def import_navigator_file(app, name: str, content: bytes) -> dict:
    """Read the file, plan its poses on the session's subject, load that plan; a summary."""

    name = safe_name(name)
    try:
        check_size(name, content, MAX_IMPORT_MB)
        folder = app.session.folder / "imports"
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / name
        path.write_bytes(content)  # kept: the session folder holds what was imported
        try:
            res = read_file(path, app.subject)
            plan = plan_from_import(res, app.subject, source=name)
        except (FormatError, ValueError) as e:
            path.unlink(missing_ok=True)
            raise UploadError(f"{name}: {e}") from None
    except UploadError as e:
        app.session.record("upload_rejected", file_kind="navigator", name=name, size_bytes=len(content), reason=str(e))
        raise
    try:
        app.plan.adopt(plan, "plan_uploaded", name=name + ".plan.json")
    except UploadError as e:
        app.session.record("upload_rejected", file_kind="navigator", name=name, size_bytes=len(content), reason=str(e))
        raise
    summary = {"name": name, "kind": res.kind, "coordinate_system": res.coordinate_system, "targets": len(plan.targets),
               "flagged": sum(1 for p in plan.poses if p.warnings), "skipped": sum(s.get("count", 1) for s in res.skipped)}
    app.session.record("navigator_imported", file_kind=summary["kind"], **{k: v for k, v in summary.items() if k != "kind"})
    return summary


def navigator_file(app, fmt: str) -> tuple[str, bytes]:
    """(file name, content) of the session's plan in another navigator's format; written
    under <session>/exports/ too."""

    if fmt not in EXPORT_NAMES:
        raise ValueError(f"unknown export format {fmt!r}; use one of {', '.join(EXPORT_NAMES)}")
    plan = app.plan.plan
    if plan is None:
        raise ValueError("no plan yet: press 'Plan tool poses' or import a navigator file first")
    fname = f"{safe_name(plan.subject.name)}-{EXPORT_NAMES[fmt]}"
    out = app.session.folder / "exports" / fname
    out.parent.mkdir(parents=True, exist_ok=True)
    export_plan(plan, fmt, out)
    app.session.record("plan_exported", format=fmt, file=str(out))
    return fname, out.read_bytes()
