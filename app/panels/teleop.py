"""Tele-operation panel: a hand-controller handle beside the head drives the najafi2009 RCM
wrist on the scalp one-to-one, with the probe's contact force reflected back (Najafi 2009,
Ch. 4), shown as a gauge and a plot.

Two parts, like the rest of the app. `TeleopStation` (app/controllers/teleop.py) is shared by every browser: the loop
(`robots.teleop.live.LiveTeleop`, in a background thread), the scene (the wrist's probe, the
entry point, the hand-controller and its grip) and the operator's hand, which only the
browser holding control may move (`app.control.Control`). `TeleopPanel` is one browser's
GUI, its callbacks bound with `ui.on` and each one first checks `control.require`: a browser
that does not hold control sees the controls disabled and the handle hidden, and a forced
call is refused with a notification. The handle is the grip's tip, as a hand holds it:
dragging it pivots the grip about the device's centre of motion (yaw and pitch inside the
70 deg cone) and slides it along its axis (32 mm); roll (+-30 deg) is a slider. The drawn
grip shows the device where the hand and the reflected force put it; the wrist follows
that. The hand is polled (20 Hz), so a drag in the browser and a pose set from Python
(`set_handle`) both drive it.

In the app (`--robot najafi2009`) the station is `app.teleop` and the header's Take control
decides who drives; `add_teleop_panel(server)` makes a stand-alone page with its own control
(the first browser takes it; others watch until it is released).
"""

from __future__ import annotations

import time

import numpy as np
import viser

from stimnav.app.controllers.control import Control
from stimnav.app.controllers.teleop import REFLECTIONS, TeleopStation, _wxyz
from stimnav.app.panel_host import PanelHost
from stimnav.robots.teleop.live import LiveState

class TeleopPanel:
    """One browser's tele-operation controls; every input requires control of the robot."""

    def __init__(self, ui: PanelHost, station: TeleopStation) -> None:
        self.ui = ui
        self.station = st = station
        live = st.live
        gui = ui.gui
        with gui.add_folder("Tele-operation", expand_by_default=True):
            self.who = gui.add_markdown("")
            self.status = gui.add_markdown("starting…")
            self.gauge = gui.add_progress_bar(0.0, color="green")
            self.force_text = gui.add_markdown("Contact force: 0.00 N")
            self.plot = gui.add_uplot(
                (np.zeros(2), np.zeros(2), np.zeros(2)),
                (viser.uplot.Series(label="t (s)"), viser.uplot.Series(label="contact (N)", stroke="red", width=2),
                 viser.uplot.Series(label="felt (N)", stroke="blue", width=2)),
                title="Force along the probe", aspect=2.0, scales={"x": viser.uplot.Scale(time=False)},
            )
            self.delay = ui.on(gui.add_slider("Round trip (ms)", 0, 400, 10, live.cfg.delay_ms), self._link)
            self.jitter = ui.on(gui.add_slider("Jitter (ms)", 0, 50, 1, live.cfg.jitter_ms), self._link)
            self.loss = ui.on(gui.add_slider("Loss (%)", 0, 20, 1, 100.0 * live.cfg.loss), self._link)
            self.roll = ui.on(gui.add_slider("Roll (deg)", -30.0, 30.0, 1.0, st.roll_deg), self._roll)
            self.scale = ui.on(gui.add_slider("Force scale n", 0.0, 3.0, 0.1, live.cfg.force_scale), self._scale)
            self.reflection = ui.on(gui.add_dropdown("Force reflection", REFLECTIONS,
                                                     initial_value=REFLECTIONS[0] if live.cfg.reflection == "model" else REFLECTIONS[1]),
                                    self._reflection)
            self.home = ui.on(gui.add_button("Hand-controller to home"), self._home)
            self.reset = ui.on(gui.add_button("Reset stop", color="red"), self._reset)
        # The handle lives in this browser's scene only: a browser without control has none to drag.
        self.handle = ui.client.scene.add_transform_controls(
            f"{st.root}/handle", scale=40.0, line_width=4.0, disable_rotations=True,
            wxyz=_wxyz(st.scene_from_master[:3, :3]), position=st.tip_mm, visible=False)
        # read_only here: _drag checks control itself and, when refused, puts the handle back
        ui.on(self.handle, self._drag, read_only=True)
        self.controls = (self.delay, self.jitter, self.loss, self.roll, self.scale, self.reflection, self.home, self.reset)
        st.attach(self)
        self.refresh({"control"})

    # --- inputs (each one first checks that this browser holds control) -----------------------
    def _require(self) -> None:
        self.station.control.require(self.ui.client_id)

    def _drag(self, event) -> None:
        try:
            self.station.move_hand(self.ui.client_id, np.asarray(self.handle.position, float))
        except PermissionError:
            self.show_hand()  # the handle goes back where the hand is
            raise

    def _link(self, event) -> None:
        self._require()
        self.station.live.set_link(float(self.delay.value), float(self.jitter.value), float(self.loss.value) / 100.0)

    def _roll(self, event) -> None:
        self.station.set_roll(self.ui.client_id, float(self.roll.value))

    def _scale(self, event) -> None:
        self._require()
        self.station.live.set_force_scale(float(self.scale.value))

    def _reflection(self, event) -> None:
        self._require()
        self.station.live.set_reflection("model" if self.reflection.value.startswith("model") else "direct")

    def _home(self, event) -> None:
        self._require()
        self.station.set_handle(np.array([0.0, 0.0, 0.0, self.station.live.master.contact_slide_mm - 5.0]))

    def _reset(self, event) -> None:
        self._require()
        self.station.live.reset_stop(f"browser {self.ui.client_id}")

    # --- display ------------------------------------------------------------------------------
    def show_hand(self) -> None:
        """Handle and roll slider where the station's hand is (after a pose set from Python)."""
        st = self.station
        with self.ui.client.atomic():
            self.handle.position = st.tip_mm
            self.roll.value = st.roll_deg

    def show_state(self, s: LiveState, history: np.ndarray | None) -> None:
        limit = self.station.limit_n
        with self.ui.client.atomic():
            self.gauge.value = float(np.clip(100.0 * s.force_display_n / limit, 0.0, 100.0))
            self.gauge.color = "red" if s.force_display_n > 0.7 * limit else "green"
            self.force_text.content = (f"Contact force: {s.force_n:.2f} N · felt {s.force_display_n:.2f} N "
                                       f"(limit {limit:g} N)")
            deg = np.degrees(s.wrist[:3])
            state = "STOPPED: " + s.stop_reason if s.stopped else ("holding (no fresh command)" if s.holding else "following")
            self.status.content = (f"**Wrist** {state} · yaw {deg[0]:.1f}°, pitch {deg[1]:.1f}°, roll {deg[2]:.1f}°, "
                                   f"palpation {s.wrist_q[3]:.1f} mm")
            if history is not None:
                self.plot.data = (history[:, 0], history[:, 1], history[:, 2])

    def refresh(self, topics: set[str]) -> None:
        if not topics & {"all", "control"}:
            return
        control = self.station.control
        holds = control.holds(self.ui.client_id)
        with self.ui.client.atomic():
            for c in self.controls:
                c.disabled = not holds
            self.handle.visible = holds
            if holds:
                self.handle.position = self.station.tip_mm
            self.who.content = ("You hold control: drag the orange handle (the hand-controller) to move the wrist."
                                if holds else "*View only: take control to drive the wrist.*")


