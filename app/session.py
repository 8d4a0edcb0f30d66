"""The operator's session: targets, registration, plan — autosaved — and an append-only record.

A session is a folder. `session.json` holds the current state and is replaced atomically
(write a temporary file in the same folder, fsync, rename) after every change, so a crash
leaves either the old or the new state, never half of one. `record.jsonl` is the record:
one JSON object per line, only ever appended and fsynced before the change is acknowledged
in the page, so nothing the operator saw confirmed is lost. A browser reload or a server
restart on the same folder resumes the session.
"""

from __future__ import annotations

import fcntl
import json
import os
import threading
import time
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_serializer

from stimnav.planning.plan.schema import Plan
from stimnav.planning.targets.target import Target
from stimnav.planning.files.versioned_json import read_versioned_json
from stimnav.robots.io.record import dumps

SESSION_FILE = "session.json"
RECORD_FILE = "record.jsonl"
SESSION_FORMAT_VERSION = 1


class SessionError(ValueError):
    """The session folder cannot be used; the message says why and what to do."""


class RegistrationState(BaseModel):
    model_config = ConfigDict(extra="forbid")

    source: Literal["simulated", "openigtlink"] = "simulated"
    # Landmark name -> pointer tip in the head-marker frame (mm), as acquired.
    acquired_head_mm: dict[str, list[float]] = Field(default_factory=dict)
    image_from_head: list[list[float]] | None = None
    fre_mm: float | None = None
    residuals_mm: dict[str, float] = Field(default_factory=dict)
    head_points_mm: list[list[float]] = Field(default_factory=list)
    # per head point: the operator marked it "on hair" while collecting (issue 19)
    head_points_on_hair: list[bool] = Field(default_factory=list)
    refined: bool = False
    lift_mm: float | None = None  # estimated hair lift of the last head-shape refinement
    diagnosis: list[str] = Field(default_factory=list)  # landmarks the head shape disagrees with
    landmarks_used: list[str] | None = None  # landmarks fitted with the head shape


class ViewState(BaseModel):
    model_config = ConfigDict(extra="forbid")

    slice_point_mm: list[float] | None = None
    window_level: float | None = None
    window_width: float | None = None
    skin_opacity: float = 0.6
    follow: Literal["target", "tool", "none"] = "target"


class SessionState(BaseModel):
    model_config = ConfigDict(extra="forbid")

    format: Literal["stimnav-session"] = "stimnav-session"
    version: int = SESSION_FORMAT_VERSION
    subject: str
    robot: str
    tool: Literal["coil", "transducer"]
    targets: list[Target] = Field(default_factory=list)  # the one target type (planning.targets.target)
    selected: str | None = None
    registration: RegistrationState = Field(default_factory=RegistrationState)
    plan: Plan | None = None  # the plan, typed end to end (written as the plan file's contents)
    view: ViewState = Field(default_factory=ViewState)

    @field_serializer("targets")
    def _targets_as_written(self, targets: list[Target]) -> list[dict]:
        # the session file's own names (format 1): `position_mm`, and how each was placed
        return [{"name": t.name, "position_mm": t.point_mm, "surface": t.surface, "entry_mm": t.entry_mm,
                 "angle_deg": t.angle_deg} for t in targets]


