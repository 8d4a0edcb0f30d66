"""Navigating a hand-held tool in the app: the operator drags the tool (a transform handle in
the 3D view), the simulated tracker measures it with noise, and the aiming view shows the
errors of the *measured* pose against the plan, as a navigator must (it never sees the
truth). One controller per app, shared by every browser; the per-browser GUI is
`app.panels.aiming.AimingPanel`.

Frames: the handle's pose is the true `image_from_tool` of the hand-held tool. The tracker
sees `tracker_from_tool = tracker_from_image(t) @ image_from_tool` and the head marker
`tracker_from_head(t)` (both from `app.room`, the simulated room); the live pose is
`image_from_head @ inv(M_head) @ M_tool`, with the registration's `image_from_head` once the
head is registered, else the room's truth (said so in the view, "unregistered").
"""

from __future__ import annotations

import math
import threading
import time
import traceback
from collections import deque
from dataclasses import dataclass, field

import numpy as np
from viser import transforms as vtf

from stimnav.app.aiming_draw import bullseye, reslice_along_axis
from stimnav.app.scene import set_pose, wxyz_of
from stimnav.planning.placement.aiming import AimingErrors, AimingTolerance, aiming_errors
from stimnav.registration.frames import exp_so3, invert, make_pose
from stimnav.robots.sim.tracker_sim import SimulatedTracker, TrackerConfig
from stimnav.robots.control.tracking import HEAD, TOOL, device_name

TICK_S = 1.0 / 10.0  # errors, readouts and the bullseye (the 3-D tool pose streams at 60 Hz)
RESLICE_EVERY = 3  # ticks per MRI reslice (~3 Hz)
IDLE_AFTER_S = 5.0  # the view updates at full rate this long after the tool last moved
IDLE_EVERY = 10  # ticks per update while idle (1 Hz)


@dataclass
class Frame:
    """One tracker frame as the aiming view used it."""

    seq: int
    t: float
    head_pose: np.ndarray | None  # tracker_from_head as measured
    tool_pose: np.ndarray | None  # tracker_from_tool as measured
    image_from_head: np.ndarray
    live: np.ndarray | None  # image_from_tool from the measurement
    errors: AimingErrors | None


@dataclass
class Trial:
    started_s: float
    start_pose: np.ndarray | None
    time_to_tolerance_s: float | None = None
    finished_s: float | None = None
    final: dict = field(default_factory=dict)

    def summary(self) -> dict:
        return {"time_to_tolerance_s": self.time_to_tolerance_s,
                "duration_s": None if self.finished_s is None else self.finished_s - self.started_s, **self.final}


