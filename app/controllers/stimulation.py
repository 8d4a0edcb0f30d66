"""The TMS motor session of the live subject, shared by every browser: one session (its
simulated subject seed, record folder, hotspot, threshold and map) at a time, started anew
for a new seed. Its GUI is app/panels/stimulation.py; the session itself app/tms_motor.py."""

from __future__ import annotations

import threading
from pathlib import Path

from stimnav.app import tms_motor as tm
from stimnav.robots.io.record import SessionRecord
from stimnav.robots.models.registry import get_robot, robot_for_tool


class StimulationController:
    def __init__(self, live) -> None:
        self.live = live  # the subject stimulated (app.live_subject.LiveSubject)
        self._site = None
        self.state: dict | None = None  # seed, site, folder, record, lock, session, hotspot, rmt, map

    def session(self, seed: int) -> dict:
        """The session for this simulated subject seed (a new one, with its own record folder,
        when the seed changed)."""
        st = self.state
        if st is not None and st["seed"] == seed:
            return st
        if st is not None:
            st["record"].close(None)
        if self._site is None:
            self._site = tm.MotorSite(self.live.subject)
        base = Path(self.live.session.folder) / "stimulation"
        base.mkdir(parents=True, exist_ok=True)
        k = 1
        while (base / f"seed{seed}-{k}").exists():
            k += 1
        folder = base / f"seed{seed}-{k}"
        folder.mkdir()
        rec = SessionRecord(folder / "session.jsonl", meta={"command": "serve", "experiment": "tms-motor",
                                                            "subject": self.live.subject.name, "seed": seed})
        st = {"seed": seed, "site": self._site, "folder": folder, "record": rec, "lock": threading.Lock(),
              "hotspot": None, "rmt": None, "map": None}
        # pulses are drawn in batches after each action (a message per pulse would flood the browser)
        st["session"] = tm.MotorSession(self._site, seed, robot=get_robot(robot_for_tool("coil")), record=rec)
        self.state = st
        return st

    def close(self) -> None:
        if self.state is not None:
            self.state["record"].close(None)
