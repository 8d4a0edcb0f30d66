"""The Registration panel's head-shape workflow without a browser (issue 19): points marked
"on hair", their colours, the lift, and a disagreeing landmark named with the nasion-only
alternative. Ground truth is the simulated room's."""

from __future__ import annotations

import numpy as np
import pytest

from tests.app_harness import running_app


@pytest.fixture(scope="module")
def app(tmp_path_factory):
    yield from running_app(tmp_path_factory, "hair")


def true_error_mm(app) -> float:
    return float(app.room.true_tre_mm(app.registration.image_from_head(), np.array([[-40.0, -20.0, 60.0]]))[0])


def test_marked_points_refine_and_a_moved_landmark_is_named(app):
    ctl = app.registration
    ctl.clear()
    for name in app.subject.landmarks:
        ctl.acquire(name)
    ctl.fit()
    ctl.collect_head_points(40)
    ctl.collect_head_points(20, on_hair=True)
    st = app.session.state.registration
    assert st.head_points_on_hair == [False] * 40 + [True] * 20
    ref = ctl.refine()
    assert st.refined and st.lift_mm is not None and st.lift_mm < 1.5  # the simulated room has no hair
    assert st.diagnosis == [] and "rpa" in st.landmarks_used
    assert ref.rms_after_mm <= ref.rms_before_mm + 1e-9 and true_error_mm(app) < 3.0
    pts, col = ctl.head_points_image()
    assert pts.shape == (60, 3) and col.shape == (60, 3)
    assert np.all(col[40:] == (255, 150, 30)) or np.any(col[40:] == (230, 40, 40))  # marked: orange (or an outlier)
    # the right ear touched 20 mm off: the fit is refined anyway, the ear is named
    st.acquired_head_mm["rpa"] = list(np.asarray(st.acquired_head_mm["rpa"]) + [0.0, 0.0, 20.0])
    ctl.fit()
    ctl.refine()
    assert len(st.diagnosis) == 1 and st.diagnosis[0].startswith("the right ear landmark (rpa) is")
    assert "rpa" not in st.landmarks_used and true_error_mm(app) < 3.0
    ctl.refine("nasion")
    assert st.landmarks_used == ["nasion"] and true_error_mm(app) < 3.0
    kinds = [e["kind"] for e in app.session.records()]
    assert kinds.count("registration_refined") >= 3 and "head_points_collected" in kinds
