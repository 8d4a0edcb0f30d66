"""The session record: every command, measurement, error and supervisor event, appended
as it happens, one JSON object per line.

Each line is {"seq", "t", "wall", "kind", "data"}: `seq` counts from 0 (the header), `t`
is the session clock (simulated or monotonic seconds), `wall` the UNIX time it was
written. Each event goes to the file in a single unbuffered `write()` of the whole line, so
a crash of the process loses nothing already appended and can at worst cut the line being
written; the reader drops such a cut last line and says so. `fsync` decides how much
survives a crash of the machine: "always" (every event), "interval" (default: at most
`fsync_interval_s` old, and at once for the kinds in `sync_kinds`, e.g. supervisor stops)
or "never".

numpy arrays become lists, numpy scalars numbers, enums their values, dataclasses dicts of
their public fields, pydantic models their JSON dump; non-finite floats (NaN, inf) become
null (JSON has no NaN). `dumps` is the one encoder of every JSON line stimnav writes: this
record, the app's session record and the CLI's --json output.
"""

from __future__ import annotations

import dataclasses
import enum
import json
import math
import os
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Iterator, Literal

import numpy as np

FORMAT = "stimnav-session-record"
VERSION = 1


def to_jsonable(obj: Any) -> Any:
    if obj is None or isinstance(obj, (bool, str)):
        return obj
    if isinstance(obj, enum.Enum):
        return to_jsonable(obj.value)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        f = float(obj)
        return f if math.isfinite(f) else None
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, np.ndarray):
        if obj.dtype.kind == "f" and not np.all(np.isfinite(obj)):
            return to_jsonable(obj.astype(object).tolist())
        return obj.tolist()
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_jsonable(getattr(obj, f.name)) for f in dataclasses.fields(obj) if not f.name.startswith("_")}
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple, set, frozenset)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, Path):
        return str(obj)
    if hasattr(obj, "model_dump"):  # a pydantic model (plans, session state)
        return to_jsonable(obj.model_dump(mode="json"))
    raise TypeError(f"cannot record a {type(obj).__name__}: convert it to numbers, strings, lists or dicts")


def dumps(obj: Any, separators: tuple[str, str] = (",", ":")) -> str:
    """`obj` as one line of JSON by `to_jsonable` (NaN and inf as null; a non-finite float
    that slipped through would raise, never write a token JSON does not have)."""
    return json.dumps(to_jsonable(obj), allow_nan=False, separators=separators)


