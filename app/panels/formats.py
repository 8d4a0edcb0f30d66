"""Import / Export for other navigators: upload a Localite, Brainsight, NaviNIBS or Slicer
file as the session's plan; download the plan in their formats (see app.navigator_io)."""

from __future__ import annotations
from stimnav.app.navigator_io import MAX_IMPORT_MB, import_navigator_file
from stimnav.app.navigator_io import navigator_file

LABELS = {
    "localite": "Localite InstrumentMarkers (.xml)",
    "localite-triggers": "Localite TriggerMarkers (.xml)",
    "brainsight": "Brainsight targets (.txt)",
    "navinibs": "NaviNIBS session (.navinibs)",
}


class FormatsPanel:
    def __init__(self, ui) -> None:
        self.ui = ui
        self.app = ui.app
        gui = ui.gui
        with gui.add_folder("Import / Export: other navigators", expand_by_default=False):
            self.upload = ui.on(gui.add_upload_button("Import a navigator file", mime_type="*/*"), self._import, max_upload_mb=MAX_IMPORT_MB)
            self.format = gui.add_dropdown("Format", options=list(LABELS.values()), initial_value=LABELS["localite"])
            self.download = ui.on(gui.add_button("Download the plan in this format"), self._download, read_only=True)
            self.info = gui.add_markdown("Localite XML, Brainsight .txt, NaviNIBS session/JSON, Slicer .mrk.json, stimnav CSV.")

    def _import(self, event) -> None:
        f = self.upload.value
        s = import_navigator_file(self.app, f.name, f.content)
        self.info.content = (f"**{s['name']}**: {s['kind']} ({s['coordinate_system']}), {s['targets']} targets, "
                             f"{s['flagged']} flagged off the skin or re-aimed, {s['skipped']} skipped")
        self.ui.notify("Navigator file imported", self.info.content.replace("**", ""),
                       color="orange" if s["flagged"] else "green")

    def _download(self, event) -> None:
        fmt = next(k for k, v in LABELS.items() if v == self.format.value)
        name, data = navigator_file(self.app, fmt)
        self.ui.client.send_file_download(name, data, save_immediately=True)

    def refresh(self, topics: set[str]) -> None:
        if topics & {"all", "plan"}:
            self.download.disabled = self.app.session.state.plan is None
