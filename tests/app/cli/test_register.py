"""`stimnav register`: JSON against a constructed truth and Localite; every bad input exits 2."""

from __future__ import annotations

import json

import numpy as np
import pytest

from stimnav.planning.subject.model import load_subject
from stimnav.registration import frames
from tests.conftest import DATA, assert_one_line_error, run_cli

TRUTH = frames.make_pose(frames.axis_angle([0.3, -1.0, 0.5], 2.1), [120.0, -340.0, 910.0])  # image_from_tracker


def write(path, header, rows):
    path.write_text(header + "\n" + "".join(",".join(map(str, r)) + "\n" for r in rows))
    return path


def landmark_files(tmp_path, noise=0.0, seed=0):
    lm = load_subject("colin27").landmarks
    names = list(lm)
    img = np.array([lm[n] for n in names])
    trk = frames.apply(frames.invert(TRUTH), img) + np.random.default_rng(seed).normal(scale=noise, size=img.shape)
    image = write(tmp_path / "image.csv", "name,x,y,z", [[n, *p] for n, p in zip(names, img)])
    tracker = write(tmp_path / "tracker.csv", "name,x,y,z", [[n, *p] for n, p in zip(names, trk)])
    return image, tracker, names, img, trk


def test_json_recovers_the_truth(tmp_path):
    image, tracker, names, img, _ = landmark_files(tmp_path)
    targets = write(tmp_path / "targets.csv", "name,x,y,z", [["m1", -37, -21, 58], ["centre", *img.mean(0)]])
    r = run_cli("register", "--image", image, "--tracker", tracker, "--targets", targets, "--json")
    assert r.returncode == 0, r.stderr
    d = r.json()
    assert np.abs(np.array(d["image_from_tracker"]) - TRUTH).max() < 1e-9
    assert d["fre_mm"] < 1e-9 and set(d["residuals_mm"]) == set(names)
    # at the landmark centroid eq. 46 gives FLE / sqrt(N)
    assert d["tre_mm"]["centre"] == pytest.approx(2.0 / np.sqrt(len(names)))
    assert d["tre_mm"]["m1"] > d["tre_mm"]["centre"]
    r3 = run_cli("register", "--image", image, "--tracker", tracker, "--targets", targets, "--fle-mm", "3", "--json")
    assert r3.json()["tre_mm"]["m1"] == pytest.approx(1.5 * d["tre_mm"]["m1"])


def test_text_output_reports_residuals(tmp_path):
    image, tracker, *_ = landmark_files(tmp_path, noise=1.0)
    # a spreadsheet's byte-order mark and upper-case header are fine
    tracker.write_text("\ufeff" + tracker.read_text().replace("name,x,y,z", "Name,X,Y,Z"), encoding="utf-8")
    r = run_cli("register", "--image", image, "--tracker", tracker)
    assert r.returncode == 0, r.stderr
    assert "FRE" in r.stdout and "nasion" in r.stdout and "image_from_tracker" in r.stdout


def test_localite_through_the_cli(tmp_path):
    d = json.loads((DATA / "localite_registration_reference.json").read_text())
    image = write(tmp_path / "i.csv", "name,x,y,z", [[n, *p] for n, p in zip(d["names"], d["planned_MRI_BaseMarker"])])
    tracker = write(tmp_path / "t.csv", "name,x,y,z", [[n, *p] for n, p in zip(d["names"], d["sampled_instrument_MixMarker"])])
    r = run_cli("register", "--image", image, "--tracker", tracker, "--json")
    assert r.returncode == 0, r.stderr
    out = r.json()
    assert [round(out["residuals_mm"][n], 2) for n in d["names"]] == d["localite_reported_landmark_residuals_mm"]
    assert round(out["fre_mm"], 2) == d["localite_reported_landmark_RMS_mm"]
    assert any("collinear" in w for w in out["warnings"])  # eyes + nasion: nearly on a line


