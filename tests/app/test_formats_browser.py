"""The Import / Export panel for other navigators in a real browser: upload a real Localite
file, see its markers become the session's targets, download the plan for Brainsight."""

from __future__ import annotations

import numpy as np
import pytest

from stimnav.planning.plan.formats import read_file
from tests.app_harness import browser, open_page, running_app, select_option, upload, wait_notification  # noqa: F401
from tests.conftest import reference

pytestmark = pytest.mark.browser


@pytest.fixture(scope="module")
def app(tmp_path_factory):
    yield from running_app(tmp_path_factory, "formats", tool="coil")  # navigators' files hold coil poses


def test_import_localite_and_download_brainsight(app, browser):
    src = reference("nnav", "localite", "Session_20120925103137328", "InstrumentMarkers",
                    "RAS_InstrumentMarker20170316160859032.xml")
    page, ui, _ = open_page(browser, app, 1)
    page.get_by_text("Import / Export: other navigators", exact=True).first.click()
    upload(page, "Import a navigator file", src.name, src.read_bytes())
    wait_notification(page, "Navigator file imported")
    assert [t.name for t in app.session.state.targets] == ["M0", "M+45", "M-45", "P0", "P-45", "P+45"]
    select_option(page, "Format", "Brainsight targets (.txt)")
    with page.expect_download() as dl:
        page.get_by_role("button", name="Download the plan in this format").click()
    res = read_file(dl.value.path())
    assert res.kind == "brainsight" and [p.name for p in res.poses] == [t.name for t in app.session.state.targets]
    want = np.array([p.image_from_tool for p in read_file(src).poses])
    got = np.array([p.image_from_tool for p in res.poses])
    assert np.abs(got[:, :3, 3] - want[:, :3, 3]).max() < 1e-9
    page.close()