def _atomic_write(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{threading.get_ident()}.tmp")
    with open(tmp, "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


class Session:
    """Thread-safe session state (viser runs callbacks on a thread pool)."""

    def __init__(self, folder: Path, state: SessionState, resumed: bool) -> None:
        self._lock_file = _lock_folder(folder)
        self.folder = folder
        self.state = state
        self.resumed = resumed
        self.lock = threading.RLock()
        self._record_file = open(folder / RECORD_FILE, "a")
        self._seq = self._count_records()

    # --- opening ------------------------------------------------------------------------
    @classmethod
    def open(cls, folder: str | Path, subject: str, robot: str, tool: str) -> "Session":
        """Resume the session in `folder`, or start one there. A folder holding another
        subject's session is refused rather than mixed up."""
        folder = Path(folder).expanduser().resolve()
        if folder.exists() and not folder.is_dir():
            raise SessionError(f"--session {folder} is a file; give a folder for the session")
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / SESSION_FILE
        if path.exists():
            state = read_state(path)
            if state.subject != subject:
                raise SessionError(
                    f"session {folder} is for subject {state.subject!r}, not {subject!r}; "
                    "give another --session folder or the same --subject"
                )
            if state.robot != robot or state.tool != tool:
                state.robot, state.tool = robot, tool
            s = cls(folder, state, resumed=True)
            s.record("session_resumed", robot=robot, tool=tool)
        else:
            s = cls(folder, SessionState(subject=subject, robot=robot, tool=tool), resumed=False)
            s.record("session_started", subject=subject, robot=robot, tool=tool)
        s.save()
        return s

    def _count_records(self) -> int:
        p = self.folder / RECORD_FILE
        with open(p) as f:
            return sum(1 for _ in f)

    # --- state --------------------------------------------------------------------------
    def save(self) -> None:
        with self.lock:
            _atomic_write(self.folder / SESSION_FILE, self.state.model_dump_json(indent=2) + "\n")

    def record(self, kind: str, **data: Any) -> int:
        """Append one event to the record, fsynced before returning its sequence number."""
        with self.lock:
            if self._record_file.closed:  # the server is shutting down; nothing to acknowledge
                return -1
            self._seq += 1
            line = dumps({"seq": self._seq, "t": time.time(), "kind": kind, **data})
            self._record_file.write(line + "\n")
            self._record_file.flush()
            os.fsync(self._record_file.fileno())
            return self._seq

    def records(self) -> list[dict]:
        with self.lock, open(self.folder / RECORD_FILE) as f:
            return [json.loads(ln) for ln in f if ln.strip()]

    def close(self) -> None:
        with self.lock:
            self._record_file.close()
            if not self._lock_file.closed:
                self._lock_file.close()  # releases the flock

    # --- targets ------------------------------------------------------------------------
    def target(self, name: str) -> Target:
        for t in self.state.targets:
            if t.name == name:
                return t
        raise SessionError(f"no target named {name!r}")

    def new_target_name(self) -> str:
        names = {t.name for t in self.state.targets}
        i = 1
        while f"T{i}" in names:
            i += 1
        return f"T{i}"

    def add_target(self, position_mm, surface: str, name: str | None = None, entry_mm=None) -> Target:
        p = _finite3(position_mm, "target position")
        e = None if entry_mm is None else _finite3(entry_mm, "entry point")
        with self.lock:
            name = name or self.new_target_name()
            if any(t.name == name for t in self.state.targets):
                raise SessionError(f"a target named {name!r} exists; choose another name")
            t = Target(name=name, point_mm=p, surface=surface if surface in ("cortex", "skin") else "other", entry_mm=e)
            self.state.targets.append(t)
            self.state.selected = name
            self.record("target_added", name=name, position_mm=p, surface=t.surface, entry_mm=e)
            self.save()
            return t

    def set_entry(self, name: str, entry_mm) -> None:
        e = _finite3(entry_mm, "entry point")
        with self.lock:
            t = self.target(name)
            if np.linalg.norm(np.subtract(e, t.point_mm)) < 1.0:
                raise SessionError("the entry point must be at least 1 mm from the target; click elsewhere on the skin")
            t.entry_mm = e
            self.record("target_entry_set", name=name, entry_mm=e)
            self.save()

    def set_angle(self, name: str, angle_deg: float) -> None:
        if not np.isfinite(angle_deg):
            raise SessionError("the coil angle must be a finite number of degrees")
        with self.lock:
            t = self.target(name)
            t.angle_deg = float(angle_deg)
            self.record("target_angle_set", name=name, angle_deg=float(angle_deg))
            self.save()

    def rename_target(self, old: str, new: str) -> None:
        new = new.strip()
        if not new:
            raise SessionError("a target name cannot be empty")
        with self.lock:
            if new == old:
                return
            if any(t.name == new for t in self.state.targets):
                raise SessionError(f"a target named {new!r} exists; choose another name")
            self.target(old).name = new
            if self.state.selected == old:
                self.state.selected = new
            self.record("target_renamed", old=old, new=new)
            self.save()

    def delete_target(self, name: str) -> None:
        with self.lock:
            t = self.target(name)
            self.state.targets.remove(t)
            if self.state.selected == name:
                self.state.selected = self.state.targets[-1].name if self.state.targets else None
            self.record("target_deleted", name=name)
            self.save()

    def select(self, name: str | None) -> None:
        with self.lock:
            if name is not None:
                self.target(name)
            self.state.selected = name
            self.save()

    def update(self, kind: str, **data: Any) -> None:
        """Record an event and save the state after the caller changed it under `lock`."""
        with self.lock:
            self.record(kind, **data)
            self.save()


def _lock_folder(folder: Path):
    """Hold an exclusive lock on the folder for this process: two servers writing one
    session would interleave its state."""

    f = open(folder / ".lock", "a+")
    try:
        fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        f.close()
        raise SessionError(f"session {folder} is open in another stimnav server; stop it or give another --session") from None
    return f


def read_state(path: Path) -> SessionState:
    return read_versioned_json(path, SessionState, SESSION_FORMAT_VERSION, SessionError, what="session format",
                               fix="restore it or use another --session")


def _finite3(p, what: str) -> list[float]:
    a = np.asarray(p, float).reshape(-1)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise SessionError(f"{what} must be three finite numbers (x, y, z mm)")
    return [float(x) for x in a]