def teleop_panel(ui) -> TeleopPanel | None:
    """The app's tele-operation panel for one browser, when the app tele-operates a wrist."""
    station = getattr(ui.app, "teleop", None)
    return None if station is None else TeleopPanel(ui, station)


def add_teleop_panel(server: viser.ViserServer, *, start: bool = True, **kw) -> TeleopStation:
    """A stand-alone tele-operation page on `server` (keyword arguments: `TeleopStation`'s).
    It has its own control: the first browser takes it; when it leaves, the next browser to
    press *Take control* (or to connect) drives."""
    control = Control()
    station = TeleopStation(server, control, **kw)

    def connect(client: viser.ClientHandle) -> None:
        ui = PanelHost(client, station.errors)
        control.take(client.client_id)
        panel = TeleopPanel(ui, station)
        take = ui.on(client.gui.add_button("Take control", color="green"), lambda e: _take(panel))
        panel.take_button = take
        _refresh_all(station)

    def _take(panel: TeleopPanel) -> None:
        if not control.take(panel.ui.client_id):
            raise PermissionError(f"browser {control.holder} holds control; ask them to release it (close their page)")
        _refresh_all(station)

    def disconnect(client: viser.ClientHandle) -> None:
        station.detach(client.client_id)
        control.release(client.client_id)
        _refresh_all(station)

    server.on_client_connect(connect)
    server.on_client_disconnect(disconnect)
    if start:
        station.start()
    return station


def _refresh_all(station: TeleopStation) -> None:
    with station.lock:
        panels = list(station.panels)
    for p in panels:
        p.refresh({"control"})
        b = getattr(p, "take_button", None)
        if b is not None:
            b.disabled = station.control.holder not in (None, p.ui.client_id)
            b.visible = not station.control.holds(p.ui.client_id)


def look_at_teleop(client, panel: TeleopStation, distance_mm: float = 420.0) -> None:
    """Point a client's camera at the head and the hand-controller, from the subject's front."""
    a, b = panel.scene_from_robot[:3, 3], panel.scene_from_master[:3, 3]
    c = 0.5 * (a + b) - np.array([0.0, 0.0, 30.0])
    client.camera.up_direction = (0.0, 0.0, 1.0)
    client.camera.position = c + np.array([0.0, -distance_mm, 40.0])
    client.camera.look_at = c


def main() -> None:  # a stand-alone tele-operation page: python -m stimnav.panels.teleop
    server = viser.ViserServer(host="127.0.0.1", port=8080)
    server.gui.configure_theme(show_share_button=False)
    panel = add_teleop_panel(server, draw_scalp=True)
    server.on_client_connect(lambda client: look_at_teleop(client, panel))
    print(f"tele-operation on http://127.0.0.1:{server.get_port()}")
    while True:
        time.sleep(1.0)


if __name__ == "__main__":
    main()
