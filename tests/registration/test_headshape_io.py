"""Head-shape files written by hand from the formats' descriptions (registration.headshape_io),
and `stimnav register` reporting the hair lift and the landmark diagnosis."""

from __future__ import annotations

import numpy as np
import pytest

from benchmarks._real_heads import LANDMARKS, colin27, trial, tre
from stimnav.registration import frames
from stimnav.registration.digitisation_model import DigitisationModel
from stimnav.registration.headshape_io import HeadShapeFileError, read_head_shape
from tests.conftest import assert_one_line_error, run_cli


def test_polhemus_pos_in_cm(tmp_path):
    f = tmp_path / "subject.pos"
    f.write_text("5\n1 1.0 2.0 3.0\n2 -1.5 0.5 8.25\nnasion 9.1 0.0 0.2\nleft 0.0 7.0 0.1\nright 0.0 -7.0 0.1\n")
    h = read_head_shape(f)
    assert np.allclose(h.points_mm, [[10, 20, 30], [-15, 5, 82.5]])
    assert np.allclose(h.fiducials_mm["nasion"], [91, 0, 2]) and set(h.fiducials_mm) == {"nasion", "lpa", "rpa"}
    (tmp_path / "short.pos").write_text("9\n1 1 2 3\n")
    with pytest.raises(HeadShapeFileError, match="says 9 points"):
        read_head_shape(tmp_path / "short.pos")


def test_isotrak_hsp_and_elp_in_metres(tmp_path):
    hsp = tmp_path / "head.hsp"
    hsp.write_text("3	200\n//Shape file\n//Minor revision number\n2\n//Subject Name\n%N	Name\n"
                   "//No of rows, no of columns; position of digitized points\n3	3\n"
                   "%F	0.0905	0.0000	-0.0010\n%F	-0.0005	0.0720	0.0000\n%F	0.0005	-0.0720	0.0000\n"
                   "0.0100	0.0200	0.0800\n-0.0300	0.0500	0.0700\n0.0400	-0.0600	0.0650\n")
    h = read_head_shape(hsp)
    # "%N Name" above is the header's subject name: the line after it is no coordinate, so no
    # electrode; "3 200", "2" and "3 3" are format code, revision and counts
    assert len(h.electrodes_mm) == 0 and np.allclose(h.points_mm[:, 2], [80, 70, 65])
    assert np.allclose(h.fiducials_mm["nasion"], [90.5, 0, -1]) and np.allclose(h.fiducials_mm["rpa"], [0.5, -72, 0])
    elp = tmp_path / "sensors.elp"
    elp.write_text("3	2\n//Probe file\n%F	0.09	0.0	0.0\n%F	0.0	0.07	0.0\n%F	0.0	-0.07	0.0\n"
                   "%S	c1000000\n%N	Fp1\n0.085	0.025	0.03\n%S	c1000000\n%N	Fp2\n0.085	-0.025	0.03\n")
    e = read_head_shape(elp, unit="m")
    assert np.allclose(e.electrodes_mm, [[85, 25, 30], [85, -25, 30]]) and len(e.points_mm) == 0
    bad = tmp_path / "bad.hsp"
    bad.write_text("0.01 0.02 oops\n")
    with pytest.raises(HeadShapeFileError, match="line 1: expected three numbers"):
        read_head_shape(bad)


def test_csv_with_operator_hair_marks(tmp_path):
    f = tmp_path / "pts.csv"
    f.write_text("name,x,y,z,on_hair\na,1,2,3,yes\nb,4,5,6,0\nc,7,8,9,1\n")
    h = read_head_shape(f)
    assert h.on_hair.tolist() == [True, False, True] and h.names == ("a", "b", "c")
    (tmp_path / "plain.csv").write_text("x,y,z\n1,2,3\n")
    assert read_head_shape(tmp_path / "plain.csv").on_hair is None
    (tmp_path / "odd.csv").write_text("x,y,z,on_hair\n1,2,3,maybe\n")
    with pytest.raises(HeadShapeFileError, match="on_hair must be"):
        read_head_shape(tmp_path / "odd.csv")


def test_fif_through_mne_or_a_message_without_it(tmp_path):
    f = tmp_path / "raw.fif"
    try:
        import mne
    except ImportError:
        f.write_bytes(b"\x00" * 64)
        with pytest.raises(HeadShapeFileError, match="pip install mne"):
            read_head_shape(f)
        return
    # a digitisation as MNE writes it: fiducials, two EEG electrodes, 50 head points (metres)
    rng = np.random.default_rng(0)
    hsp = rng.normal(size=(50, 3))
    hsp = 0.09 * hsp / np.linalg.norm(hsp, axis=1, keepdims=True)
    ch = {"Fp1": [0.08, 0.03, 0.03], "Fp2": [0.08, -0.03, 0.03]}
    mont = mne.channels.make_dig_montage(ch_pos=ch, nasion=[0.09, 0, 0], lpa=[0, 0.07, 0], rpa=[0, -0.07, 0],
                                         hsp=hsp, coord_frame="head")
    raw = mne.io.RawArray(np.zeros((2, 10)), mne.create_info(list(ch), 100.0, "eeg"), verbose="error")
    raw.set_montage(mont)
    raw.save(f, verbose="error")
    h = read_head_shape(f)
    assert np.abs(h.points_mm - 1000 * hsp).max() < 1e-3
    assert np.allclose(h.electrodes_mm, [[80, 30, 30], [80, -30, 30]], atol=1e-3)
    assert np.allclose(h.fiducials_mm["nasion"], [90, 0, 0], atol=1e-3)
    (tmp_path / "junk.fif").write_bytes(b"\x00" * 64)
    with pytest.raises(HeadShapeFileError, match="not a readable .fif"):
        read_head_shape(tmp_path / "junk.fif")