class AimingController:
    """The hand-held tool of one app: its handle, the tracker that sees it, the live errors."""

    def __init__(self, app, seed: int = 0) -> None:
        self.app = app
        self.lock = threading.RLock()
        # The camera is assumed to see the tool's marker: an operator keeps the line of sight.
        self.tracker = SimulatedTracker(TrackerConfig(occlusion={}), seed=seed)
        self.rng = np.random.default_rng(seed + 1)
        self.tolerance = AimingTolerance(twist_deg=None if app.tool == "transducer" else 5.0)
        self.t0 = time.monotonic()
        self.seq = 0
        self.frames: deque[Frame] = deque(maxlen=300)
        self.frame: Frame | None = None
        self.hand_pose: np.ndarray | None = None
        self.trial: Trial | None = None
        self.trials: list[Trial] = []
        self.panels: list = []
        self.images: dict[str, np.ndarray] = {}
        self._override: tuple[np.ndarray, np.ndarray] | None = None
        self.client = None  # robots.io.igtl.TrackerClient when a real tracker (PLUS) drives the view
        self.max_age_s = 0.2
        self._ticks = 0
        self._last_move = -1e9
        self.reslice_version = 0
        self.handle = None
        self._axes = {}
        self.app.live.every(TICK_S, self.tick)
        self.app.server.on_client_disconnect(self._drop_client)
        if self.app.pose_source is None:  # the hand-held tool is the live tool unless a script drives it
            self.app.pose_source = self.live_pose

    def now(self) -> float:
        return time.monotonic() - self.t0

    def _drop_client(self, client) -> None:
        with self.lock:
            self.panels = [p for p in self.panels if p.ui.client.client_id != client.client_id]

    # --- the plan -------------------------------------------------------------------------
    def set_plan(self, image_from_tool, target_mm) -> None:
        """Aim at this pose instead of the selected target's plan pose (scripts, replays)."""
        with self.lock:
            self._override = None if image_from_tool is None else (np.asarray(image_from_tool, float), np.asarray(target_mm, float))

    def planned(self) -> tuple[np.ndarray, np.ndarray] | None:
        """(planned image_from_tool, target mm) of the selected target, or None."""
        if self._override is not None:
            return self._override
        sel = self.app.session.state.selected
        plan_ctl = getattr(self.app, "plan", None)
        pose = plan_ctl.pose_for(sel) if (sel and plan_ctl is not None) else None
        if pose is None:
            return None
        return np.asarray(pose.image_from_tool, float), np.asarray(pose.target_mm, float)

    # --- the hand ---------------------------------------------------------------------------
    def ensure_handle(self) -> None:
        """The transform handle the operator drags, at the tool's true pose."""
        with self.lock:
            if self.handle is not None:
                return
            p = self.planned()
            if self.hand_pose is None:
                self.hand_pose = self._start_pose(p[0]) if p is not None else self._default_pose()

            self.handle = self.app.server.scene.add_transform_controls(
                "/aiming/hand", scale=45.0, line_width=3.0, depth_test=False,
                wxyz=wxyz_of(self.hand_pose), position=self.hand_pose[:3, 3],
            )
            self.handle.on_update(self._on_drag)

    def _default_pose(self) -> np.ndarray:
        """Above the scalp's top, pointing down: where a tool waits before a plan exists."""
        skin = self.app.meshes["skin"]
        top = skin.vertices[np.argmax(skin.vertices[:, 2])]
        T = np.eye(4)
        T[:3, :3] = np.diag([1.0, -1.0, -1.0])
        T[:3, 3] = top + np.array([0.0, 0.0, 30.0])
        return T

    def _start_pose(self, planned: np.ndarray) -> np.ndarray:
        """A rough first placement: 15-25 mm off along the scalp, 8-15 deg tilted, 10 mm back."""

        a, b = self.rng.uniform(0, 2 * math.pi, 2)
        r = self.rng.uniform(15.0, 25.0)
        tilt = math.radians(self.rng.uniform(8.0, 15.0))
        D = make_pose(exp_so3(tilt * np.array([math.cos(b), math.sin(b), 0.0])), np.array([r * math.cos(a), r * math.sin(a), -10.0]))
        return planned @ D

    async def _on_drag(self, event) -> None:
        # async (no awaits): viser runs it on its event loop, so drag updates apply in order

        handle = event.target
        holder = self.app.control.holder
        if holder is not None and event.client_id != holder:  # the shared hand is the holder's while someone holds control
            with self.lock:
                handle.position, handle.wxyz = self.hand_pose[:3, 3], wxyz_of(self.hand_pose)
            if event.client is not None:
                event.client.add_notification("Cannot do that", f"this browser does not hold control of the robot and the session "
                                              f"(browser {holder} does), so it cannot move the hand-held tool", color="red",
                                              auto_close_seconds=8.0)
            return
        T = np.eye(4)
        T[:3, :3] = vtf.SO3(np.asarray(handle.wxyz, float)).as_matrix()
        T[:3, 3] = np.asarray(handle.position, float)
        self.move_hand(T, from_user=True)

    def move_hand(self, image_from_tool, from_user: bool = False) -> None:
        """The operator's hand is at this pose (what a drag of the handle does)."""
        T = np.asarray(image_from_tool, float)
        if T.shape != (4, 4) or not np.isfinite(T).all():
            raise ValueError("the hand pose must be a finite 4x4 matrix")
        with self.lock:
            self.hand_pose = T.copy()
            self._last_move = time.monotonic()
            if not from_user and self.handle is not None:
                set_pose(self.handle, T)

    # --- a real tracker over OpenIGTLink -------------------------------------------------------
    def use_tracker_client(self, client, max_age_s: float = 0.2) -> None:
        """Measure the tool and head markers from an OpenIGTLink source (PLUS Server's
        `ToolToTracker` and `HeadMarkerToTracker`, i.e. tracker_from_tool with the tool's
        calibration applied by the server) instead of the simulated hand; None: back to the
        simulation. Poses older than `max_age_s` count as not seen."""
        if not (max_age_s > 0):
            raise ValueError(f"max_age_s must be positive (got {max_age_s})")
        with self.lock:
            old, self.client, self.max_age_s = self.client, client, float(max_age_s)
            if self.handle is not None:
                self.handle.visible = client is None  # nothing to drag when a real tool is tracked
        if old is not None and old is not client:
            old.close()

    def _measure_client(self, t: float):
        out = {}
        for name in (HEAD, TOOL):
            dev = device_name(name)
            m = self.client.latest(dev)
            if m is not None and m.valid and not self.client.is_stale(dev, self.max_age_s):
                out[name] = m
        return out

    # --- measuring ------------------------------------------------------------------------
    def image_from_head(self) -> tuple[np.ndarray, bool]:
        """(image_from_head, registered?): the registration's, else the simulator's truth."""
        reg = getattr(self.app, "registration", None)
        m = reg.image_from_head() if reg is not None else None
        if m is not None:
            return m, True
        return np.asarray(self.app.room.image_from_head_true, float), False

    def measure(self, t: float | None = None) -> Frame:
        t = self.now() if t is None else t
        with self.lock:
            hand = None if self.hand_pose is None else self.hand_pose.copy()
            plan = self.planned()
        if self.client is not None:
            meas = self._measure_client(t)
        else:
            room = self.app.room
            truth = {HEAD: room.tracker_from_head(t)}
            if hand is not None:
                truth[TOOL] = room.tracker_from_image(t) @ hand
            with self.lock:  # one camera: frames from the loop and from a button never interleave
                meas = {m.name: m for m in self.tracker.measure(t, truth)}
        i_from_h, _ = self.image_from_head()
        live = None
        mh, mt = meas.get(HEAD), meas.get(TOOL)
        if mh is not None and mh.valid and mt is not None and mt.valid:
            live = i_from_h @ invert(mh.pose) @ mt.pose
        errors = None
        if live is not None and plan is not None:
            errors = aiming_errors(plan[0], live, plan[1], self.tolerance)
        with self.lock:
            self.seq += 1
            f = Frame(self.seq, t, None if mh is None else mh.pose, None if mt is None else mt.pose, i_from_h, live, errors)
            self.frames.append(f)
            self.frame = f
            tr = self.trial
            if tr is not None and tr.time_to_tolerance_s is None and errors is not None and errors.on_target:
                tr.time_to_tolerance_s = t - tr.started_s
        return f

    def frame_by_seq(self, seq: int) -> Frame | None:
        with self.lock:
            for f in reversed(self.frames):
                if f.seq == seq:
                    return f
        return None

    def live_pose(self, t: float) -> np.ndarray | None:
        f = self.frame
        return None if f is None else f.live

    # --- the loop -------------------------------------------------------------------------
    def tick(self, t: float | None = None) -> None:
        with self.lock:
            panels = list(self.panels)
        if not panels:
            return
        self._ticks += 1
        # Idle (nobody moving the tool, no trial, no real tracker): refresh at 1 Hz so the view
        # stays current without taking the live loop's time from the robot and pose streams.
        busy = self.trial is not None or self.client is not None or time.monotonic() - self._last_move < IDLE_AFTER_S
        if not busy and self._ticks % IDLE_EVERY != 1:
            return
        self.ensure_handle()
        f = self.measure()
        self._draw(f, reslice=(self._ticks % RESLICE_EVERY == 1) or "reslice_x" not in self.images)
        for p in panels:
            try:
                p.show(f, self.images)
            except Exception:  # a browser going away mid-update must not stop the loop

                traceback.print_exc()

    def _draw(self, f: Frame, reslice: bool) -> None:
        plan = self.planned()
        if plan is None:
            self.images["bullseye"] = bullseye(np.eye(4), None, None, self.tolerance)
        else:
            self.images["bullseye"] = bullseye(plan[0], f.live, f.errors, self.tolerance, plan[1])
        self._draw_axes(plan, f.live)
        if reslice and f.live is not None:
            vol = self.app.subject.volume
            win = self.app.slices.window
            for k, ax in (("reslice_x", 0), ("reslice_y", 1)):
                self.images[k] = reslice_along_axis(vol, f.live, win, ax, spacing_mm=0.5, target_mm=None if plan is None else plan[1],
                                                    planned=None if plan is None else plan[0])
            self.reslice_version += 1

    def _draw_axes(self, plan, live) -> None:
        """The planned (green) and live (orange) tool axes in 3D: the lines of stimulation."""
        scene = self.app.server.scene
        for key, T, col in (("planned", None if plan is None else plan[0], (40, 200, 90)), ("live", live, (255, 140, 0))):
            if T is None:
                if key in self._axes:
                    self._axes[key].visible = False
                continue
            seg = np.array([[T[:3, 3] - 60.0 * T[:3, 2], T[:3, 3] + 80.0 * T[:3, 2]]], np.float32)
            h = self._axes.get(key)
            if h is None:
                self._axes[key] = scene.add_line_segments(f"/aiming/{key}_axis", seg, col, thickness=1.0)
            else:
                h.points = seg
                h.visible = True

    # --- trials: time to tolerance and final errors ----------------------------------------
    def start_trial(self) -> Trial:
        plan = self.planned()
        if plan is None:
            raise ValueError("no planned pose: select a target and plan tool poses first")
        self.ensure_handle()
        if self.client is None:  # simulation: the tool starts roughly placed
            start = self._start_pose(plan[0])
            self.move_hand(start)
        else:  # a real tool is wherever the operator holds it
            f = self.frame
            start = None if f is None else f.live
        with self.lock:
            self.trial = Trial(started_s=self.now(), start_pose=start)
        self.app.session.record("aiming_trial_started", start_image_from_tool=start, image_from_tool=plan[0])
        return self.trial

    def finish_trial(self) -> Trial:
        with self.lock:
            tr = self.trial
            if tr is None:
                raise ValueError("no trial running: press 'Start trial' first")
        f = self.measure()
        plan = self.planned()
        if plan is None or f.errors is None:
            raise ValueError("the tool is not measured against a plan now; cannot finish the trial")
        tr.finished_s = f.t
        tr.final = {
            "measured": _rounded(f.errors),
            # simulation only: the hand's real pose, never shown while aiming
            "true": None if self.client is not None else _rounded(aiming_errors(plan[0], self.hand_pose, plan[1], self.tolerance)),
        }
        with self.lock:
            self.trial = None
            self.trials.append(tr)
        self.app.session.record("aiming_trial", **tr.summary())
        return tr


def _rounded(e: AimingErrors) -> dict:
    d = {k: v for k, v in e.as_dict().items() if k != "within"}
    return {k: (round(v, 3) if isinstance(v, float) else v) for k, v in d.items()}
