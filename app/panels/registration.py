"""Registration: touch the subject's landmarks with the pointer (simulated, or a real tracker
over OpenIGTLink), fit, read the residuals, FRE and predicted TRE; collect scalp points (marked
"on hair" or not) and refine on the head shape; the points are drawn by kind (green bare skin,
orange hair, red outliers); a landmark the head shape disagrees with is named, with the
nasion-only registration one click away."""

from __future__ import annotations

import threading

import numpy as np

_HEAD_POINTS_LOCK = threading.Lock()


class RegistrationPanel:
    def __init__(self, ui) -> None:
        self.ui = ui
        app = self.app = ui.app
        self.ctl = app.registration
        gui = ui.gui
        names = tuple(app.subject.landmarks) or ("(none)",)
        with gui.add_folder("Registration", expand_by_default=False):
            self.source = gui.add_markdown("")
            self.source_kind = gui.add_dropdown("Pointer source", ("simulated", "openigtlink"), initial_value=app.registration.pointer_kind)
            self.address = gui.add_text("Tracker (host:port)", "127.0.0.1:18944")
            self.connect = ui.on(gui.add_button("Use this pointer source"), self._connect)
            self.table = gui.add_markdown("")
            self.landmark = gui.add_dropdown("Landmark", names, initial_value=names[0])
            self.acquire = ui.on(gui.add_button("Acquire landmark"), self._acquire)
            self.acquire_all = ui.on(gui.add_button("Acquire all landmarks"), self._acquire_all)
            self.register = ui.on(gui.add_button("Register", color="green"), self._register)
            self.on_hair = gui.add_checkbox("Points are on hair", initial_value=False,
                                            hint="mark the scalp points you collect next as touched through hair")
            self.collect = ui.on(gui.add_button("Collect 40 scalp points"), self._collect)
            self.refine = ui.on(gui.add_button("Refine on the scalp"), self._refine)
            self.nasion_only = ui.on(gui.add_button("Register on the head shape with the nasion only", visible=False),
                                     self._nasion_only)
            self.diagnosis = gui.add_markdown("")
            self.clear = ui.on(gui.add_button("Clear registration", color="gray"), self._clear)
            self.summary = gui.add_markdown("")

    def _connect(self, event) -> None:
        self.ctl.use_pointer(self.source_kind.value, self.address.value)
        self.ui.notify("Pointer", self.ctl.pointer_text, color="green", seconds=4)

    def _acquire(self, event) -> None:
        name = self.landmark.value
        self.ctl.acquire(name)
        names = list(self.app.subject.landmarks)
        i = names.index(name)
        if i + 1 < len(names):
            self.landmark.value = names[i + 1]
        self.app.refresh("registration")

    def _acquire_all(self, event) -> None:
        for name in self.app.subject.landmarks:
            self.ctl.acquire(name)
        self.app.refresh("registration")

    def _register(self, event) -> None:
        res = self.ctl.fit()
        for w in res.warnings:
            self.ui.notify("Registration warning", w, color="yellow", seconds=None)
        self.ctl.changed()

    def _collect(self, event) -> None:
        self.ctl.collect_head_points(40, on_hair=bool(self.on_hair.value))
        self.app.refresh("registration")

    def _refine(self, event, use_landmarks: str = "auto") -> None:
        self.ctl.refine(use_landmarks)
        for w in self.ctl.head_shape.warnings:
            self.ui.notify("Refinement", w, color="yellow", seconds=None)
        self.ctl.changed()

    def _nasion_only(self, event) -> None:
        diag = self.ctl.head_shape.diagnosis if self.ctl.head_shape else ()
        self._refine(event, diag[0].alternative if diag else "nasion")

    def _draw_points(self) -> None:
        drawn = self.ctl.head_points_image()
        scene = self.app.server.scene
        # every browser's panel refreshes this one shared node, each from its own thread: viser's
        # add removes a node of the same name, so unguarded, one page's add removed the handle
        # another was still setting up ("Cannot assign to 'visible' on a removed PointCloudHandle")
        with _HEAD_POINTS_LOCK:
            if drawn is None:
                scene.add_point_cloud("/registration/head_points", np.zeros((0, 3), np.float32), colors=(0, 0, 0),
                                      visible=False)
                return
            pts, col = drawn
            scene.add_point_cloud("/registration/head_points", pts.astype(np.float32), colors=col, point_size=3.0,
                                  point_shape="circle")

    def _clear(self, event) -> None:
        self.ctl.clear()
        self.ctl.changed()

    def refresh(self, topics: set[str]) -> None:
        if not topics & {"all", "registration", "targets"}:
            return
        app = self.app
        st = self.ctl.state
        names = tuple(app.subject.landmarks) or ("(none)",)  # landmarks set in the Subject panel join the list
        if tuple(self.landmark.options) != names:
            self.landmark.options = names
            self.landmark.value = names[0]
        self.source.content = f"Pointer: **{self.ctl.pointer_text}**"
        self.source_kind.value = self.ctl.pointer_kind
        touch = _touch_protocol(app.subject)
        rows = ["| landmark | touch | image x, y, z (mm) | acquired | residual (mm) |", "|---|---|---|---|---|"]
        for name, p in app.subject.landmarks.items():
            got = "yes" if name in st.acquired_head_mm else "—"
            r = st.residuals_mm.get(name)
            rows.append(f"| {name} | {touch.get(name, '—')} | {p[0]:.1f}, {p[1]:.1f}, {p[2]:.1f} | {got} | "
                        f"{'—' if r is None else f'{r:.2f}'} |")
        self.table.content = "\n".join(rows)
        lines = []
        if st.fre_mm is not None:
            lines.append(f"**FRE {st.fre_mm:.2f} mm** over {len(st.residuals_mm)} landmarks.")
        ref = app.registration.refinement
        n_hair = sum(st.head_points_on_hair)
        if st.refined and ref is not None:
            lines.append(
                f"Refined on {len(st.head_points_mm)} scalp points: RMS distance to the skin {ref.rms_before_mm:.2f} → "
                f"{ref.rms_after_mm:.2f} mm (moved {ref.change_mm:.2f} mm, {ref.change_deg:.2f}°)."
            )
            if st.lift_mm is not None:
                lines.append(f"Estimated hair lift **{st.lift_mm:.1f} mm**; landmarks in the fit: "
                             f"{', '.join(st.landmarks_used or []) or 'none (head shape only)'}.")
        elif st.head_points_mm:
            lines.append(f"{len(st.head_points_mm)} scalp points collected ({n_hair} marked on hair).")
        tre = self.ctl.predicted_tre()
        if tre:
            lines.append("Predicted TRE: " + ", ".join(f"{k} {v:.2f} mm" for k, v in tre.items()) + ".")
        true = self.ctl.true_tre()
        if true:
            lines.append("Simulator's true TRE: " + ", ".join(f"{k} {v:.2f} mm" for k, v in true.items()) + ".")
        self.summary.content = "\n\n".join(lines) or "Not registered yet: acquire at least 3 landmarks, then Register."
        self.register.disabled = len(st.acquired_head_mm) < 3
        self.refine.disabled = st.image_from_head is None or len(st.head_points_mm) < 10
        self.diagnosis.content = "\n\n".join(f"⚠ {m}" for m in st.diagnosis)
        self.nasion_only.visible = bool(st.diagnosis)
        if st.diagnosis and any(m.startswith("the nasion") for m in st.diagnosis):
            self.nasion_only.label = "Register on the head shape alone"
        else:
            self.nasion_only.label = "Register on the head shape with the nasion only"
        self._draw_points()


def _touch_protocol(subject) -> dict:
    """What the operator touches for each landmark, by the convention the subject's landmarks follow
    (none for landmarks from a file or set by clicking: their definition is the user's)."""
    # deferred: the convention table is read only when the panel draws its table
    from stimnav.planning.subject.landmark_conventions import ConventionError, convention

    name = subject.manifest.landmark_convention
    if not name:
        return {}
    try:
        return dict(convention(name).touch)
    except ConventionError:
        return {}
