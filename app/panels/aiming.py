"""Aiming: navigate a hand-held coil or transducer onto the planned pose.

Drag the tool's handle in the 3D view; the simulated tracker measures it; this panel shows
the errors of the measured pose against the plan (scalp offset, depth, tilt, self-rotation,
line of stimulation) with their tolerances and an on-target state, a bullseye looking down
the planned tool axis, the MRI resliced along the live tool axis, an optional sound cue,
manual trials (time to tolerance, final errors) and the manual-versus-robot comparison of
Kim & Lee 2016, Fig. 9.

Wire it with `add_aiming_panel(ui)` (or list `AimingPanel` in `app.panels.PANELS`).
"""

from __future__ import annotations

import html
import threading

import numpy as np
import plotly.graph_objects as go
from plotly.subplots import make_subplots

from stimnav.app.panels.view import ViewPanel
from stimnav.robots.io.igtl import TrackerClient
from stimnav.robots.experiments.manual_vs_robot import kim2016_manual_vs_robot

ROWS = (  # (key in AimingErrors, label, unit, tolerance attribute or None)
    ("scalp_mm", "Along the scalp", "mm", "scalp_mm"),
    ("scalp_x_mm", "  scalp x (tool)", "mm", None),
    ("scalp_y_mm", "  scalp y (tool)", "mm", None),
    ("depth_mm", "Depth (+ deeper)", "mm", "depth_mm"),
    ("tilt_deg", "Tilt", "°", "tilt_deg"),
    ("twist_deg", "Self-rotation", "°", "twist_deg"),
    ("line_mm", "Target to tool axis", "mm", "line_mm"),
)

PAPER_FIG9 = {  # Kim & Lee 2016, Sec. IV-B / Fig. 9: (position mm, angle deg)
    "manual, ~1 min": (7.1, 6.0),
    "manual, no limit": (4.3, 5.5),
    "robot open loop": (6.3, 6.9),
    "robot closed loop": (0.1, 0.1),
}


def add_aiming_panel(ui) -> "AimingPanel":
    """Add the aiming panel to one browser's GUI (and the shared handle and axes to the scene)."""
    return AimingPanel(ui)


