"""`stimnav targets`: the contract of issue 15, run as a user would."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from tests.conftest import assert_one_line_error, reference, run_cli


@pytest.mark.slow
def test_eeg_10_20_json():
    r = run_cli("targets", "--subject", "colin27", "--eeg", "10-20", "--json")
    assert r.returncode == 0, r.stderr
    out = r.json()
    assert len(out["positions"]) == 21 and {"F3", "Cz", "O2", "T7"} <= set(out["positions"])
    assert set(out["cortex"]) == set(out["positions"]) == set(out["depth_mm"])
    f3, c = np.array(out["positions"]["F3"]), np.array(out["cortex"]["F3"])
    assert np.isclose(np.linalg.norm(f3 - c), out["depth_mm"]["F3"])
    assert out["cz_mismatch_mm"] < 0.1
    full = run_cli("targets", "--subject", "colin27", "--eeg", "10-10", "--json").json()
    assert len(full["positions"]) == 77
    assert np.allclose(full["positions"]["F3"], out["positions"]["F3"])


@pytest.mark.slow
def test_mni_json_and_a_pasted_list():
    r = run_cli("targets", "--subject", "colin27", "--mni=-38,44,26", "--json")
    assert r.returncode == 0, r.stderr
    out = r.json()
    for k in ("image_mm", "cortex_mm", "entry_mm", "depth_mm", "axis_depth_mm"):
        assert k in out
    assert np.allclose(out["image_mm"], [-38, 44, 26])
    r = run_cli("targets", "--subject", "colin27", "--mni=-38,44,26; (-37, -21, 58)", "--json")
    assert r.returncode == 0, r.stderr
    two = r.json()["targets"]
    assert [t["name"] for t in two] == ["mni1", "mni2"] and np.allclose(two[1]["image_mm"], [-37, -21, 58])


def test_mni_from_csv(tmp_path):
    p = tmp_path / "mni.csv"
    p.write_text("name,x,y,z\ndlpfc,-38,44,26\nhand,-37,-21,58\n")
    out = run_cli("targets", "--subject", "colin27", "--mni-csv", p, "--json").json()
    assert [t["name"] for t in out["targets"]] == ["dlpfc", "hand"]


@pytest.mark.slow
def test_presets_give_the_point_and_the_measurements():
    out = run_cli("targets", "--subject", "colin27", "--preset", "beam-f3", "--json").json()
    m = out["measurements"]
    for k in ("nasion_inion_mm", "tragus_tragus_mm", "circumference_mm", "x_mm", "y_mm"):
        assert m[k] > 0
    assert out["to_eeg_f3_mm"] < 10 and len(out["entry_mm"]) == 3 and len(out["eeg_f3_mm"]) == 3
    hand = run_cli("targets", "--subject", "colin27", "--preset", "m1-hand", "--anterior-cm", "5", "--json").json()
    assert hand["from"] == "m1-hand" and abs(hand["along_scalp_mm"] - 50) < 1e-6


@pytest.mark.slow
def test_out_csv_plans(tmp_path):
    csv = tmp_path / "targets.csv"
    r = run_cli("targets", "--subject", "colin27", "--position", "F3", "--position", "c3", "--out", csv)
    assert r.returncode == 0, r.stderr
    assert "F3" in r.stdout and "depth_mm" in r.stdout and "wrote" in r.stdout
    plan = run_cli("plan", "--subject", "colin27", "--targets", csv, "--tool", "coil", "--json")
    assert plan.returncode == 0, plan.stderr
    poses = plan.json()["poses"]
    assert [p["target"] for p in poses] == ["F3", "C3"]
    # the coil goes where the 10-10 position is: its contact lies within a few mm of F3
    rows = [line.split(",") for line in csv.read_text().splitlines()]
    assert rows[0] == ["name", "x", "y", "z", "entry_x", "entry_y", "entry_z"]
    f3_scalp = np.array([float(v) for v in rows[1][4:7]])
    T = np.array(poses[0]["image_from_tool"])
    assert np.linalg.norm(T[:3, 3] - f3_scalp) < 8.0


def _no_landmarks(tmp_path):
    from stimnav.assets import SUBJECTS_DIR

    src = SUBJECTS_DIR / "colin27"
    dst = tmp_path / "nolm"
    dst.mkdir()
    man = json.loads((src / "subject.json").read_text())
    for k in ("inion", "lpa"):
        man["landmarks"].pop(k)
    for rel in man["meshes"].values():
        shutil.copy(src / rel, dst / rel)
    man.pop("volume")
    man.pop("notice")
    (dst / "subject.json").write_text(json.dumps(man))
    return dst


@pytest.mark.parametrize(
    "args,words",
    [
        (("--mni", "0,0,200"), ("outside the head",)),
        (("--position", "F11"), ("unknown 10-10 position", "F11")),
        (("--mni", "1,2"), ("three",)),
        ((), ("give one of",)),
        (("--eeg", "10-20", "--mni", "1,2,3"), ("give one of",)),
        (("--preset", "nope"), ("invalid choice",)),
    ],
)
def test_bad_input_is_one_line(args, words):
    assert_one_line_error(run_cli("targets", "--subject", "colin27", *args), *words)


def test_missing_landmarks_is_one_line(tmp_path):
    r = run_cli("targets", "--subject", _no_landmarks(tmp_path), "--eeg", "10-20")
    assert_one_line_error(r, "inion", "lpa", "landmark")


@pytest.mark.slow
def test_a_real_head_without_landmarks_is_one_line(tmp_path):
    """A real T1 built with `subject build --skin-only`: no landmarks found, so no 10-10."""
    t1 = reference("real_heads", "ixi", "IXI015-HH-1258_T1.nii.gz")
    assert run_cli("subject", "build", t1, "--out", tmp_path / "ixi015", "--skin-only").returncode == 0
    r = run_cli("targets", "--subject", tmp_path / "ixi015", "--position", "F3")
    assert_one_line_error(r, "nasion", "inion", "lpa", "rpa")


@pytest.mark.slow
def test_every_point_also_in_mni_on_a_real_head(real_head_builds):
    """`targets --json` gives each point in MNI152 mm through the head's warp (issue 29): the
    10-20 positions placed on a real head (IXI012) land near the published MNI table (Jurcak
    2007: 9 mm median, 22 mm max measured here, the landmark conventions of issue 29 apart)."""
    import csv
    from pathlib import Path

    _, subject = real_head_builds("IXI012-HH-1211")
    out = run_cli("targets", "--subject", subject.folder, "--eeg", "10-20", "--json").json()
    names = list(out["positions"])
    entry = np.array([out["mni"][k]["entry_mm"] for k in names])
    cortex = np.array([out["mni"][k]["cortex_mm"] for k in names])
    assert np.allclose(entry, subject.image_to_mni(np.array([out["positions"][k] for k in names])), atol=1e-3)
    assert np.allclose(cortex, subject.image_to_mni(np.array([out["cortex"][k] for k in names])), atol=1e-3)
    table = Path(__file__).resolve().parents[2] / "data" / "eeg1010_ui_mni_simnibs.csv"
    with table.open() as f:
        ref = {r["name"]: [float(r[k]) for k in ("x_mm", "y_mm", "z_mm")]
               for r in csv.DictReader(ln for ln in f if not ln.startswith("#")) if r["kind"] == "position"}
    miss = np.linalg.norm(entry - np.array([ref[k] for k in names]), axis=1)
    assert np.median(miss) < 12.0 and miss.max() < 30.0, dict(zip(names, miss.round(1)))
    # an MNI target: its given point, and its cortex point back in MNI, a few mm from it
    hand = run_cli("targets", "--subject", subject.folder, "--mni=-37,-21,58", "--json").json()
    assert hand["mni_given_mm"] == [-37.0, -21.0, 58.0]
    assert np.linalg.norm(np.subtract(hand["mni"]["cortex_mm"], [-37, -21, 58])) < 10.0
