"""One target type: the planner's, the app session's and the plan file's targets are one class,
and each file keeps its own on-disk names (the session's `position_mm`/`surface`, the plan's
`point_mm`/`tool`/`notes`)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from stimnav.app.session import SESSION_FILE, Session, SessionState
from stimnav.planning.plan.planner import build_plan
from stimnav.planning.plan.schema import Plan, load_plan, save_plan
from stimnav.planning.subject.model import load_subject
from stimnav.planning.targets.named import preset_target
from stimnav.planning.targets.target import Target


def test_the_session_and_the_plan_hold_the_planners_target():
    assert SessionState.model_fields["targets"].annotation == list[Target]
    assert Plan.model_fields["targets"].annotation == list[Target]


@pytest.mark.slow
def test_a_session_target_plans_and_each_file_keeps_its_names(tmp_path):
    subject = load_subject("colin27")
    hand = preset_target(subject, "m1-hand")
    s = Session.open(tmp_path / "s", "colin27", "zorn2012", "coil")
    t = s.add_target(hand.cortex_mm, "skin", name="hand", entry_mm=hand.entry_mm)
    assert isinstance(t, Target) and t.surface == "skin"
    s.close()
    disk = json.loads((tmp_path / "s" / SESSION_FILE).read_text())
    assert disk["targets"] == [{"name": "hand", "position_mm": t.point_mm, "surface": "skin",
                                "entry_mm": t.entry_mm, "angle_deg": 0.0}]
    # the same object goes to the planner and into the plan file, without the session's field
    plan = build_plan(subject, [t.model_copy(update={"tool": "coil"})], "coil")
    assert plan.targets[0] == t.model_copy(update={"tool": "coil"})
    path = save_plan(plan, tmp_path / "plan.json")
    written = json.loads(path.read_text())["targets"][0]
    assert set(written) == {"name", "point_mm", "entry_mm", "angle_deg", "tool", "notes"}
    assert load_plan(path).targets[0].point_mm == t.point_mm
    # the named site becomes the same target
    assert hand.target().point_mm == t.point_mm and hand.target().entry_mm == t.entry_mm


def test_an_old_session_file_reads_into_the_one_type(tmp_path):
    folder = tmp_path / "old"
    folder.mkdir()
    (folder / SESSION_FILE).write_text(json.dumps({
        "format": "stimnav-session", "version": 1, "subject": "colin27", "robot": "kim2016", "tool": "transducer",
        "targets": [{"name": "T1", "position_mm": [1.0, 2.0, 60.0], "surface": "cortex", "entry_mm": None, "angle_deg": 10.0}],
        "selected": "T1"}))
    s = Session.open(folder, "colin27", "kim2016", "transducer")
    t = s.target("T1")
    assert isinstance(t, Target) and t.point_mm == [1.0, 2.0, 60.0] and t.surface == "cortex" and t.angle_deg == 10.0
    assert np.allclose(t.point, [1.0, 2.0, 60.0])
    s.close()
