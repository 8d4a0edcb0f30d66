"""NaviNIBS (PrecisionNeuroLab/NaviNIBS): targets and samples of a session.

Format, from NaviNIBS's public code (Navigator/Model/Session.py, Targets.py, Samples.py,
util/attrs.py; read, not copied): a session file `*.navinibs` is a zip of a folder whose
`SessionConfig.json` holds `formatVersion` ("0.0.2"), `softwareVersion`, `filepath`,
`subjectID`, `sessionID` and, per part, the name of the part's JSON file, e.g.
`"targets": "SessionConfig_Targets.json"`, `"samples": "SessionConfig_Samples.json"`.
Each part is a JSON list of items; an item's fields are its attrs fields without the
leading underscore, fields left at their default omitted:

- target: `key`, `targetCoord` [3], `entryCoord` [3], `angle` (deg, "from midline", measured
  against NaviNIBS's own MNI/fiducial frame), `depthOffset` (mm), `coilToMRITransf` (4x4,
  "-y axis along the handle, -z into the head, origin bottom face centre"), `isVisible`,
  `isHistorical`, `color`, ...; when `coilToMRITransf` is absent NaviNIBS derives it from
  target, entry and angle.
- sample: `key`, `timestamp` (ISO 8601), `coilToMRITransf`, `targetKey`, `coilKey`,
  `isVisible`, `isSelected`, `color`, `metadata` (JSON object).

NaviNIBS also merges a plain targets JSON (a list, or an object with "targets"). Its "MRI
space" is the NIfTI's world (nibabel affine), i.e. stimnav's image frame.
"""

from __future__ import annotations

import datetime as dt
import io
import json
import zipfile
from pathlib import Path

import numpy as np

from stimnav.planning.files.atomic_write import write_bytes
from stimnav.planning.files.bounded_read import MAX_TEXT_FILE_BYTES, read_bytes
from stimnav.planning.files.bounded_zip import read_member
from stimnav.planning.plan.formats.conventions import from_tool, to_tool
from stimnav.planning.plan.formats.records import FormatError, ImportedPose, ImportResult, SampleRecord, unit

CONFIG = "SessionConfig.json"
FORMAT_VERSION = "0.0.2"


def _load_json(data: bytes, where: str):
    try:
        return json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise FormatError(f"{where} is truncated or not JSON ({e}); copy the NaviNIBS session again") from None


def _parts(path: Path) -> tuple[dict | None, list, list]:
    """(config or None, targets list, samples list) from a .navinibs zip, a session folder,
    its SessionConfig.json, or a targets JSON."""
    if zipfile.is_zipfile(path):
        try:
            with zipfile.ZipFile(path) as z:
                names = {Path(n).as_posix().removeprefix("./"): n for n in z.namelist()}
                if CONFIG not in names:
                    raise FormatError(f"{path.name}: a zip without {CONFIG}; not a NaviNIBS session file")
                # Bounded whatever the member's header claims: a small .navinibs may hold a huge JSON.
                read = lambda n: read_member(z, names[n], MAX_TEXT_FILE_BYTES, f"{path.name}/{n}") if n in names else None  # noqa: E731
                return _from_config(_load_json(read(CONFIG), f"{path.name}/{CONFIG}"), read, path.name)
        except zipfile.BadZipFile:
            raise FormatError(f"{path.name} is a truncated zip; copy the NaviNIBS session file again") from None
    folder = path if path.is_dir() else path.parent
    if path.is_dir() or path.name == CONFIG:
        cfg_path = folder / CONFIG
        if not cfg_path.is_file():
            raise FormatError(f"{path}: no {CONFIG}; not a NaviNIBS session folder")

        def read(n):
            p = folder / n
            return read_bytes(p) if p.is_file() else None

        return _from_config(_load_json(read_bytes(cfg_path), str(cfg_path)), read, str(folder))
    raw = _load_json(read_bytes(path), path.name)
    if isinstance(raw, dict) and "formatVersion" in raw:
        raise FormatError(f"{path.name}: a NaviNIBS SessionConfig under another name; import the session folder or .navinibs file")
    if isinstance(raw, dict) and isinstance(raw.get("targets"), list):
        return None, raw["targets"], raw.get("samples", []) if isinstance(raw.get("samples"), list) else []
    if isinstance(raw, list):
        return None, raw, []
    raise FormatError(f"{path.name}: JSON that is neither a NaviNIBS session nor a NaviNIBS targets list")


