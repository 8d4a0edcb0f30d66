"""Localite TMS Navigator: InstrumentMarker, EntryTarget and TriggerMarker XML.

The structure, as the real session files show it (`reference/nnav/localite/`):

- `InstrumentMarkerList coordinateSpace="RAS|LPS"` > `InstrumentMarker alwaysVisible index
  selected` > `Marker [additionalInformation] color description set` > `Matrix4D
  data00..data33` (row major, translation in mm). Planned coil poses.
- `EntryTargetList coordinateSpace` > `Entry|Target alwaysVisible index selected` > `Marker
  color description drawAura radius set` > `ColVec3D data0..data2`. Entry/target pairs.
- `TriggerMarkerList coordinateSpace isOnlineReading startTime` > `ResponseParameters` with
  three `responseDescription`s, then one `TriggerMarker color description recordingTime(ms)
  selected set visibility` per pulse > `ResponseValues` (`Value key=valueA` dI/dt A/us,
  `response` uV, `amplitudeA` % MSO) + `Matrix4D`. A pulse the tracker did not see carries
  the identity matrix (and `set="false"`): it has no pose.

Matrix columns (see `conventions`): column 0 is the coil normal into the head, column 1 the
handle. `LPS` coordinates are the same world as the image's RAS with x and y negated (DICOM
patient coordinates vs NIfTI's), so `image = diag(-1, -1, 1) @ lps`; this holds when the
NIfTI was converted from the DICOM series Localite loaded (dcm2niix keeps the patient
origin).
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from stimnav.planning.files.atomic_write import write_bytes
from stimnav.planning.files.bounded_read import read_bytes
from stimnav.planning.plan.formats.conventions import RAS_FROM_LPS, from_tool, to_tool
from stimnav.planning.plan.formats.records import FormatError, ImportedPose, ImportResult, SampleRecord, unit

ROOTS = {
    "InstrumentMarkerList": "localite-instrument-markers",
    "EntryTargetList": "localite-entry-target",
    "TriggerMarkerList": "localite-trigger-markers",
}
COMMENT = (
    "All positions are saved in the coordinate system of the corresponding medical data.\n"
    "NIfTI image data are recommended using RAS system (x-axis increases from the left hand side to the right hand side of the patient,\n"
    "y-axis increases from the posterior side to the anterior side of the patient and z-axis increases from the feet toward the head of the patient)."
)
RESPONSE_DESCRIPTIONS = (  # as Localite writes them
    {"id": "response", "maxValue": "51200.0", "minValue": "-51200.0", "name": "Response", "unit": "uV"},
    {"id": "valueA", "maxValue": "200.0", "minValue": "0.0", "name": "Value A (di/dt)", "unit": "A/us"},
    {"id": "amplitudeA", "maxValue": "100.0", "minValue": "0.0", "name": "Amplitude A", "unit": "%"},
)
_KEYS = [f"data{r}{c}" for r in range(4) for c in range(4)]


def parse_root(path: Path) -> ET.Element:
    try:
        return ET.fromstring(read_bytes(path))
    except ET.ParseError as e:
        line, col = e.position
        raise FormatError(
            f"{path.name} is truncated or not well-formed XML (line {line}, column {col}); "
            "copy the file again from the Localite session folder"
        ) from None


def read(path: str | Path) -> ImportResult:
    path = Path(path)
    root = parse_root(path)
    kind = ROOTS.get(root.tag)
    if kind is None:
        raise FormatError(
            f"{path.name}: XML with root <{root.tag}>, not a Localite InstrumentMarkerList, EntryTargetList "
            "or TriggerMarkerList (Session.xml, TriggerData and registration files hold no coil poses)"
        )
    space = root.get("coordinateSpace")
    if space not in ("RAS", "LPS"):
        raise FormatError(
            f"{path.name}: coordinateSpace {space!r} is unknown; stimnav reads Localite RAS or LPS files "
            "(export the markers again from TMS Navigator)"
        )
    res = ImportResult(kind=kind, coordinate_system=space)
    world = RAS_FROM_LPS if space == "LPS" else np.eye(4)
    res.notes.append(
        "LPS mapped to image RAS as (-x, -y, z) for points and axes" if space == "LPS" else "RAS: the image's world, unchanged"
    )
    if kind == "localite-instrument-markers":
        for i, im in enumerate(root.iter("InstrumentMarker")):
            marker = _child(im, "Marker", path)
            name = marker.get("description") or f"marker {im.get('index', i)}"
            M = _matrix(_child(marker, "Matrix4D", path), path, name)
            if marker.get("set") == "false" or _is_identity(M):
                res.skipped.append({"name": name, "reason": "marker not set (identity placeholder or set=\"false\")"})
                continue
            res.poses.append(ImportedPose(name=name, image_from_tool=to_tool(world @ M, "localite")))
    elif kind == "localite-entry-target":
        _read_entry_target(root, world, path, res)
    else:
        _read_triggers(root, world, path, res)
    return res


def _child(el: ET.Element, tag: str, path: Path) -> ET.Element:
    c = el.find(tag)
    if c is None:
        raise FormatError(f"{path.name}: a <{el.tag}> has no <{tag}>; the file is truncated or not Localite's")
    return c


def _num(el: ET.Element, key: str, path: Path, what: str) -> float:
    v = el.get(key)
    if v is None:
        raise FormatError(f"{path.name}: {what}: <{el.tag}> lacks {key}; the file is truncated or not Localite's")
    try:
        return float(v)
    except ValueError:
        raise FormatError(f"{path.name}: {what}: {key}={v!r} is not a number") from None


def _matrix(el: ET.Element, path: Path, what: str) -> np.ndarray:
    M = np.array([_num(el, k, path, what) for k in _KEYS]).reshape(4, 4)
    if not np.all(np.isfinite(M)) or np.abs(M[3] - [0, 0, 0, 1]).max() > 1e-9:
        raise FormatError(f"{path.name}: {what}: Matrix4D is not a pose (non-finite, or last row not 0 0 0 1)")
    return M


def _point(el: ET.Element, path: Path, what: str) -> np.ndarray:
    v = _child(_child(el, "Marker", path), "ColVec3D", path)
    p = np.array([_num(v, f"data{i}", path, what) for i in range(3)])
    if not np.all(np.isfinite(p)):
        raise FormatError(f"{path.name}: {what}: ColVec3D is not three finite numbers; fix that marker or export it again")
    return p


def _read_entry_target(root: ET.Element, world: np.ndarray, path: Path, res: ImportResult) -> None:
    from stimnav.planning.placement.scalp import frames, handle_direction

    entries = {e.get("index"): e for e in root.findall("Entry")}
    for t in root.findall("Target"):
        idx = t.get("index")
        name = _child(t, "Marker", path).get("description") or f"target {idx}"
        if idx not in entries:
            res.skipped.append({"name": name, "reason": "target without an entry point of the same index"})
            continue
        target = (world @ np.append(_point(t, path, name), 1.0))[:3]
        entry = (world @ np.append(_point(entries[idx], path, name), 1.0))[:3]
        if np.linalg.norm(target - entry) < 1e-6:
            res.skipped.append({"name": name, "reason": "entry equals target: no axis"})
            continue
        z = unit(target - entry)  # the coil normal runs entry -> target, into the head
        T = frames(entry, z, handle_direction(-z, 0.0))[0]
        res.poses.append(ImportedPose(name=name, image_from_tool=T, target_mm=target, entry_mm=entry, handle_known=False,
                                      notes="EntryTarget fixes the axis only: handle at stimnav angle 0"))
    for idx in set(entries) - {t.get("index") for t in root.findall("Target")}:
        res.skipped.append({"name": f"entry {idx}", "reason": "entry without a target of the same index"})


def _is_identity(M: np.ndarray) -> bool:
    return bool(np.array_equal(M, np.eye(4)))


def _read_triggers(root: ET.Element, world: np.ndarray, path: Path, res: ImportResult) -> None:
    untracked = 0
    for i, tm in enumerate(root.findall("TriggerMarker")):
        name = tm.get("description") or f"pulse {i + 1}"
        vals = {}
        rv = tm.find("ResponseValues")
        for v in [] if rv is None else rv.findall("Value"):
            vals[v.get("key")] = _num(v, "response", path, name)
        M = _matrix(_child(tm, "Matrix4D", path), path, name)
        pose = None
        if _is_identity(M) or tm.get("set") == "false":
            untracked += 1
        else:
            pose = to_tool(world @ M, "localite")
        rt = tm.get("recordingTime")
        res.samples.append(SampleRecord(
            name=name, image_from_tool=pose,
            time_s=None if rt is None else _num(tm, "recordingTime", path, name) / 1000.0,
            intensity_pct_mso=_finite(vals.get("amplitudeA")), didt_a_per_us=_finite(vals.get("valueA")),
            response_uv=_finite(vals.get("response")),
        ))
    if untracked:
        res.skipped.append({"name": "untracked pulses", "count": untracked,
                            "reason": "the tracker did not see the coil (identity placeholder, set=\"false\")"})


def _finite(v: float | None) -> float | None:
    return None if v is None or not math.isfinite(v) else float(v)


# --- writing -----------------------------------------------------------------------------
def java_double(x: float) -> str:
    """A double as Java's Double.toString writes it (Localite is Java): 0.0, 1.0,
    -2.795771871527302E-4; the digits are the shortest that read back exactly."""
    x = float(x)
    if math.isnan(x):
        return "NaN"
    if x == 0.0:
        return "-0.0" if math.copysign(1.0, x) < 0 else "0.0"
    if 1e-3 <= abs(x) < 1e7:
        s = repr(x)
        return s if "." in s else s + ".0"
    mant, exp = np.format_float_scientific(x, unique=True).split("e")
    if mant.endswith("."):
        mant += "0"
    elif "." not in mant:
        mant += ".0"
    return f"{mant}E{int(exp)}"


def _matrix_el(parent: ET.Element, M: np.ndarray) -> None:
    ET.SubElement(parent, "Matrix4D", {k: java_double(v) for k, v in zip(_KEYS, np.asarray(M, float).ravel())})


def _tostring(root: ET.Element) -> bytes:
    ET.indent(root, space="    ")
    return b'<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="utf-8") + b"\n"


def instrument_markers_xml(poses: list[ImportedPose], color: str = "#ff0000") -> bytes:
    """InstrumentMarkerList (RAS) with one marker per pose (`image_from_tool`, stimnav convention)."""
    root = ET.Element("InstrumentMarkerList", {"coordinateSpace": "RAS"})
    root.append(ET.Comment(COMMENT))
    for i, p in enumerate(poses):
        im = ET.SubElement(root, "InstrumentMarker", {"alwaysVisible": "false", "index": str(i), "selected": "false"})
        mk = ET.SubElement(im, "Marker", {"additionalInformation": p.notes, "color": color, "description": p.name, "set": "true"})
        _matrix_el(mk, from_tool(p.image_from_tool, "localite"))
    return _tostring(root)


def trigger_markers_xml(samples: list[SampleRecord], start_time: str = "00:00:00.000") -> bytes:
    """TriggerMarkerList (RAS), one TriggerMarker per sample; a sample without a pose gets
    Localite's identity placeholder and set="false". `start_time` is Localite's
    HH:MM:SS.mmm of the recording start; `time_s` becomes recordingTime in ms."""
    root = ET.Element("TriggerMarkerList", {"coordinateSpace": "RAS", "isOnlineReading": "false", "startTime": start_time})
    root.append(ET.Comment(COMMENT))
    rp = ET.SubElement(root, "ResponseParameters", {"selectedResponseChannel": "0"})
    for d in RESPONSE_DESCRIPTIONS:
        ET.SubElement(rp, "responseDescription", d)
    for s in samples:
        tracked = s.image_from_tool is not None
        ms = 0 if s.time_s is None else int(round(s.time_s * 1000.0))
        tm = ET.SubElement(root, "TriggerMarker", {
            "color": "#ffafaf", "description": "" if s.name.startswith("pulse ") else s.name, "recordingTime": str(ms),
            "selected": "false", "set": "true" if tracked else "false", "visibility": "true"})
        rv = ET.SubElement(tm, "ResponseValues")
        for key, v in (("valueA", s.didt_a_per_us), ("response", s.response_uv), ("amplitudeA", s.intensity_pct_mso)):
            ET.SubElement(rv, "Value", {"key": key, "response": "NaN" if v is None else java_double(v)})
        _matrix_el(tm, from_tool(s.image_from_tool, "localite") if tracked else np.eye(4))
    return _tostring(root)


def write_instrument_markers(poses: list[ImportedPose], path: str | Path) -> Path:
    path = Path(path)
    write_bytes(path, instrument_markers_xml(poses))
    return path


def write_trigger_markers(samples: list[SampleRecord], path: str | Path, start_time: str = "00:00:00.000") -> Path:
    """Per-pulse samples as a Localite TriggerMarkers file (for #18's stimulation records)."""
    path = Path(path)
    write_bytes(path, trigger_markers_xml(samples, start_time))
    return path


__all__ = ["instrument_markers_xml", "java_double", "read", "trigger_markers_xml", "write_instrument_markers",
           "write_trigger_markers"]
