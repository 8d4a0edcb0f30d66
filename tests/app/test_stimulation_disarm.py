"""Closing the stimulation of a subject while a search holds the stimulator's line: the disarm
waits for the line and is in the session's record before the record closes (it ran after the
close and raised in its thread, the disarm request lost from the record)."""

from __future__ import annotations

import json
import threading
from types import SimpleNamespace

from stimnav.app.controllers.stimulation import StimulationController
from stimnav.robots.io.record import SessionRecord


class _Stimulator:
    def __init__(self) -> None:
        self.disarmed_at: list[float] = []

    def disarm(self, t: float) -> None:
        self.disarmed_at.append(t)


class _Supervisor:
    def __init__(self) -> None:
        self.stops: list[str] = []

    def operator_stop(self, t: float, reason: str) -> None:
        self.stops.append(reason)


def _controller(tmp_path):
    """A controller whose device is real to it (not None) and whose session is the record, the
    line's lock, a stimulator and a supervisor; nothing else of an app."""
    refreshed = []
    live = SimpleNamespace(app=SimpleNamespace(stimulator_device=object(), devices=None,
                                               refresh=lambda what: refreshed.append(what)))
    c = StimulationController(live)
    rec = SessionRecord(tmp_path / "session.jsonl")
    sess = SimpleNamespace(t=12.5, stimulator=_Stimulator(), supervisor=_Supervisor())
    c.state = {"seed": 0, "record": rec, "lock": threading.Lock(), "session": sess}
    return c, rec, sess, refreshed


def test_close_waits_for_the_line_and_records_the_disarm(tmp_path):
    c, rec, sess, refreshed = _controller(tmp_path)
    line = c.state["lock"]
    line.acquire()  # a pulse of a search on the line
    closing = threading.Thread(target=c.close)
    closing.start()
    closing.join(0.3)
    assert closing.is_alive() and not rec.closed  # waiting for the line, the record still open
    assert sess.supervisor.stops == ["the subject was closed"]  # the search told to stop at once
    line.release()
    closing.join(10.0)
    assert not closing.is_alive() and rec.closed
    assert sess.stimulator.disarmed_at == [12.5] and refreshed == ["stimulator"]
    kinds = [json.loads(x)["kind"] for x in (tmp_path / "session.jsonl").read_text().splitlines()]
    assert kinds == ["session_start", "stimulator_disarm_request"], kinds  # then closed: nothing after it


def test_a_free_line_disarms_at_once(tmp_path):
    c, rec, sess, _ = _controller(tmp_path)
    assert c.disarm("operator") is None
    assert sess.stimulator.disarmed_at == [12.5]
    c.close()
    kinds = [json.loads(x)["kind"] for x in (tmp_path / "session.jsonl").read_text().splitlines()]
    assert kinds == ["session_start", "stimulator_disarm_request", "stimulator_disarm_request"], kinds


def test_a_close_that_gave_up_waiting_leaves_the_disarm_unrecorded_but_done(tmp_path):
    c, rec, sess, _ = _controller(tmp_path)
    line = c.state["lock"]
    line.acquire()
    c.close(wait_s=0.05)  # the line was not let go in time: the record closes without it
    assert rec.closed and sess.stimulator.disarmed_at == []
    pending = [t for t in threading.enumerate() if t.name == "stimulator-disarm"]
    line.release()
    for t in pending:
        t.join(10.0)
    assert sess.stimulator.disarmed_at == [12.5]  # disarmed all the same, no error in its thread


def test_a_record_closed_while_the_device_disarms_is_no_error(tmp_path):
    """A new session closes the old one's record without the line: a disarm waiting for the line
    may find it closed as it writes (seen in a full run); the device is disarmed all the same."""
    c, rec, sess, refreshed = _controller(tmp_path)
    sess.stimulator.disarm = lambda t: (sess.stimulator.disarmed_at.append(t), rec.close(None))
    c.state["lock"].acquire()
    pending = c.disarm("operator")
    c.state["lock"].release()
    pending.join(10.0)
    assert not pending.is_alive() and sess.stimulator.disarmed_at == [12.5] and refreshed == ["stimulator"]