def _from_config(cfg, read, where: str):
    if not isinstance(cfg, dict) or "formatVersion" not in cfg:
        raise FormatError(f"{where}: {CONFIG} has no formatVersion; not a NaviNIBS session")
    out = []
    for part in ("targets", "samples"):
        name = cfg.get(part)
        if name is None:
            out.append([])
            continue
        data = read(name)
        if data is None:
            raise FormatError(f"{where}: {CONFIG} names {name}, which is missing; the session is incomplete")
        items = _load_json(data, f"{where}/{name}")
        if not isinstance(items, list):
            raise FormatError(f"{where}/{name}: expected a list of {part}")
        out.append(items)
    return cfg, out[0], out[1]


def looks_like(path: Path, head: bytes) -> bool:
    if path.is_dir():
        return (path / CONFIG).is_file()
    if path.name == CONFIG or head.startswith(b"PK"):
        return True
    return b'"coilToMRITransf"' in head or b'"targetCoord"' in head or b'"formatVersion"' in head


def _matrix(v, where: str) -> np.ndarray:
    try:
        M = np.asarray(v, float)
    except (TypeError, ValueError):
        M = np.zeros(0)
    if M.shape != (4, 4) or not np.all(np.isfinite(M)):
        raise FormatError(f"{where}: coilToMRITransf must be a finite 4x4 matrix")
    return M


def _vec(v, where: str) -> np.ndarray | None:
    if v is None:
        return None
    a = np.asarray(v, float).reshape(-1)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise FormatError(f"{where}: expected three finite numbers")
    return a


def read(path: str | Path) -> ImportResult:
    from stimnav.planning.placement.scalp import frames, handle_direction

    path = Path(path)
    cfg, targets, samples = _parts(path)
    res = ImportResult(kind="navinibs", coordinate_system="MRI (the NIfTI's world, RAS)")
    if cfg is not None:
        res.notes.append(f"NaviNIBS session format {cfg.get('formatVersion')}, subject {cfg.get('subjectID')!r}")
    for i, t in enumerate(targets):
        if not isinstance(t, dict):
            raise FormatError(f"{path.name}: target {i} is not an object")
        name = str(t.get("key", f"target {i}"))
        if t.get("isHistorical"):
            res.skipped.append({"name": name, "reason": "historical copy of an edited target"})
            continue
        tgt = _vec(t.get("targetCoord"), f"{name} targetCoord")
        ent = _vec(t.get("entryCoord"), f"{name} entryCoord")
        if t.get("coilToMRITransf") is not None:
            T = to_tool(_matrix(t["coilToMRITransf"], name), "navinibs")
            res.poses.append(ImportedPose(name=name, image_from_tool=T, target_mm=tgt, entry_mm=ent))
        elif tgt is not None and ent is not None and np.linalg.norm(tgt - ent) > 1e-6:
            z = unit(tgt - ent)
            origin = ent - float(t.get("depthOffset") or 0.0) * z
            T = frames(origin, z, handle_direction(-z, 0.0))[0]
            res.poses.append(ImportedPose(
                name=name, image_from_tool=T, target_mm=tgt, entry_mm=ent, handle_known=False,
                notes=f"no coilToMRITransf: axis from entry->target; NaviNIBS angle {t.get('angle')} deg is relative to "
                "its own midline frame, handle set at stimnav angle 0"))
        else:
            res.skipped.append({"name": name, "reason": "neither coilToMRITransf nor distinct target and entry"})
    t0 = None
    for i, s in enumerate(samples):
        if not isinstance(s, dict):
            raise FormatError(f"{path.name}: sample {i} is not an object")
        name = str(s.get("key", f"sample {i}"))
        stamp = None
        if s.get("timestamp"):
            try:
                stamp = dt.datetime.fromisoformat(str(s["timestamp"]))
            except ValueError:
                raise FormatError(f"{path.name}: sample {name}: timestamp {s['timestamp']!r} is not ISO 8601") from None
        t0 = t0 or stamp
        T = None if s.get("coilToMRITransf") is None else to_tool(_matrix(s["coilToMRITransf"], name), "navinibs")
        md = s.get("metadata") or {}
        res.samples.append(SampleRecord(
            name=name, image_from_tool=T, time_s=None if stamp is None else (stamp - t0).total_seconds(),
            intensity_pct_mso=_opt(md.get("intensity_pct_mso")), didt_a_per_us=_opt(md.get("didt_a_per_us")),
            response_uv=_opt(md.get("response_uv")), target=s.get("targetKey"),
            timestamp=None if stamp is None else stamp.isoformat(timespec="microseconds")))
    untracked = sum(1 for s in res.samples if s.image_from_tool is None)
    if untracked:
        res.skipped.append({"name": "samples without a pose", "count": untracked, "reason": "no coilToMRITransf"})
    return res