def _files(tmp_path, d, touched, head, fmt="csv"):
    img = tmp_path / "image.csv"
    img.write_text("name,x,y,z\n" + "".join(f"{k},{','.join(map(str, head.landmarks[k]))}\n" for k in LANDMARKS))
    trk = tmp_path / "tracker.csv"
    trk.write_text("name,x,y,z\n" + "".join(f"{k},{','.join(map(str, touched[k]))}\n" for k in LANDMARKS))
    if fmt == "csv":
        pts = tmp_path / "head.csv"
        pts.write_text("x,y,z\n" + "".join(",".join(map(str, p)) + "\n" for p in d.points_tracker))
    else:  # Polhemus .pos, cm
        pts = tmp_path / "head.pos"
        pts.write_text(f"{len(d.points_tracker)}\n" + "".join(f"{i + 1} {p[0] / 10} {p[1] / 10} {p[2] / 10}\n"
                                                           for i, p in enumerate(d.points_tracker)))
    return img, trk, pts


@pytest.mark.slow
def test_cli_reports_the_lift_and_names_a_moved_landmark(tmp_path):
    head = colin27()
    truth, d, _, touched = trial(head, DigitisationModel(hair_mm=3.0), 7)
    img, trk, pts = _files(tmp_path, d, touched, head, fmt="pos")
    args = ["register", "--image", img, "--tracker", trk, "--head-points", pts, "--subject", "colin27", "--json"]
    r = run_cli(*args)
    assert r.returncode == 0, r.stderr
    out = r.json()
    assert out["diagnosis"] == [] and set(out["refined"]) >= {"lift_mm", "image_from_tracker", "surface_rms_after_mm",
                                                              "change_mm", "change_deg", "outliers", "landmarks_used"}
    assert abs(out["refined"]["lift_mm"] - d.lift_mm[d.on_hair].mean()) < 1.0
    assert rms(tre(truth, np.array(out["refined"]["image_from_tracker"]), head.brain)) < 2.0

    moved = dict(touched)
    moved["rpa"] = moved["rpa"] + [0.0, 0.0, 20.0]
    img, trk, pts = _files(tmp_path, d, moved, head)
    r = run_cli("register", "--image", img, "--tracker", trk, "--head-points", pts, "--subject", "colin27", "--json")
    assert r.returncode == 0, r.stderr  # not a dead end
    diag = r.json()["diagnosis"]
    assert [x["landmark"] for x in diag] == ["rpa"] and 14 < diag[0]["off_mm"] < 26
    assert "right ear landmark" in diag[0]["message"] and "--use-landmarks nasion" in diag[0]["message"]
    alt = run_cli("register", "--image", img, "--tracker", trk, "--head-points", pts, "--subject", "colin27",
                  "--use-landmarks", "nasion", "--json").json()
    assert alt["refined"]["landmarks_used"] == ["nasion"]
    assert rms(tre(truth, np.array(alt["refined"]["image_from_tracker"]), head.brain)) < 2.0
    text = run_cli("register", "--image", img, "--tracker", trk, "--head-points", pts, "--subject", "colin27")
    assert text.returncode == 0 and "diagnosis: the right ear landmark (rpa) is" in text.stdout
    assert "estimated hair lift" in text.stdout


def test_cli_head_point_file_errors(tmp_path):
    head = colin27()
    _, d, _, touched = trial(head, DigitisationModel(), 8)
    img, trk, _ = _files(tmp_path, d, touched, head)
    (tmp_path / "bad.pos").write_text("two\n")
    (tmp_path / "fid.pos").write_text("1\nnasion 9 0 0\n")
    for f, words in ((tmp_path / "bad.pos", ["bad.pos", "number of points"]),
                     (tmp_path / "fid.pos", ["no head points"])):
        assert_one_line_error(run_cli("register", "--image", img, "--tracker", trk, "--head-points", f,
                                      "--subject", "colin27"), *words)


def rms(a) -> float:
    return float(np.sqrt(np.mean(np.square(a))))


def test_transform_helper_is_consistent():
    truth = frames.make_pose(frames.axis_angle([0, 0, 1], 0.3), [1.0, 2.0, 3.0])
    assert tre(truth, truth, np.zeros((2, 3))).max() < 1e-12
