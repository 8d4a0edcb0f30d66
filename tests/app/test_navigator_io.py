"""The Import / Export panel's work without a browser: a real Localite file becomes the
session's targets and plan; a bad file is refused and changes nothing; the plan downloads
in each navigator's format and reads back to the same poses."""

from __future__ import annotations

import numpy as np
import pytest

from stimnav.app.navigator_io import EXPORT_NAMES, import_navigator_file, navigator_file
from stimnav.app.server import AppConfig, StimnavApp
from stimnav.app.uploads import UploadError
from stimnav.planning.plan.formats import read_file
from tests.conftest import reference

LOC = ("nnav", "localite", "Session_20120925103137328")


@pytest.fixture(scope="module")
def app(tmp_path_factory):
    a = StimnavApp(AppConfig(port=0, tool="coil", session_dir=tmp_path_factory.mktemp("nav") / "session"))
    yield a
    a.stop()
    assert a.internal_errors == [], a.internal_errors


def test_import_a_localite_file_into_the_session(app):
    src = reference(*LOC, "InstrumentMarkers", "RAS_InstrumentMarker20170316160859032.xml")
    s = import_navigator_file(app, src.name, src.read_bytes())
    assert (s["kind"], s["targets"], s["flagged"]) == ("localite-instrument-markers", 6, 0)
    st = app.session.state
    assert [t.name for t in st.targets] == ["M0", "M+45", "M-45", "P0", "P-45", "P+45"]
    want = np.array([p.image_from_tool for p in read_file(src).poses])
    got = app.plan.plan.pose_matrices()
    assert np.abs(got[:, :3, 3] - want[:, :3, 3]).max() < 1e-9
    assert (app.session.folder / "imports" / src.name).read_bytes() == src.read_bytes()
    assert any(e["kind"] == "navigator_imported" for e in app.session.records())


def test_a_bad_file_is_refused_and_changes_nothing(app):
    before = app.session.state.model_dump()
    with pytest.raises(UploadError, match="Brainsight's own volume coordinates"):
        src = reference("nnav", "brainsight", "niiImage_brainsightcoord.txt")
        import_navigator_file(app, src.name, src.read_bytes())
    with pytest.raises(UploadError, match="truncated"):
        import_navigator_file(app, "cut.xml", reference(*LOC, "InstrumentMarkers", "RAS_InstrumentMarker20170316160859032.xml").read_bytes()[:900])
    assert app.session.state.model_dump() == before
    assert not (app.session.folder / "imports" / "cut.xml").exists()


@pytest.mark.parametrize("fmt", sorted(EXPORT_NAMES))
def test_download_in_each_format_reads_back(app, fmt, tmp_path):
    if app.plan.plan is None:
        test_import_a_localite_file_into_the_session(app)
    name, data = navigator_file(app, fmt)
    f = tmp_path / name
    f.write_bytes(data)
    res = read_file(f)
    got = np.array([p.image_from_tool for p in res.poses] + [s.image_from_tool for s in res.tracked_samples()])
    assert np.abs(got - app.plan.plan.pose_matrices()).max() < 1e-9


def test_a_transducer_session_refuses_coil_poses(tmp_path):
    a = StimnavApp(AppConfig(port=0, tool="transducer", session_dir=tmp_path / "session"))
    try:
        src = reference(*LOC, "InstrumentMarkers", "RAS_InstrumentMarker20170316160859032.xml")
        with pytest.raises(UploadError, match="coil.*transducer"):
            import_navigator_file(a, src.name, src.read_bytes())
        assert a.session.state.targets == [] and a.session.state.plan is None
    finally:
        a.stop()