def _opt(v):
    return None if v is None else float(v)


def session_bytes(targets: list[ImportedPose], samples: list[SampleRecord] = (), subject_id: str = "",
                  session_id: str = "stimnav export", filename: str = "session.navinibs") -> bytes:
    """A .navinibs zip with SessionConfig.json, SessionConfig_Targets.json and (when there
    are samples) SessionConfig_Samples.json. Targets carry coilToMRITransf (authoritative
    in NaviNIBS), target and entry; `angle` is left out so NaviNIBS computes it in its own
    midline frame."""
    tlist = []
    for p in targets:
        T = np.asarray(p.image_from_tool, float)
        d = {"key": p.name, "coilToMRITransf": from_tool(T, "navinibs").tolist(), "entryCoord": T[:3, 3].tolist()}
        if p.target_mm is not None:
            d["targetCoord"] = np.asarray(p.target_mm, float).tolist()
        tlist.append(d)
    slist = []
    base = dt.datetime(2000, 1, 1)
    for s in samples:
        d = {"key": s.name}
        stamp = s.timestamp or (base + dt.timedelta(seconds=s.time_s or 0.0)).isoformat(timespec="microseconds")
        d["timestamp"] = stamp
        if s.image_from_tool is not None:
            d["coilToMRITransf"] = from_tool(s.image_from_tool, "navinibs").tolist()
        if s.target:
            d["targetKey"] = s.target
        md = {k: getattr(s, k) for k in ("intensity_pct_mso", "didt_a_per_us", "response_uv") if getattr(s, k) is not None}
        if md:
            d["metadata"] = md
        slist.append(d)
    cfg = {"formatVersion": FORMAT_VERSION, "softwareVersion": "stimnav", "filepath": filename,
           "subjectID": subject_id, "sessionID": session_id, "targets": "SessionConfig_Targets.json"}
    if slist:
        cfg["samples"] = "SessionConfig_Samples.json"
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr(CONFIG, json.dumps(cfg, indent=2))
        z.writestr("SessionConfig_Targets.json", json.dumps(tlist, indent=2))
        if slist:
            z.writestr("SessionConfig_Samples.json", json.dumps(slist, indent=2))
    return buf.getvalue()


def write(targets: list[ImportedPose], samples: list[SampleRecord], path: str | Path, subject_id: str = "") -> Path:
    path = Path(path)
    write_bytes(path, session_bytes(targets, samples, subject_id=subject_id, filename=path.name))
    return path


__all__ = ["read", "session_bytes", "write"]