class AimingPanel:
    def __init__(self, ui) -> None:
        self.ui = ui
        app = self.app = ui.app
        gui = ui.gui
        self.ctl = app.aiming
        self._last_state: bool | None = None
        self._beeps = 0
        # A tab next to the MRI slices in the left 2-D panel, so the bullseye and the 3-D view
        # are seen together; without that panel, a folder in the main panel.
        view = ui.find(ViewPanel)
        host = None if view is None else view.panel
        where = host.add_tab("Aiming") if host is not None else gui.add_folder("Aiming (hand-held tool)", expand_by_default=True)
        with where:
            self.state = gui.add_html(_state_html(None, False))
            self.readout = gui.add_html("")
            img = self.ctl.images.get("bullseye")
            self.bullseye = gui.add_image(img if img is not None else np.full((260, 310, 3), 255, np.uint8), label="bullseye: looking down the planned axis", format="png")
            self.sound = gui.add_checkbox("Sound cue (on/off target)", False, hint="a short tone when the state changes")
            self.beep = gui.add_html("")
            self.start = ui.on(gui.add_button("Start trial (tool placed roughly)"), self._start)
            self.finish = ui.on(gui.add_button("Finish trial (record errors)", color="green"), self._finish)
            self.trials = gui.add_markdown("")
            with gui.add_folder("Tracker source", expand_by_default=False):
                self.source = gui.add_markdown("")
                self.igtl = gui.add_text("OpenIGTLink server", "127.0.0.1:18944", hint="PLUS Server / 3D Slicer: ToolToTracker and HeadMarkerToTracker")
                self.connect = ui.on(gui.add_button("Connect tracker (OpenIGTLink)"), self._connect)
                self.simulate = ui.on(gui.add_button("Use the simulated hand", color="gray"), self._simulate)
            with gui.add_folder("MRI along the tool axis", expand_by_default=True):
                blank = np.zeros((101, 101, 3), np.uint8)
                self.reslice = {
                    "reslice_x": gui.add_image(blank, label="tool x-z plane (axis orange, plan green)", format="jpeg", jpeg_quality=85),
                    "reslice_y": gui.add_image(blank, label="tool y-z plane", format="jpeg", jpeg_quality=85),
                }
            self.compare_folder = gui.add_folder("Manual vs robot (Kim & Lee 2016, Fig. 9)", expand_by_default=False)
            with self.compare_folder:
                self.compare = ui.on(gui.add_button("Run the comparison"), self._compare)
                self.compare_info = gui.add_markdown("")
                self.chart = None
        with self.ctl.lock:
            self.ctl.panels.append(self)
        self._shown_seq = -1
        self._reslice_seen = -1

    # --- live -----------------------------------------------------------------------------
    def show(self, f, images: dict) -> None:
        # a browser that left: drop its panel. Not `app.clients`: a browser's panels are built
        # before the app lists it, and the aiming view ticks meanwhile (it dropped the panel of
        # a page still loading, whose readout then never moved)
        if self.ui.client.client_id not in self.app.server.get_clients():
            with self.ctl.lock:
                if self in self.ctl.panels:
                    self.ctl.panels.remove(self)
            return
        _, registered = self.ctl.image_from_head()
        e = f.errors
        with self.ui.client.atomic():
            self.state.content = _state_html(e, registered, f.live is not None, self.ctl.planned() is not None)
            self.readout.content = _readout_html(f, self.ctl.tolerance)
            self.bullseye.image = images["bullseye"]
            if self.ctl.reslice_version != self._reslice_seen:
                self._reslice_seen = self.ctl.reslice_version
                for k, h in self.reslice.items():
                    if k in images:
                        h.image = images[k]
            on = None if e is None else e.on_target
            if self.sound.value and on is not None and self._last_state is not None and on != self._last_state:
                self._beeps += 1
                self.beep.content = _beep_html(880.0 if on else 330.0, self._beeps)
            self._last_state = on
        # send now: viser otherwise holds messages for its next window (up to ~16 ms later)
        self.ui.client.flush()
        self._shown_seq = f.seq

    # --- trials ---------------------------------------------------------------------------
    def _start(self, event) -> None:
        self.ctl.start_trial()
        self.ui.notify("Trial started", "bring the tool onto the plan; the clock runs until 'Finish trial'", seconds=4)
        self.refresh({"aiming"})

    def _finish(self, event) -> None:
        tr = self.ctl.finish_trial()
        s = tr.summary()
        tt = s["time_to_tolerance_s"]
        self.ui.notify("Trial recorded", f"{'reached tolerance in %.1f s' % tt if tt is not None else 'tolerance not reached'}; "
                       f"final (measured) {s['measured']['position_mm']:.1f} mm / {s['measured']['angle_deg']:.1f}°", color="green")
        self.app.refresh("aiming")

    def _connect(self, event) -> None:
        host, port = parse_host_port(self.igtl.value)
        self.ctl.use_tracker_client(TrackerClient(host, port))
        self.ui.notify("Tracker", f"reading OpenIGTLink from {host}:{port}; the view follows ToolToTracker once it arrives", seconds=5)
        self.app.refresh("aiming")

    def _simulate(self, event) -> None:
        self.ctl.use_tracker_client(None)
        self.app.refresh("aiming")

    def _compare(self, event) -> None:
        self.compare.disabled = True
        self.compare_info.content = "Running the manual operator model and the robot (open loop, closed loop) on the same targets…"

        def run() -> None:
            try:
                res = kim2016_manual_vs_robot()
                self.show_comparison(res)
            except Exception as ex:  # shown, not swallowed
                self.compare_info.content = f"The comparison failed: {html.escape(str(ex))}"
            finally:
                self.compare.disabled = False

        threading.Thread(target=run, daemon=True, name="stimnav-compare").start()

    def show_comparison(self, res: dict) -> None:
        rows = res["conditions"]
        names = [r["label"] for r in rows]
        fig = make_subplots(rows=1, cols=2, subplot_titles=("position (mm)", "angle (deg)"))
        for col, key in ((1, "position_mm"), (2, "angle_deg")):
            fig.add_trace(go.Bar(x=names, y=[r[key] for r in rows], name="simulated" if col == 1 else None, marker_color="#3a6fb0",
                                 showlegend=col == 1, error_y=dict(type="data", array=[r.get(key.replace("_", "_sd_", 1), 0) for r in rows])), 1, col)
            paper = [PAPER_FIG9.get(r["label"], (None, None))[col - 1] for r in rows]
            fig.add_trace(go.Scatter(x=names, y=paper, mode="markers", marker=dict(symbol="diamond-open", size=11, color="#c03030"),
                                     name="Kim & Lee 2016" if col == 1 else None, showlegend=col == 1), 1, col)
        fig.update_layout(height=330, margin=dict(l=30, r=10, t=30, b=80), legend=dict(orientation="h", y=-0.35))
        if self.chart is None:
            with self.compare_folder:
                self.chart = self.ui.gui.add_plotly(fig, aspect=1.2)
        else:
            self.chart.figure = fig
        table = ["| condition | position (mm) | angle (deg) | paper |", "|---|---|---|---|"]
        for r in rows:
            p = PAPER_FIG9.get(r["label"])
            table.append(f"| {r['label']} | {r['position_mm']:.2f} | {r['angle_deg']:.2f} | {'%.1f mm / %.1f°' % p if p else '—'} |")
        self.compare_info.content = "\n".join(table) + "\n\n" + res["assumptions"]

    def refresh(self, topics: set[str]) -> None:
        if not topics & {"all", "aiming", "plan", "targets"}:
            return
        trials = self.ctl.trials[-5:]
        if not trials:
            self.trials.content = "No trials yet: *Start trial*, drag the tool's handle onto the green plan, *Finish trial*."
        else:
            lines = ["| # | time to tolerance | final (measured) | final (true, sim) |", "|---|---|---|---|"]
            for i, tr in enumerate(trials, start=len(self.ctl.trials) - len(trials) + 1):
                s = tr.summary()
                tt = "—" if s["time_to_tolerance_s"] is None else f"{s['time_to_tolerance_s']:.1f} s"
                m, t = s["measured"], s["true"]
                true = "—" if t is None else f"{t['position_mm']:.1f} mm / {t['angle_deg']:.1f}°"
                lines.append(f"| {i} | {tt} | {m['position_mm']:.1f} mm / {m['angle_deg']:.1f}° | {true} |")
            self.trials.content = "\n".join(lines)
        self.finish.disabled = False
        c = self.ctl.client
        self.source.content = ("Simulated hand: drag the handle in the 3D view; the simulated tracker (0.25 mm RMS) measures it."
                               if c is None else f"OpenIGTLink {c.host}:{c.port} ({'connected' if c.connected else 'not connected yet'}).")