@pytest.mark.slow
def test_head_points_refine(tmp_path):
    image, tracker, *_ = landmark_files(tmp_path, noise=1.5, seed=3)
    skin = load_subject("colin27").skin
    rng = np.random.default_rng(4)
    on_skin = skin.vertices[skin.vertices[:, 2] > -25]
    on_skin = on_skin[rng.choice(len(on_skin), 60, replace=False)]
    pts = frames.apply(frames.invert(TRUTH), on_skin) + rng.normal(scale=0.5, size=on_skin.shape)
    head = write(tmp_path / "head.csv", "x,y,z", pts.tolist())
    targets = write(tmp_path / "targets.csv", "name,x,y,z", [["m1", -37, -21, 58]])
    r = run_cli("register", "--image", image, "--tracker", tracker, "--head-points", head,
                "--subject", "colin27", "--targets", targets, "--json")
    assert r.returncode == 0, r.stderr
    d = r.json()
    ref = d["refined"]
    assert ref["surface_rms_after_mm"] < ref["surface_rms_before_mm"]
    m1_tracker = frames.apply(frames.invert(TRUTH), [-37, -21, 58])
    before = frames.displacement_at(TRUTH, np.array(d["image_from_tracker"]), m1_tracker)
    after = frames.displacement_at(TRUTH, np.array(ref["image_from_tracker"]), m1_tracker)
    assert after < before and after < 1.5
    assert ref["change_mm"] > 0 and ref["change_deg"] > 0 and "surface_tre_mm" in ref
    # named head points work too
    named = write(tmp_path / "named.csv", "name,x,y,z", [[f"s{i}", *p] for i, p in enumerate(pts)])
    r2 = run_cli("register", "--image", image, "--tracker", tracker, "--head-points", named,
                 "--subject", "colin27", "--json")
    assert r2.returncode == 0, r2.stderr
    assert np.allclose(r2.json()["refined"]["image_from_tracker"], ref["image_from_tracker"])


@pytest.mark.slow
def test_head_points_joint_with_the_landmarks(tmp_path):
    """--joint: the landmarks and the head points in one weighted fit, as the Python API does."""
    from stimnav.registration.digitisation import protocol_points
    from stimnav.registration.surface import refine_on_surface

    subject = load_subject("colin27")
    rng = np.random.default_rng(8)
    names = ["rpa", "nasion", "lpa"]  # tracker file in another order than the image file
    img = np.array([subject.landmarks[n] for n in names])
    trk = frames.apply(frames.invert(TRUTH), img) + rng.normal(scale=2 / np.sqrt(3), size=img.shape)
    image = write(tmp_path / "image.csv", "name,x,y,z", [[n, *p] for n, p in zip(names[::-1], img[::-1])])
    tracker = write(tmp_path / "tracker.csv", "name,x,y,z", [[n, *p] for n, p in zip(names, trk)])
    pts = frames.apply(frames.invert(TRUTH), protocol_points(subject.skin, subject.landmarks, 40, rng))
    pts += rng.normal(scale=1 / np.sqrt(3), size=pts.shape)
    head = write(tmp_path / "head.csv", "x,y,z", pts.tolist())
    args = ["register", "--image", image, "--tracker", tracker, "--head-points", head, "--subject", "colin27", "--json"]
    plain, joint = run_cli(*args).json(), run_cli(*args, "--joint", "--point-noise-mm", "1.0").json()
    assert not plain["refined"]["joint"] and joint["refined"]["joint"]
    api = refine_on_surface(np.array(joint["image_from_tracker"]), pts, subject.skin, landmarks=(img, trk),
                            fle_mm=2.0, point_noise_mm=1.0)
    assert np.abs(np.array(joint["refined"]["image_from_tracker"]) - api.refined).max() < 1e-9
    assert joint["refined"]["landmark_rms_after_mm"] == pytest.approx(api.landmark_rms_after_mm)
    m1 = frames.apply(frames.invert(TRUTH), [-37, -21, 58])
    err = {k: frames.displacement_at(TRUTH, np.array(v), m1) for k, v in (
        ("landmarks", joint["image_from_tracker"]), ("joint", joint["refined"]["image_from_tracker"]))}
    assert err["joint"] < err["landmarks"]


