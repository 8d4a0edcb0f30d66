"""In the browser: a threshold hunt runs, its samples appear in the table and as pulse markers,
and the motor map's heat map appears on the cortex (issue 18); the hotspot search shows its pulses
and their real time (issue 28)."""

from __future__ import annotations

import pytest

from tests.app_harness import browser, open_page, running_app, shot, wait_notification, wait_scene_node  # noqa: F401

pytestmark = pytest.mark.browser


@pytest.fixture(scope="module")
def app(tmp_path_factory):
    yield from running_app(tmp_path_factory, "stimulation", tool="coil")


def test_threshold_hunt_samples_and_heat_map(app, browser):
    from stimnav.robots.io.record import read_record

    page, ui, _ = open_page(browser, app, 1)
    page.get_by_text("Stimulation (TMS motor)", exact=True).first.click()
    page.get_by_role("button", name="Hunt motor threshold (ML-PEST)").click()
    wait_notification(page, "Resting motor threshold (ML-PEST)", timeout_ms=90000)
    st = app.stimulation.state
    samples = st["session"].stimulator.samples
    assert len(samples) == 20 and all(s.fired for s in samples)
    page.get_by_text("Samples: 20 pulses").first.wait_for()
    last = samples[-1]
    page.get_by_role("cell", name=f"{last.intensity_pct_mso:.0f}", exact=True).first.wait_for()
    wait_scene_node(page, "/stimulation/pulses")
    est = st["rmt"].estimate_pct
    page.get_by_text(f"{est:.1f} % MSO").first.wait_for()
    rec = read_record(st["folder"] / "session.jsonl")
    assert sum(e["kind"] == "pulse" for e in rec.entries) == 20
    shot(page, "stimulation_threshold_hunt")

    page.get_by_role("button", name="Map the muscle").click()
    wait_notification(page, "centre of gravity", timeout_ms=90000)
    wait_scene_node(page, "/stimulation/heatmap")
    assert len(st["session"].stimulator.samples) == 20 + 49
    page.get_by_text("Samples: 69 pulses").first.wait_for()
    assert (st["folder"] / "TriggerMarkers.xml").exists()
    shot(page, "stimulation_heat_map")

    # hand-held: the aiming view's tool on the planned pose fires; 6 mm off, the gate refuses
    from stimnav.app.controllers.aiming import AimingController

    ctl = app.aiming
    plan = st["site"].pose(0.0, 0.0, 0.0)
    ctl.set_plan(plan, st["site"].plane_point(0.0, 0.0))
    ctl.move_hand(plan)
    page.get_by_role("button", name="Fire one pulse (hand-held tool)").click()
    wait_notification(page, "Hand-held pulse 69 fired")
    off = plan.copy()
    off[:3, 3] += 6.0 * plan[:3, 0]
    ctl.move_hand(off)
    page.get_by_role("button", name="Fire one pulse (hand-held tool)").click()
    wait_notification(page, "Hand-held pulse 70 refused: off target")
    s69, s70 = st["session"].stimulator.samples[-2:]
    assert s69.fired and s69.position_error_mm < 2.0 and s69.errors["scalp_mm"] < 2.0
    assert not s70.fired and s70.position_error_mm > 4.0 and s70.response == {}
    kinds = [e["kind"] for e in read_record(st["folder"] / "session.jsonl").entries]
    assert kinds.count("pulse") == 70 and kinds.count("pulse_refused") == 1

    # the hotspot search (issue 28): the Bayesian one, within its budget, its real time shown
    page.get_by_role("button", name="Find hotspot").click()
    wait_notification(page, "Hotspot after", timeout_ms=120000)
    h = st["hotspot"]
    assert h.method == "bayes" and h.pulses <= 60
    page.get_by_text(f"Hotspot after {h.pulses} pulses ({h.pulses * 5.0 / 60:.1f} min at 5 s a pulse").first.wait_for()
    assert len(st["session"].stimulator.fired) == 70 + h.pulses
    page.close()