class SessionRecord:
    """Append-only JSON-lines writer. Use as a context manager or call `close()`."""

    def __init__(
        self,
        path: str | os.PathLike,
        *,
        meta: dict | None = None,
        fsync: Literal["always", "interval", "never"] = "interval",
        fsync_interval_s: float = 0.5,
        sync_kinds: Iterable[str] = ("supervisor", "error", "session_end"),
        t0: float = 0.0,
    ) -> None:
        if fsync not in ("always", "interval", "never"):
            raise ValueError(f"fsync = {fsync!r}: use 'always', 'interval' or 'never'")
        self.path = Path(path)
        if self.path.exists():
            raise ValueError(f"record file {self.path} already exists: choose a new path (records are never overwritten)")
        self.fsync = fsync
        self.fsync_interval_s = float(fsync_interval_s)
        self.sync_kinds = frozenset(sync_kinds)
        self._lock = threading.Lock()
        self._fd: int | None = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_APPEND, 0o644)
        self._seq = 0
        self._last_sync = time.monotonic()
        self._unsynced = False
        try:  # make the new file's directory entry durable too
            dfd = os.open(self.path.parent if str(self.path.parent) else ".", os.O_RDONLY)
            try:
                os.fsync(dfd)
            finally:
                os.close(dfd)
        except OSError:
            pass
        self.append("session_start", t0, format=FORMAT, version=VERSION, meta=meta or {})
        self._sync()

    @property
    def closed(self) -> bool:
        return self._fd is None

    def append(self, kind: str, t: float, data: Any = None, **fields: Any) -> int:
        """Write one event now; returns its sequence number. `data` is a dict or a
        dataclass (its public fields); keyword fields are added to it."""
        if not isinstance(kind, str) or not kind:
            raise ValueError("an event needs a kind (a non-empty string such as 'command')")
        payload = to_jsonable(data) if data is not None else {}
        if not isinstance(payload, dict):
            raise TypeError("event data must be a dict or a dataclass")
        payload.update(fields)
        with self._lock:
            if self._fd is None:
                raise ValueError(f"record {self.path} is closed")
            seq = self._seq
            line = dumps({"seq": seq, "t": t, "wall": time.time(), "kind": kind, "data": payload}) + "\n"
            b = line.encode()
            n = os.write(self._fd, b)
            while n < len(b):  # regular files take it all at once; be correct anyway
                n += os.write(self._fd, b[n:])
            self._seq += 1
            self._unsynced = True
            if (self.fsync == "always" or kind in self.sync_kinds
                    or (self.fsync == "interval" and time.monotonic() - self._last_sync >= self.fsync_interval_s)):
                if self.fsync != "never":
                    self._sync()
            return seq

    def _sync(self) -> None:
        if self._fd is not None and self._unsynced:
            os.fsync(self._fd)
            self._unsynced = False
        self._last_sync = time.monotonic()

    # --- typed helpers ------------------------------------------------------------------
    def command(self, cmd) -> int:
        """A robots.control.supervisor.SafeCommand (what reached the joints)."""
        return self.append("command", cmd.t, cmd)

    def measurement(self, m) -> int:
        """A robots.control.tracking.Measurement, at its sample time."""
        return self.append("measurement", m.timestamp, m)

    def supervisor_event(self, ev) -> int:
        """A robots.control.supervisor.SupervisorEvent (pass this method as the supervisor's on_event)."""
        return self.append("supervisor", ev.t, ev)

    def error(self, t: float, **values: Any) -> int:
        """A tool-to-target error, e.g. error(t, position_mm=..., orientation_deg=...)."""
        return self.append("error", t, values)

    def close(self, t: float | None = None) -> None:
        with self._lock:
            fd = self._fd
        if fd is None:
            return
        if t is not None:
            self.append("session_end", t)
        with self._lock:
            self._unsynced = True
            self._sync()
            os.close(fd)
            self._fd = None

    def stopped(self, reason: str, t: float | None = None) -> None:
        """The run ended early (an error, a refusal, ^C): the record says so in its last
        event, `run_stopped`, and closes. A record holding only its header (nothing ran)
        is removed instead, so a refused command leaves no file behind. (A kill -9 cannot
        write: its record then ends without `run_stopped` and without the run's result.)"""
        with self._lock:
            only_header = self._seq <= 1
        if only_header:
            self.close()
            try:
                self.path.unlink()
            except OSError:
                pass
            return
        self.append("run_stopped", t, reason=str(reason).splitlines()[0] if str(reason) else "stopped")
        self.close()

    def __enter__(self) -> "SessionRecord":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@dataclass
class Record:
    entries: list[dict] = field(default_factory=list)
    truncated: bool = False  # the last line was cut (the writer died mid-write)

    @property
    def header(self) -> dict:
        return self.entries[0]

    def kinds(self) -> set[str]:
        return {e["kind"] for e in self.entries}


def read_record(path: str | os.PathLike) -> Record:
    """Read a record, tolerating a cut last line; a damaged line elsewhere is an error."""
    raw = Path(path).read_bytes()
    lines = raw.split(b"\n")
    ends_clean = raw.endswith(b"\n") or not raw
    if ends_clean:
        lines = lines[:-1]
    rec = Record()
    for i, line in enumerate(lines):
        last = i == len(lines) - 1
        try:
            e = json.loads(line)
            if not isinstance(e, dict) or not {"seq", "t", "kind", "data"} <= e.keys():
                raise ValueError("not an event")
        except ValueError:
            if last:
                rec.truncated = True
                break
            raise ValueError(f"{path}: line {i + 1} is damaged (not a record event); the record is corrupt") from None
        rec.entries.append(e)
    if not rec.entries or rec.entries[0]["kind"] != "session_start" or rec.entries[0]["data"].get("format") != FORMAT:
        raise ValueError(f"{path} is not a stimnav session record (no session_start header)")
    for i, e in enumerate(rec.entries):
        if e["seq"] != i:
            raise ValueError(f"{path}: event {i} has seq {e['seq']}: events are missing or out of order")
    return rec


def replay(path: str | os.PathLike, kinds: str | Iterable[str] | None = None,
           since: float | None = None, until: float | None = None) -> Iterator[dict]:
    """The events in the order they were written, optionally only some kinds and a time span."""
    want = None if kinds is None else ({kinds} if isinstance(kinds, str) else set(kinds))
    for e in read_record(path).entries:
        if want is not None and e["kind"] not in want:
            continue
        t = e["t"]
        if since is not None and (t is None or t < since):
            continue
        if until is not None and (t is None or t > until):
            continue
        yield e