def _bad_cases(tmp_path):
    image, tracker, names, img, trk = landmark_files(tmp_path, noise=0.5)
    w = lambda name, header, rows: write(tmp_path / name, header, rows)  # noqa: E731
    two = w("two.csv", "name,x,y,z", [[n, *p] for n, p in zip(names[:2], img[:2])])
    two_t = w("two_t.csv", "name,x,y,z", [[n, *p] for n, p in zip(names[:2], trk[:2])])
    nan = w("nan.csv", "name,x,y,z", [[n, *p] for n, p in zip(names, trk)][:-1] + [[names[-1], "nan", 1, 2]])
    dup = w("dup.csv", "name,x,y,z", [[n, *p] for n, p in zip(names, trk)] + [[names[0], 1, 2, 3]])
    renamed = w("renamed.csv", "name,x,y,z", [[n.upper() if n == "lpa" else n, *p] for n, p in zip(names, trk)])
    line = [[f"l{i}", 10.0 * i, 0, 0] for i in range(4)]
    line_i = w("line_i.csv", "name,x,y,z", line)
    line_t = w("line_t.csv", "name,x,y,z", [[n, x + 1, y, z] for n, x, y, z in line])
    near = [[f"l{i}", 30.0 * i, 0.5 * (i % 2), 0] for i in range(4)]
    near_i = w("near_i.csv", "name,x,y,z", near)
    mirror_t = w("mirror.csv", "name,x,y,z", [[n, -p[0], p[1], p[2]] for n, p in zip(names, img)])
    header = w("header.csv", "label,a,b,c", [[n, *p] for n, p in zip(names, trk)])
    text = w("text.csv", "name,x,y,z", [[names[0], "one", 2, 3]] + [[n, *p] for n, p in zip(names[1:], trk[1:])])
    short = w("short.csv", "name,x,y,z", [[names[0], 1, 2]])
    empty = tmp_path / "empty.csv"
    empty.write_text("")
    head_few = w("few.csv", "x,y,z", [[0, 0, 100]] * 3)
    far_pts = w("far.csv", "x,y,z", (frames.apply(frames.invert(TRUTH), load_subject("colin27").skin.vertices[::400]) + [0, 0, 30]).tolist())
    # a sphere the size of a head where the head is: a head shape that fits no pose on colin27
    sph = np.random.default_rng(0).normal(size=(80, 3))
    sph = 85.0 * sph / np.linalg.norm(sph, axis=1, keepdims=True)
    sph = sph[sph[:, 2] > -20] + load_subject("colin27").skin.vertices.mean(axis=0)
    sphere_pts = w("sphere.csv", "x,y,z", frames.apply(frames.invert(TRUTH), sph).tolist())
    (tmp_path / "head.xyz").write_text("1 2 3\n")
    base = ["register", "--image", image, "--tracker"]
    return [
        (base + [tracker, "--fle-mm", "-1"], ["fle"]),
        (base + [tracker, "--fle-mm", "abc"], ["fle"]),
        (["register", "--image", two, "--tracker", two_t], ["at least 3"]),
        (base + [nan], ["nan", names[-1], "tracker"]),
        (base + [dup], ["more than once", names[0]]),
        (base + [renamed], ["do not match", "only in the image set: lpa", "only in the tracker set: LPA"]),
        (["register", "--image", line_i, "--tracker", line_t], ["collinear", "spread ratio"]),
        (["register", "--image", near_i, "--tracker", near_i], ["collinear", "predicted TRE"]),
        (base + [mirror_t], ["mirror"]),
        (base + [header], ["header"]),
        (base + [text], ["line 2", "number"]),
        (base + [short], ["columns"]),
        (base + [empty], ["empty"]),
        (base + [tmp_path / "missing.csv"], ["missing.csv"]),
        (base + [tracker, "--head-points", head_few], ["--subject"]),
        (base + [tracker, "--subject", "colin27"], ["--head-points"]),
        (base + [tracker, "--head-points", head_few, "--subject", "colin27"], ["at least 6"]),
        (base + [tracker, "--head-points", far_pts, "--subject", "colin27", "--on-exceed", "raise"], ["beyond the bound"]),
        (base + [tracker, "--head-points", sphere_pts, "--subject", "colin27"], ["fit no pose", "wrong subject"]),
        (base + [tracker, "--head-points", far_pts, "--subject", "colin27", "--use-landmarks", "chin"], ["chin", "not touched"]),
        (base + [tracker, "--head-points", tmp_path / "head.xyz", "--subject", "colin27"], ["format"]),
        (base + [tracker, "--head-points", head_few, "--subject", "no_such_subject"], ["no_such_subject"]),
        (base + [tracker, "--targets", dup], ["twice"]),
        (base + [tracker, "--max-change-mm", "0"], ["--max-change-mm"]),
        (base + [tracker, "--joint"], ["--joint", "--head-points"]),
        (base + [tracker, "--head-points", far_pts, "--subject", "colin27", "--joint", "--point-noise-mm", "0"],
         ["--point-noise-mm"]),
    ]


@pytest.mark.slow
def test_every_bad_input_exits_2_with_one_line(tmp_path):
    for args, words in _bad_cases(tmp_path):
        r = run_cli(*args)
        try:
            assert_one_line_error(r, *words)
        except AssertionError as e:
            raise AssertionError(f"{[str(a) for a in args]}: {e}") from None
