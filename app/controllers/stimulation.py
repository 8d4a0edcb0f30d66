"""The TMS motor session of the live subject, shared by every browser: one session (its
simulated subject seed, record folder, hotspot, threshold and map) at a time, started anew
for a new seed. Its GUI is app/panels/stimulation.py; the session itself app/tms_motor.py.

With a real stimulator (`stimnav serve --devices lab.toml`, the app's `stimulator_device`)
the session fires it through the same gate; it starts disarmed, only the browser holding
control may arm it or fire, a STOP disarms it, and its status is read every second (off
the pose stream's thread) for every browser to see."""

from __future__ import annotations

import threading
from pathlib import Path

from stimnav.app import tms_motor as tm
from stimnav.robots.io.record import SessionRecord
from stimnav.robots.models.registry import get_robot, robot_for_tool
from stimnav.robots.stimulation.gate import StimulationTolerance

STATUS_PERIOD_S = 1.0


class StimulationController:
    def __init__(self, live) -> None:
        self.live = live  # the subject stimulated (app.live_subject.LiveSubject)
        self._site = None
        self.state: dict | None = None  # seed, site, folder, record, lock, session, hotspot, rmt, map
        app = live.app
        self.device = getattr(app, "stimulator_device", None)
        spec = getattr(app, "devices", None)
        self._tolerance = None if spec is None else StimulationTolerance(min_interval_s=spec.stimulator.min_interval_s)
        self._didt = tm.DIDT_AT_100_A_PER_US if spec is None or spec.stimulator.didt_at_100_a_per_us is None \
            else spec.stimulator.didt_at_100_a_per_us
        self._stop = threading.Event()
        self._poller: threading.Thread | None = None
        self._shown = None

    # --- who may ---------------------------------------------------------------------
    def require_control(self, client_id: int | None) -> None:
        """A real stimulator fires only for the browser holding control (a simulated one for
        anyone: nothing leaves the machine)."""
        if self.device is not None:
            self.live.app.control.require(client_id)

    # --- the session ---------------------------------------------------------------------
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
        st["session"] = tm.MotorSession(self._site, seed, robot=get_robot(robot_for_tool("coil")), record=rec,
                                        device=self.device, tolerance=self._tolerance, didt_at_100_a_per_us=self._didt,
                                        respond=None if getattr(self.live.app, "emg", None) is None
                                        else self.live.app.emg.respond_to)
        self.state = st
        if self.device is not None and self._poller is None:
            self._poller = threading.Thread(target=self._poll, daemon=True, name="stimulator-status")
            self._poller.start()
        return st

    # --- the device --------------------------------------------------------------------
    def arm(self, client_id: int | None, seed: int) -> bool:
        self.live.app.control.require(client_id)
        st = self.session(seed)
        with st["lock"]:
            ok = st["session"].stimulator.arm(st["session"].t)
        self.live.app.refresh("stimulator")
        return ok

    def disarm(self, reason: str = "operator", wait_s: float | None = None) -> threading.Thread | None:
        """Any browser may disarm (like STOP), at once: the session's supervisor stops first,
        so a search holding the line fires no further pulse, then the device is disarmed as
        soon as the line is free (by the thread returned, when the line is busy now; with
        `wait_s`, waited for that long: a close, so the disarm is in the record before it shuts)."""
        st = self.state
        if st is None or self.device is None:
            return None
        sess = st["session"]
        if sess.supervisor is not None:
            sess.supervisor.operator_stop(sess.t, reason)

        def disarm_when_free() -> None:
            with st["lock"]:
                sess.stimulator.disarm(sess.t)
                rec = st["record"]
                try:
                    rec.append("stimulator_disarm_request", sess.t, {"reason": reason})
                except ValueError:
                    # the session's record was closed meanwhile (a new session, or a close that gave
                    # up waiting for the line): the device is disarmed all the same
                    if not rec.closed:
                        raise
            self.live.app.refresh("stimulator")

        if st["lock"].acquire(blocking=False):
            st["lock"].release()
            disarm_when_free()
            return None
        t = threading.Thread(target=disarm_when_free, daemon=True, name="stimulator-disarm")
        t.start()
        if wait_s is not None:
            t.join(wait_s)
        return t

    def reset_fault(self, client_id: int | None, operator: str) -> None:
        self.live.app.control.require(client_id)
        st = self.state
        if st is None:
            return
        with st["lock"]:
            stim = st["session"].stimulator
            stim.reset_fault(operator)
            sup = st["session"].supervisor
            if sup is not None and sup.stopped:
                sup.reset(st["session"].t, operator)
        self.live.app.refresh("stimulator")

    def device_state(self) -> dict:
        """What the panel shows: kind, port, connected, armed, intensity, temperature, fault."""
        if self.device is None:
            return {"kind": "simulated"}
        st = self.state
        stim = None if st is None else st["session"].stimulator
        status = None if stim is None else stim.status
        return {"kind": self.device.kind, "port": self.device.port, "started": stim is not None,
                "fault": None if stim is None else stim.fault,
                "status": None if status is None else status.to_json()}

    def _poll(self) -> None:
        while not self._stop.wait(STATUS_PERIOD_S):
            st = self.state
            if st is None or not st["lock"].acquire(timeout=0.05):
                continue  # a pulse is on the line: its own status read is fresh
            try:
                st["session"].stimulator.refresh_status(st["session"].t)
            finally:
                st["lock"].release()
            shown = self.device_state()
            if shown != self._shown:
                self._shown = shown
                self.live.app.refresh("stimulator")

    def close(self, wait_s: float = 10.0) -> None:
        """Stop polling, disarm the device and close the record, the disarm in it: a search
        holding the line is stopped by the supervisor and lets go within a pulse, so its disarm
        is waited for (up to `wait_s`) instead of finding the record closed."""
        self._stop.set()
        if self.state is not None:
            if self.device is not None:
                self.disarm("the subject was closed", wait_s=wait_s)
            self.state["record"].close(None)
