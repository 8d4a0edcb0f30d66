"""Real inputs over Lab Streaming Layer (pylsl): EMG and trigger markers.

- `LslEmg`: an EMG stream (type "EMG" by default; one channel read, in uV unless
  `scale_to_uv` says otherwise) and a marker stream (type "Markers": one string per
  stimulator trigger). Timestamps are in the LSL clock of this machine (each inlet's
  `time_correction` is added, so streams from other machines line up).
- The response to a trigger at t: the peak-to-peak EMG in [t + 15 ms, t + 60 ms] (hand-muscle
  MEP latency ~ 20-25 ms; Rossini et al. 2015), the MEP criterion 50 uV.
- `pump(stimulator)`: every new marker becomes an external trigger of the stimulator
  (`Stimulator.on_trigger`), so the gate decides and the sample is recorded; pass
  `respond=emg.respond_to` to the stimulator so the sample carries the measured EMG.
"""

from __future__ import annotations

import time

import numpy as np

from stimnav.robots.stimulation.stimulator import MEP_CRITERION_UV, Pulse

WINDOW_S = (0.015, 0.060)


class LslEmg:
    def __init__(self, emg_type: str = "EMG", marker_type: str = "Markers", *, emg_name: str | None = None,
                 marker_name: str | None = None, channel: int = 0, scale_to_uv: float = 1.0,
                 timeout_s: float = 5.0) -> None:
        import pylsl

        self.pylsl = pylsl
        self.emg = self._inlet(("name", emg_name) if emg_name else ("type", emg_type), timeout_s)
        self.markers = self._inlet(("name", marker_name) if marker_name else ("type", marker_type), timeout_s,
                                   required=False)
        self.channel = channel
        self.scale = float(scale_to_uv)
        self._t = np.empty(0)
        self._x = np.empty(0)
        self._pending: list[tuple[float, str]] = []

    def _inlet(self, prop, timeout_s: float, required: bool = True):
        found = self.pylsl.resolve_byprop(prop[0], prop[1], 1, timeout_s)
        if not found:
            if required:
                raise ValueError(f"no LSL stream with {prop[0]} {prop[1]!r} found in {timeout_s:g} s: start the "
                                 "EMG amplifier's LSL app (or name the stream)")
            return None
        inlet = self.pylsl.StreamInlet(found[0], max_buflen=60)
        inlet.open_stream(timeout_s)
        return inlet

    def poll(self) -> list[tuple[float, str]]:
        """Read what has arrived; returns the new markers (time, value)."""
        data, ts = self.emg.pull_chunk(timeout=0.0)
        if ts:
            corr = self.emg.time_correction()
            x = np.asarray(data, float)[:, self.channel] * self.scale
            self._t = np.r_[self._t, np.asarray(ts) + corr]
            self._x = np.r_[self._x, x]
            keep = self._t > self._t[-1] - 30.0
            self._t, self._x = self._t[keep], self._x[keep]
        new = []
        if self.markers is not None:
            mk, mts = self.markers.pull_chunk(timeout=0.0)
            if mts:
                corr = self.markers.time_correction()
                new = [(float(t) + corr, str(m[0])) for m, t in zip(mk, mts)]
        return new

    def response_at(self, t: float) -> dict | None:
        """Peak-to-peak EMG after a trigger at t (LSL clock), or None until the window has arrived."""
        if not len(self._t) or self._t[-1] < t + WINDOW_S[1]:
            return None
        sel = (self._t >= t + WINDOW_S[0]) & (self._t <= t + WINDOW_S[1])
        if not sel.any():
            return {"amplitude_uv": None, "mep": None, "source": "lsl", "note": "no EMG samples in the window"}
        a = float(self._x[sel].max() - self._x[sel].min())
        return {"amplitude_uv": a, "mep": a >= MEP_CRITERION_UV, "source": "lsl"}

    def wait_response(self, t: float, timeout_s: float = 2.0) -> dict:
        end = time.monotonic() + timeout_s
        while True:
            self._pending += self.poll()
            r = self.response_at(t)
            if r is not None:
                return r
            if time.monotonic() > end:
                return {"amplitude_uv": None, "mep": None, "source": "lsl", "note": "EMG window did not arrive"}
            time.sleep(0.005)

    def respond_to(self, pulse: Pulse) -> dict:
        return self.wait_response(pulse.t)

    def pump(self, stimulator, timeout_s: float = 0.0) -> list:
        """Turn every marker received so far (waiting up to timeout_s for one) into a trigger."""
        end = time.monotonic() + timeout_s
        out = []
        while True:
            self._pending += self.poll()
            while self._pending:
                t, _ = self._pending.pop(0)
                out.append(stimulator.on_trigger(t))
            if out or time.monotonic() >= end:
                return out
            time.sleep(0.005)
