"""The bilateral loop live, in real time, for an operator driving the hand-controller by hand
(the browser's handle): a background thread steps both sides at the control rate on the
wall clock through a `SimLink` whose delay, jitter and loss can change while it runs.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from dataclasses import dataclass, replace

import numpy as np

from stimnav.robots.teleop.link import LinkImpairment, SimLink
from stimnav.robots.teleop.loop import MasterSide, SlaveSide, TeleopConfig, master_from_wrist, wrist_from_master


def wrist_at_entry(entry_mm, inward) -> "object":
    """A najafi2009 wrist whose remote centre sits on the scalp entry point (head frame, mm)
    with its probe axis at home along the scalp's inward normal there: the placement the
    tele-operation assumes (contact begins at palpation 0; tilting pivots on the skin)."""
    from stimnav.robots.models.base import pose_from_point_axis
    from stimnav.robots.models.najafi2009 import Najafi2009

    R = pose_from_point_axis(np.asarray(entry_mm, float), np.asarray(inward, float))[:3, :3]
    return Najafi2009(Najafi2009.carriage_placement(entry_mm, R))


@dataclass(frozen=True)
class LiveState:
    t: float
    intent: np.ndarray  # the operator's hand (4 DOF, master units: rad, slide mm)
    master: np.ndarray  # the hand-controller
    wrist: np.ndarray  # the wrist's joints (master units)
    wrist_q: np.ndarray  # the wrist's joints (the robot's own units: palpation -16..16 mm)
    force_n: float  # true contact force on the scalp
    force_measured_n: float  # load cell after the 1 Hz filter
    force_display_n: float  # what the operator feels
    holding: bool
    stopped: bool
    stop_reason: str | None


class LiveTeleop:
    def __init__(self, wrist, config: TeleopConfig | None = None, q0: np.ndarray | None = None,
                 history_s: float = 10.0) -> None:
        self.wrist = wrist
        self.cfg = config or TeleopConfig()
        self._lock = threading.Lock()
        self.master = MasterSide(wrist, self.cfg)
        q0 = self.master.device.clamp(np.array([0.0, 0.0, 0.0, self.master.contact_slide_mm - 5.0]) if q0 is None else q0)
        self.master.q = q0.copy()
        self.slave = SlaveSide(wrist, self.cfg, q0=wrist_from_master(q0, wrist))
        self.link = SimLink(*self.cfg.impairments())
        self._intent = q0.copy()
        self._t = 0.0
        self._k = 0
        self._fb = None
        self.history: deque[tuple[float, float, float]] = deque(maxlen=int(history_s * 50))
        self._thread: threading.Thread | None = None
        self._running = False

    # --- operator inputs -------------------------------------------------------------------
    def set_intent(self, q) -> np.ndarray:
        q = self.master.device.clamp(q)
        with self._lock:
            self._intent = q
        return q

    def set_link(self, delay_ms: float, jitter_ms: float = 0.0, loss: float = 0.0) -> None:
        """New network conditions (validated; datagrams in flight keep their schedule)."""
        up, down = LinkImpairment.from_round_trip(delay_ms, jitter_ms, loss, self.cfg.seed)
        with self._lock:
            self.link.set_impairment(up, down)
            self.cfg = replace(self.cfg, delay_ms=delay_ms, jitter_ms=jitter_ms, loss=loss)

    def set_force_scale(self, n: float) -> None:
        cfg = replace(self.cfg, force_scale=float(n))  # validates
        with self._lock:
            self.cfg = cfg
            self.master.cfg = cfg

    def set_reflection(self, mode: str) -> None:
        cfg = replace(self.cfg, reflection=mode)  # validates
        with self._lock:
            self.cfg = cfg
            self.master.cfg = cfg

    def reset_stop(self, operator: str) -> None:
        with self._lock:
            self.slave.supervisor.reset(self._t, operator)

    # --- stepping -----------------------------------------------------------------------------
    def step(self, n: int = 1) -> None:
        """Advance n control periods (also usable without the thread, e.g. in tests)."""
        with self._lock:
            for _ in range(n):
                t = self._k * self.cfg.dt
                cmd = self.master.step(t, self._intent, self.link.receive(0, t))
                self.link.send(0, cmd, t)
                fb = self.slave.step(t, self.link.receive(1, t))
                self.link.send(1, fb, t)
                self._fb = fb
                self._t = t
                if self._k % 20 == 0:
                    self.history.append((t, self.slave.force_n, self.master.force_display_n))
                self._k += 1

    def start(self) -> None:
        if self._running:
            return
        self._running = True
        self._thread = threading.Thread(target=self._run, name="teleop-loop", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        t0 = time.monotonic() - self._k * self.cfg.dt
        while self._running:
            due = int((time.monotonic() - t0) / self.cfg.dt)
            behind = due - self._k
            if behind > 200:  # the machine stalled: do not replay the stall at full speed
                t0 += (behind - 200) * self.cfg.dt
                behind = 200
            if behind > 0:
                self.step(behind)
            time.sleep(0.004)

    def stop(self) -> None:
        self._running = False
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None

    def state(self) -> LiveState:
        with self._lock:
            sup = self.slave.supervisor
            fb = self._fb
            return LiveState(
                self._t, self._intent.copy(), self.master.q.copy(), master_from_wrist(self.slave.servo.q, self.wrist),
                self.slave.servo.q.copy(), float(self.slave.force_n), float(fb.values[0]) if fb else 0.0,
                float(self.master.force_display_n), bool(self.slave.holding), bool(sup.stopped),
                sup.stop_reason.value if sup.stop_reason else None)
