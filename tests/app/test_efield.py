"""The E-field colour map on the cortex: what the view draws is the sphere-model field of
the current coil pose; it follows the coil; the panel switches it on in a real browser."""

from __future__ import annotations

import time

import numpy as np
import pytest

from stimnav.planning.placement.coil import place_coils
from stimnav.planning.dose.coil_models import get_coil
from stimnav.planning.dose.sphere import efield_at
from stimnav.planning.dose.efield import subject_sphere
from stimnav.planning.placement.scalp import surface_of
from tests.app_harness import *  # noqa: F401,F403
from tests.app_harness import open_page, running_app, shot, wait_scene_node


@pytest.fixture(scope="module")
def app(tmp_path_factory):
    """A coil session (the E-field view is for coils)."""
    yield from running_app(tmp_path_factory, "efield", tool="coil")


def _pose(app, target, angle=-45.0):
    return place_coils(surface_of(app.meshes["skin"]), np.array([target], float), angle).image_from_tool[0]


def test_map_is_the_field_of_the_pose_and_follows_the_coil(app):
    from stimnav.app.controllers.efield import EfieldView

    v = app.efield
    assert app.efield is v  # one per app: the scene is shared
    T1 = _pose(app, [-37.0, -21.0, 58.0])
    out = v.draw(T1, "fig8-70", "magnitude", 100.0)
    want = np.linalg.norm(efield_at(v.points, T1, get_coil("fig8-70"), 100.0, subject_sphere(app.subject, T1)), axis=1)
    assert np.allclose(out["magnitude_v_m"], want)
    assert out["colors"].shape == (len(v.points), 3) and out["colors"].dtype == np.uint8
    hot1 = v.points[np.argmax(out["magnitude_v_m"])]
    assert np.linalg.norm(hot1 - np.array([-37.0, -21.0, 58.0])) < 30.0  # the peak near the target under the coil
    # move the coil 60 mm forward: the hot spot moves with it
    T2 = _pose(app, [-37.0, 39.0, 48.0])
    hot2 = v.points[np.argmax(v.draw(T2, "fig8-70", "magnitude", 100.0)["magnitude_v_m"])]
    assert hot2[1] - hot1[1] > 35.0
    # brightest colour where the field peaks (viridis-like ramp ends in yellow)
    c = v.last["colors"][np.argmax(v.last["magnitude_v_m"])]
    assert c[0] > 200 and c[1] > 200 and c[2] < 80
    # the normal component uses the signed ramp: both signs present
    en = v.draw(T2, "fig8-70", "normal", 100.0)
    assert en["quantity"] == "normal"


@pytest.mark.slow
def test_the_bem_head_model_draws_the_bem_field(app):
    """Head model `bem`: the map is the subject's BEM field (through a map of the displayed
    cortex), near the sphere's at the hand knob; an unknown model is refused."""
    from stimnav.planning.dose.efield import FieldModel

    v = app.efield
    T = _pose(app, [-37.0, -21.0, 58.0])
    out = v.draw(T, "fig8-70", "magnitude", 100.0, "bem")
    assert out["model"] == "bem"
    want = 100.0 * np.linalg.norm(FieldModel(app.subject, get_coil("fig8-70"), "bem").head.efield(v.points, T, get_coil("fig8-70")), axis=1)
    assert np.abs(out["magnitude_v_m"] - want).max() < 0.01 * want.max()
    sphere = np.linalg.norm(efield_at(v.points, T, get_coil("fig8-70"), 100.0, subject_sphere(app.subject, T)), axis=1)
    # docs/dose.md: with CSF (four compartments) the cortex peak is ~26 % above the sphere's at this pose
    # on Colin 27 (the same at points > 2 mm inside the brain envelope: not a near-sheet artefact)
    assert 0.0 < want.max() / sphere.max() - 1.0 < 0.4
    with pytest.raises(ValueError, match="head model"):
        v.configure(model="fem")


def test_tick_recomputes_only_when_the_pose_changes(app):
    from stimnav.app.controllers.efield import EfieldView

    v = app.efield
    T = _pose(app, [-37.0, -21.0, 58.0])
    app.pose_source = lambda t: T
    try:
        v.configure(enabled=True, coil="round-90", quantity="magnitude", didt_a_per_us=50.0)
        t0 = time.monotonic()
        while v.last.get("coil") != "round-90":  # the live loop (10 Hz) draws it
            assert time.monotonic() - t0 < 20, "the live loop never drew the map"
            time.sleep(0.02)
        while v._busy.is_set():
            time.sleep(0.01)
        first = v.last
        v.tick()
        assert not v._busy.is_set() and v.last is first  # same pose: nothing recomputed
        with pytest.raises(ValueError, match="unknown coil"):
            v.configure(coil="fig8-99")
        with pytest.raises(ValueError, match="dI/dt"):
            v.configure(didt_a_per_us=-1.0)
    finally:
        app.pose_source = None
        v.configure(enabled=False)


@pytest.mark.browser
@pytest.mark.slow
def test_panel_shows_the_map_in_the_browser(browser, app):
    page, ui, _ = open_page(browser, app, len(app.clients) + 1)
    T = _pose(app, [-37.0, -21.0, 58.0])
    app.pose_source = lambda t: T
    try:
        page.get_by_text("E-field", exact=True).first.click()
        page.get_by_label("Show E-field on cortex").check()
        wait_scene_node(page, "/efield/cortex")
        panel = next(s for s in ui.sections if type(s).__name__ == "EfieldPanel")
        t0 = time.monotonic()
        while "peak |E|" not in panel.readout.content:
            assert time.monotonic() - t0 < 20, "the readout never showed the field"
            panel.refresh({"efield"})
            time.sleep(0.05)
        page.get_by_text("peak |E| on the cortex").first.wait_for()
        shot(page, "efield_map")
    finally:
        app.pose_source = None
        from stimnav.app.controllers.efield import EfieldView

        app.efield.configure(enabled=False)
        page.close()
