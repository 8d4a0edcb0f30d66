"""The stimulator: fires on command, on a protocol (single pulses, trains at F Hz, the times
of a coil path) or on an external trigger; every pulse passes the gate (`gate.PulseGate`)
and leaves a sample in the session record (the append-only `robots.io.record` writer, the
one robot runs use), or a refusal with its reason.

Simulated by default: the device here is the timing and intensity logic of a stimulator
(%MSO -> dI/dt through the coil's dI/dt at 100 %); the response comes from `respond`
(the MEP model or an EMG input). A real stimulator would replace `_discharge`.

Wiring (all callables, so this module knows no plan or head):
- `tool_pose()`: the live image_from_tool (4x4) or None when untracked;
- `describe(tool, target)`: extra errors to the target for the sample (the app passes
  planning.placement.aiming's scalp offset / depth / tilt / twist / target-to-axis);
- `respond(pulse)`: the response dict ({"amplitude_uv", "mep", ...}) to a fired pulse;
- `robot_state()`: what the robot was doing (supervisor state, joints ...).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Iterable

import numpy as np

from stimnav.robots.stimulation.gate import GateDecision, PulseGate

MEP_CRITERION_UV = 50.0  # Rossini et al. 2015: a response of at least 50 uV peak-to-peak at rest


@dataclass(frozen=True)
class Protocol:
    """Pulse times (s, from the protocol's start)."""

    times_s: tuple[float, ...]
    name: str = "custom"

    @staticmethod
    def single() -> "Protocol":
        return Protocol((0.0,), "single")

    @staticmethod
    def train(pulses: int, frequency_hz: float) -> "Protocol":
        if pulses < 1 or not (math.isfinite(frequency_hz) and frequency_hz > 0):
            raise ValueError(f"a train needs at least 1 pulse and a positive frequency (got {pulses}, {frequency_hz} Hz)")
        return Protocol(tuple(i / frequency_hz for i in range(pulses)), f"train {pulses} @ {frequency_hz:g} Hz")

    @staticmethod
    def at_times(times_s: Iterable[float], name: str = "path") -> "Protocol":
        """E.g. the sample times of a planning.placement.paths.Path (`path.time_s`)."""
        t = tuple(float(x) for x in times_s)
        if not t or any(not math.isfinite(x) for x in t) or any(b < a for a, b in zip(t, t[1:])):
            raise ValueError("pulse times must be finite and non-decreasing")
        return Protocol(t, name)


@dataclass
class Pulse:
    """What the response model sees of a fired pulse."""

    seq: int
    t: float
    intensity_pct_mso: float
    didt_a_per_us: float
    image_from_tool: np.ndarray
    target: str | None


@dataclass
class Sample:
    """One pulse (fired) or one refusal, as written to the record."""

    seq: int
    t: float
    fired: bool
    reason: str
    intensity_pct_mso: float
    didt_a_per_us: float
    target: str | None
    image_from_tool: np.ndarray | None
    position_error_mm: float | None
    angle_error_deg: float | None
    errors: dict = field(default_factory=dict)
    robot: dict = field(default_factory=dict)
    response: dict = field(default_factory=dict)
    source: str = "command"  # command | protocol | external-trigger

    @property
    def amplitude_uv(self) -> float | None:
        return self.response.get("amplitude_uv")


class Stimulator:
    def __init__(self, gate: PulseGate, tool_pose: Callable[[], np.ndarray | None], *,
                 respond: Callable[[Pulse], dict] | None = None,
                 describe: Callable[[np.ndarray, np.ndarray], dict] | None = None,
                 robot_state: Callable[[], dict] | None = None,
                 record=None, on_sample: Callable[[Sample], None] | None = None,
                 didt_at_100_a_per_us: float = 100.0, name: str = "simulated") -> None:
        if not (math.isfinite(didt_at_100_a_per_us) and didt_at_100_a_per_us > 0):
            raise ValueError("the stimulator's dI/dt at 100 % MSO must be a positive number of A/us")
        self.gate = gate
        self.tool_pose = tool_pose
        self.respond = respond
        self.describe = describe
        self.robot_state = robot_state
        self.record = record
        self.on_sample = on_sample
        self.didt_at_100 = float(didt_at_100_a_per_us)
        self.name = name
        self.intensity_pct_mso = 0.0
        self.target_pose: np.ndarray | None = None
        self.target_name: str | None = None
        self.samples: list[Sample] = []
        self._seq = 0

    # --- settings ---------------------------------------------------------------------
    def set_intensity(self, pct_mso: float) -> None:
        if not (math.isfinite(pct_mso) and 0.0 <= pct_mso <= 100.0):
            raise ValueError(f"intensity {pct_mso} % MSO is out of range: give 0-100")
        self.intensity_pct_mso = float(pct_mso)

    def set_target(self, image_from_tool: np.ndarray | None, name: str | None = None) -> None:
        self.target_pose = None if image_from_tool is None else np.array(image_from_tool, float)
        self.target_name = name

    def didt(self, pct_mso: float | None = None) -> float:
        return self.didt_at_100 * (self.intensity_pct_mso if pct_mso is None else pct_mso) / 100.0

    @property
    def fired(self) -> list[Sample]:
        return [s for s in self.samples if s.fired]

    # --- firing -----------------------------------------------------------------------
    def fire(self, t: float, source: str = "command") -> Sample:
        """Ask for one pulse now: fired if the gate allows, else refused with the reason."""
        tool = self.tool_pose()
        tool = None if tool is None else np.array(tool, float)
        dec: GateDecision = self.gate.decide(tool, self.target_pose)
        s = Sample(self._seq, float(t), dec.allowed, dec.reason, self.intensity_pct_mso, self.didt(),
                   self.target_name, tool, dec.position_mm, dec.angle_deg, source=source)
        self._seq += 1
        if tool is not None and self.target_pose is not None and self.describe is not None:
            s.errors = self.describe(tool, self.target_pose)
        if self.robot_state is not None:
            s.robot = self.robot_state()
        if dec.allowed:
            self._discharge(s)
            if self.respond is not None:
                s.response = self.respond(Pulse(s.seq, s.t, s.intensity_pct_mso, s.didt_a_per_us, tool, s.target))
        self.samples.append(s)
        if self.record is not None:
            self.record.append("pulse" if s.fired else "pulse_refused", s.t, s)
        if self.on_sample is not None:
            self.on_sample(s)
        return s

    def _discharge(self, s: Sample) -> None:
        """The simulated device has nothing to drive; a hardware driver triggers here."""

    def run(self, protocol: Protocol, t0: float = 0.0,
            before_pulse: Callable[[int, float], None] | None = None) -> list[Sample]:
        """Every pulse of the protocol at t0 + its time; `before_pulse(i, t)` lets the caller
        move the world (the robot, the head) up to the pulse time."""
        out = []
        for i, dt in enumerate(protocol.times_s):
            t = t0 + dt
            if before_pulse is not None:
                before_pulse(i, t)
            out.append(self.fire(t, source="protocol"))
        return out

    def on_trigger(self, t: float) -> Sample:
        """An external trigger (e.g. a marker over LSL, `robots.stimulation.lsl`)."""
        return self.fire(t, source="external-trigger")