def parse_host_port(text: str) -> tuple[str, int]:
    """'host:port' (or just a port) to (host, port); bad input raises ValueError naming the fix."""
    t = text.strip()
    host, _, port = t.rpartition(":") if ":" in t else ("127.0.0.1", "", t)
    try:
        p = int(port)
    except ValueError:
        raise ValueError(f"{text!r} is not host:port (e.g. 127.0.0.1:18944, PLUS Server's default)") from None
    if not 0 < p < 65536:
        raise ValueError(f"port {p} is not a TCP port (1-65535)")
    return host or "127.0.0.1", p


def _state_html(e, registered: bool, measured: bool = False, planned: bool = False) -> str:
    if e is None:
        why = "no planned pose: select a target and plan tool poses" if not planned else "tool not measured by the tracker"
        return (f'<div id="aiming-state" data-state="none" style="padding:10px;border-radius:6px;background:#888;color:#fff;'
                f'font-weight:700;text-align:center">NO AIM — {html.escape(why)}</div>')
    on = e.on_target
    bg = "#1f9d3a" if on else "#c62828"
    reg = "" if registered else '<div style="font-weight:400;font-size:11px">unregistered: using the simulator\'s head pose</div>'
    return (f'<div id="aiming-state" data-state="{"on" if on else "off"}" style="padding:10px;border-radius:6px;background:{bg};'
            f'color:#fff;font-weight:700;font-size:18px;text-align:center">{"ON TARGET" if on else "OFF TARGET"}{reg}</div>')


def _readout_html(f, tol) -> str:
    e = f.errors
    if e is None:
        return f'<table id="aiming-readout" data-seq="{f.seq}"></table>'
    cells = []
    for key, label, unit, tol_key in ROWS:
        v = getattr(e, key)
        t = getattr(tol, tol_key) if tol_key else None
        ok = e.within.get(tol_key) if tol_key else None
        mark = "" if ok is None else ("✓" if ok else "✗")
        colour = "" if ok is None else ("color:#1f9d3a" if ok else "color:#c62828")
        tol_txt = "" if t is None else f"≤ {t:g} {unit}"
        cells.append(f'<tr><td>{html.escape(label)}</td><td data-k="{key}" style="text-align:right;font-family:monospace;{colour}">{v:.2f}</td>'
                     f'<td>{unit}</td><td style="color:#777">{tol_txt}</td><td style="{colour}">{mark}</td></tr>')
    return (f'<table id="aiming-readout" data-seq="{f.seq}" style="width:100%;font-size:13px">{"".join(cells)}</table>'
            f'<div style="font-size:11px;color:#777">tracker frame {f.seq}; 3-D {e.position_mm:.2f} mm, rotation {e.angle_deg:.2f}°</div>')


def _beep_html(freq: float, n: int) -> str:
    # The HTML element runs no <script>; an image that fails to load runs its onerror once,
    # which is enough for a 150 ms WebAudio tone. `n` makes each cue a new element.
    js = ("window.__stimnavBeeps=(window.__stimnavBeeps||0)+1;"
          "try{const C=window.AudioContext||window.webkitAudioContext;window.__stimnavAudio=window.__stimnavAudio||new C();"
          "const c=window.__stimnavAudio,o=c.createOscillator(),g=c.createGain();"
          f"o.frequency.value={freq:.0f};g.gain.value=0.15;o.connect(g);g.connect(c.destination);o.start();o.stop(c.currentTime+0.15);"
          "}catch(e){}")
    return f'<img alt="" style="display:none" data-beep="{n}" src="data:image/gif;base64,{n}" onerror="{html.escape(js)}">'
