"""Export: download the plan (JSON, CSV, 3D Slicer markups) and the session record; upload a
plan. Downloads go straight to the browser; an uploaded plan is checked against the schema
before it replaces anything."""

from __future__ import annotations

from stimnav.app.uploads import safe_name


class ExportPanel:
    def __init__(self, ui) -> None:
        self.ui = ui
        app = self.app = ui.app
        gui = ui.gui
        with gui.add_folder("Export", expand_by_default=False):
            self.plan_buttons = {}
            for fmt, label in (("json", "Download plan (JSON)"), ("csv", "Download plan (CSV)"), ("slicer", "Download plan (Slicer markups)")):
                self.plan_buttons[fmt] = ui.on(gui.add_button(label), self._download_plan(fmt), read_only=True)
            self.upload = ui.on(gui.add_upload_button("Upload a plan (JSON)", mime_type="*/*"), self._upload_plan, max_upload_mb=float(app.config.max_plan_mb))
            self.record = ui.on(gui.add_button("Download session record"), self._download_record, read_only=True)
            self.run_record = ui.on(gui.add_button("Download the last robot run's record"), self._download_run, read_only=True)
            self.info = gui.add_markdown("")

    def _download_record(self, event) -> None:
        s = self.app.session
        with s.lock:
            data = (s.folder / "record.jsonl").read_bytes()
        self.ui.client.send_file_download(f"{safe_name(s.state.subject)}-record.jsonl", data, save_immediately=True)

    def _download_run(self, event) -> None:
        runs = sorted((self.app.session.folder / "runs").glob("run-*.jsonl"), key=lambda p: p.stat().st_mtime)
        if not runs:
            raise ValueError("no robot run yet: move the robot first (Robot panel)")
        self.ui.client.send_file_download(runs[-1].name, runs[-1].read_bytes(), save_immediately=True)

    def _download_plan(self, fmt: str):
        def cb(event) -> None:
            name, data = self.app.plan.file(fmt)
            self.ui.client.send_file_download(name, data, save_immediately=True)

        return cb

    def _upload_plan(self, event) -> None:
        f = self.upload.value
        self.app.plan.load_upload(f.name, f.content)
        self.ui.notify("Plan loaded", f"{safe_name(f.name)}: {len(self.app.targets.targets)} targets", color="green")

    def refresh(self, topics: set[str]) -> None:
        if not topics & {"all", "plan", "targets"}:
            return
        plan = self.app.plan.plan
        n = len(plan.poses) if plan is not None else 0
        self.info.content = f"{len(self.app.targets.targets)} targets, {n} planned tool poses. Session folder: `{self.app.session.folder}`"
        for b in self.plan_buttons.values():
            b.disabled = plan is None
