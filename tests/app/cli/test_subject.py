"""`stimnav subject info`: the head measurements (issue 29), on a head whose answers are known."""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh

from stimnav.planning.subject.meshio import save_mesh
from stimnav.planning.subject.model import SubjectManifest, write_manifest
from tests.conftest import run_cli

R_MM = 90.0


def _sphere_head(folder, landmarks=True):
    """A spherical head of radius 90 mm, nasion/inion on the y axis, ears on x, vertex on z."""
    folder.mkdir()
    save_mesh(trimesh.creation.icosphere(subdivisions=5, radius=R_MM), folder / "skin.ply")
    lm = {"nasion": [0, R_MM, 0], "inion": [0, -R_MM, 0], "lpa": [-R_MM, 0, 0], "rpa": [R_MM, 0, 0], "vertex": [0, 0, R_MM]}
    write_manifest(folder, SubjectManifest(name="sphere", meshes={"skin": "skin.ply"},
                                           landmarks={k: [float(x) for x in v] for k, v in lm.items()} if landmarks else {}))
    return folder


@pytest.mark.slow
def test_info_reports_nasion_inion_tragus_tragus_and_circumference(tmp_path):
    """On a sphere NI and TT over the vertex are half great circles (pi R) and the 10-20
    circumference through Fpz, T7, Oz and T8 is the small circle 10 % of NI (18 deg) above
    the nasion-inion plane: 2 pi R cos 18 deg."""
    head = _sphere_head(tmp_path / "sphere")
    r = run_cli("subject", "info", head, "--json")
    assert r.returncode == 0, r.stderr
    m = r.json()["head_measurements"]
    assert m["nasion_inion_mm"] == pytest.approx(math.pi * R_MM, rel=0.01)
    assert m["tragus_tragus_mm"] == pytest.approx(math.pi * R_MM, rel=0.01)
    assert m["circumference_mm"] == pytest.approx(2 * math.pi * R_MM * math.cos(math.radians(18.0)), rel=0.01)
    text = run_cli("subject", "info", head).stdout
    assert f"NI {m['nasion_inion_mm']:.0f} mm, TT {m['tragus_tragus_mm']:.0f} mm, HC {m['circumference_mm']:.0f} mm" in text


def test_info_says_why_there_are_no_measurements(tmp_path):
    d = run_cli("subject", "info", _sphere_head(tmp_path / "bare", landmarks=False), "--json").json()["head_measurements"]
    assert d["nasion_inion_mm"] is None and "nasion" in d["note"]
