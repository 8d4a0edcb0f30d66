"""What the readers return and the writers take: poses and per-pulse samples in stimnav's
convention (image RAS mm, `image_from_tool` as in `planning.plan.formats.conventions`)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


class FormatError(ValueError):
    """A navigator file cannot be read or written; the message names the problem and the fix."""


@dataclass
class ImportedPose:
    """A planned coil pose (a target) read from another navigator's file."""

    name: str
    image_from_tool: np.ndarray  # 4x4; the file's numbers mapped exactly (not re-orthonormalised)
    target_mm: np.ndarray | None = None  # the brain target, when the file has one
    entry_mm: np.ndarray | None = None
    handle_known: bool = True  # False: the file fixes the axis only (EntryTarget, NaviNIBS target/entry)
    notes: str = ""


@dataclass
class SampleRecord:
    """One stimulation pulse (or one recorded coil sample), the unit TriggerMarkers and
    Brainsight samples share; #18 exports a session's pulses through these.

    - `image_from_tool`: 4x4 coil pose in image RAS mm, stimnav convention; None when the
      tracker did not see the coil (Localite then writes its identity placeholder).
    - `time_s`: seconds from the start of the recording (Localite `recordingTime` / 1000;
      Brainsight: from the first sample's date and time).
    - `intensity_pct_mso`: stimulator output, % of maximum (Localite `amplitudeA`,
      Brainsight `Stim. Power` / `Stim. Power A`).
    - `didt_a_per_us`: the stimulator's reported dI/dt, A/us (Localite `valueA`).
    - `response_uv`: the response (e.g. MEP peak-to-peak), microvolts (Localite `response`).
    - `target`: name of the target the pulse was aimed at, if any.
    - `timestamp`: wall-clock date-time ISO 8601 when the file gives one.
    """

    name: str
    image_from_tool: np.ndarray | None
    time_s: float | None = None
    intensity_pct_mso: float | None = None
    didt_a_per_us: float | None = None
    response_uv: float | None = None
    target: str | None = None
    timestamp: str | None = None


@dataclass
class ImportResult:
    kind: str  # e.g. localite-instrument-markers, brainsight, navinibs, slicer-markups
    coordinate_system: str  # as the file names it
    poses: list[ImportedPose] = field(default_factory=list)
    samples: list[SampleRecord] = field(default_factory=list)
    skipped: list[dict] = field(default_factory=list)  # {"name", "reason"}
    notes: list[str] = field(default_factory=list)  # how coordinates were mapped, assumptions

    def tracked_samples(self) -> list[SampleRecord]:
        return [s for s in self.samples if s.image_from_tool is not None]


def unit(v) -> np.ndarray:
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


__all__ = ["FormatError", "ImportResult", "ImportedPose", "SampleRecord", "unit"]
