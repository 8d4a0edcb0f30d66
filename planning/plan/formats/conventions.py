"""Coil-axis conventions: stimnav's tool frame against the other navigators' coil frames.

stimnav's tool frame (`planning.placement.coil`, `planning.targets.target`): origin at the coil centre on
its contact face, z along the coil normal INTO the head, x along the handle, y = z cross x.
Every other system stores a 4x4 `image_from_<their coil>`; the two differ by a fixed
rotation about the same origin, `tool_from_vendor` (its columns are the vendor's x, y and z
axes written in stimnav's tool axes), so

    image_from_vendor = image_from_tool @ tool_from_vendor
    image_from_tool   = image_from_vendor @ tool_from_vendor.T

The table (also in the README) and what each row rests on:

| system    | vendor x       | vendor y        | vendor z        | source of the row |
|-----------|----------------|-----------------|-----------------|-------------------|
| stimnav   | handle         | z cross x       | normal, into    | planning/placement/coil.py |
| Localite  | normal, into   | handle          | stimnav y       | reference files: column 0 runs entry->target of the session's EntryTargets and into the head; column 1 of the "PA" marker points posterior, of "hotspot" posterolateral |
| Brainsight| -stimnav y     | against handle  | normal, out     | reference files: m2 (z) points away from a sphere fitted to the file's own scalp landmarks; -m1 posterolateral in the motor-hotspot sessions |
| NaviNIBS  | -stimnav y     | against handle  | normal, out     | NaviNIBS Target.coilToMRITransf docstring: "-y axis is along handle ... -z axis is pointing down into the head; origin is bottom face center of coil" |
| SimNIBS   | -stimnav y     | handle          | normal, into    | SimNIBS POSITION docs: "the coil y axis is a prolongation of the handle"; matsimnibs z points into the head |

("handle" is the direction from the coil centre towards the handle; "normal, into" the
coil normal pointing into the head.)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Convention:
    system: str
    tool_from_vendor: np.ndarray  # 3x3, columns: vendor x, y, z in stimnav tool axes
    axes: tuple[str, str, str]  # vendor x, y, z in words
    source: str


def _cols(x, y, z) -> np.ndarray:
    m = np.array([x, y, z], float).T
    assert abs(np.linalg.det(m) - 1.0) < 1e-12
    return m


_X, _Y, _Z = np.eye(3)

CONVENTIONS: dict[str, Convention] = {
    c.system: c
    for c in (
        Convention("stimnav", np.eye(3), ("handle", "z cross x", "normal into the head"), "planning/placement/coil.py"),
        Convention(
            "localite", _cols(_Z, _X, _Y), ("normal into the head", "handle", "x cross y (= stimnav y)"),
            "reference files: column 0 runs entry->target and into the head; column 1 points posterior on the 'PA' marker",
        ),
        Convention(
            "brainsight", _cols(-_Y, -_X, -_Z), ("y cross z (= -stimnav y)", "away from the handle", "normal out of the head"),
            "reference files: z points away from the head (sphere fitted to the file's landmarks); -y posterolateral at M1",
        ),
        Convention(
            "navinibs", _cols(-_Y, -_X, -_Z), ("y cross z (= -stimnav y)", "away from the handle", "normal out of the head"),
            "NaviNIBS Target.coilToMRITransf: -y along the handle, -z into the head, origin bottom face centre",
        ),
        Convention(
            "simnibs", _cols(-_Y, _X, _Z), ("y cross z (= -stimnav y)", "handle", "normal into the head"),
            "SimNIBS POSITION docs: y is a prolongation of the handle; z into the head",
        ),
    )
}

RAS_FROM_LPS = np.diag([-1.0, -1.0, 1.0, 1.0])  # its own inverse


def _h(r3: np.ndarray) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = r3
    return m


def to_tool(image_from_vendor: np.ndarray, system: str) -> np.ndarray:
    """(..., 4, 4) vendor coil poses -> stimnav `image_from_tool` (same origin)."""
    return np.asarray(image_from_vendor, float) @ _h(CONVENTIONS[system].tool_from_vendor.T)


def from_tool(image_from_tool: np.ndarray, system: str) -> np.ndarray:
    """(..., 4, 4) stimnav `image_from_tool` -> the vendor's coil pose."""
    return np.asarray(image_from_tool, float) @ _h(CONVENTIONS[system].tool_from_vendor)


def table_markdown() -> str:
    rows = ["| system | vendor x | vendor y | vendor z | source |", "|---|---|---|---|---|"]
    for c in CONVENTIONS.values():
        rows.append(f"| {c.system} | {c.axes[0]} | {c.axes[1]} | {c.axes[2]} | {c.source} |")
    return "\n".join(rows)


__all__ = ["CONVENTIONS", "Convention", "RAS_FROM_LPS", "from_tool", "table_markdown", "to_tool"]
