"""Session state: autosave, resume after a restart, the append-only record, bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest

from stimnav.app.controllers.control import Control, ControlError
from stimnav.app.session import RECORD_FILE, SESSION_FILE, Session, SessionError


def test_targets_autosave_and_resume(tmp_path):
    s = Session.open(tmp_path / "s", "colin27", "kim2016", "transducer")
    assert not s.resumed
    t = s.add_target([10.0, 20.0, 30.0], "cortex")
    s.set_entry(t.name, [10.0, 20.0, 90.0])
    s.set_angle(t.name, 45.0)
    s.add_target([-10.0, 0.0, 60.0], "skin", name="M1")
    s.rename_target("M1", "left M1")
    s.close()
    # The file on disk is the state, without the process: a restart resumes it.
    disk = json.loads((tmp_path / "s" / SESSION_FILE).read_text())
    assert [d["name"] for d in disk["targets"]] == ["T1", "left M1"]
    r = Session.open(tmp_path / "s", "colin27", "kim2016", "transducer")
    assert r.resumed
    t1 = r.target("T1")
    assert t1.entry_mm == [10.0, 20.0, 90.0] and t1.angle_deg == 45.0
    assert r.state.selected == "left M1"
    kinds = [e["kind"] for e in r.records()]
    assert kinds[:3] == ["session_started", "target_added", "target_entry_set"]
    assert kinds[-1] == "session_resumed"
    seqs = [e["seq"] for e in r.records()]
    assert seqs == list(range(1, len(seqs) + 1))


def test_record_is_append_only(tmp_path):
    s = Session.open(tmp_path, "colin27", "kim2016", "transducer")
    s.add_target([0.0, 0.0, 50.0], "cortex")
    before = (tmp_path / RECORD_FILE).read_bytes()
    s.delete_target("T1")
    after = (tmp_path / RECORD_FILE).read_bytes()
    assert after.startswith(before) and len(after) > len(before)
    assert s.state.targets == [] and s.state.selected is None


def test_bad_input_names_the_problem(tmp_path):
    s = Session.open(tmp_path / "a", "colin27", "kim2016", "transducer")
    with pytest.raises(SessionError, match="finite"):
        s.add_target([np.nan, 0, 0], "cortex")
    s.add_target([0.0, 0.0, 50.0], "cortex")
    with pytest.raises(SessionError, match="exists"):
        s.add_target([1.0, 0.0, 50.0], "cortex", name="T1")
    with pytest.raises(SessionError, match="1 mm"):
        s.set_entry("T1", [0.0, 0.0, 50.2])
    with pytest.raises(SessionError, match="no target"):
        s.delete_target("nope")
    s.close()
    # Another subject's session folder is refused, not silently mixed.
    with pytest.raises(SessionError, match="subject 'colin27'"):
        Session.open(tmp_path / "a", "fsaverage", "kim2016", "transducer")
    (tmp_path / "b").mkdir()
    (tmp_path / "b" / SESSION_FILE).write_text("{not json")
    with pytest.raises(SessionError, match="not valid JSON"):
        Session.open(tmp_path / "b", "colin27", "kim2016", "transducer")


def test_control_one_holder_at_a_time():
    c = Control()
    assert c.take(1) and c.holds(1)
    assert not c.take(2)
    with pytest.raises(ControlError):
        c.require(2)
    c.require(1)
    assert not c.release(2) and c.release(1)
    assert c.take(2)
