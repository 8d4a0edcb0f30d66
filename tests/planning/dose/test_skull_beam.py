"""The skull along the ultrasound beam: figures against an independent ray cast through the
same (real, Colin 27 BEM) meshes, closed-form checks on concentric spheres, the
accessibility map, and the plan file (version 2 field, version 1 files still read)."""

from __future__ import annotations

import json

import nibabel as nib
import numpy as np
import pytest
import trimesh
from trimesh.ray.ray_triangle import RayMeshIntersector

from stimnav.planning.plan.schema import load_plan
from stimnav.planning.placement.scalp import surface_of
from stimnav.planning.dose.skull_beam import Media, accessibility_map, skull_crossings
from stimnav.planning.subject.model import load_subject
from stimnav.planning.placement.transducer import TransducerGeometry
from tests.conftest import reference, run_cli


def _gifti(name: str) -> trimesh.Trimesh:
    g = nib.load(reference("colin27", name))
    v = next(d.data for d in g.darrays if d.data.dtype.kind == "f")
    f = next(d.data for d in g.darrays if d.data.dtype.kind in "iu")
    return trimesh.Trimesh(np.asarray(v, float), np.asarray(f, np.int64), process=False)


def _nearest_hit(mesh: trimesh.Trimesh, o: np.ndarray, d: np.ndarray):
    """Pure-numpy triangle intersector (not embree), every hit, nearest in front."""
    loc, ir, it = RayMeshIntersector(mesh).intersects_location(o[None], d[None], multiple_hits=True)
    t = (loc - o) @ d
    k = np.flatnonzero(t > 1e-9)
    j = k[np.argmin(t[k])]
    return loc[j], it[j], t[j]


def _normal_at(mesh: trimesh.Trimesh, p: np.ndarray, tri: int) -> np.ndarray:
    """Angle-weighted vertex normals (each face's unit normal weighted by its corner angle,
    computed here) interpolated by barycentric weights solved here from the corners."""
    f = mesh.faces[tri]
    a, b, c = mesh.vertices[f]
    uv, *_ = np.linalg.lstsq(np.c_[b - a, c - a], p - a, rcond=None)
    w = np.array([1 - uv.sum(), uv[0], uv[1]])
    V, F = mesh.vertices, mesh.faces
    fn = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    fn /= np.linalg.norm(fn, axis=1, keepdims=True)
    vn = np.zeros_like(V)
    for k in range(3):
        e1 = V[F[:, (k + 1) % 3]] - V[F[:, k]]
        e2 = V[F[:, (k + 2) % 3]] - V[F[:, k]]
        ang = np.arccos(np.clip(np.einsum("ij,ij->i", e1, e2) / np.linalg.norm(e1, axis=1) / np.linalg.norm(e2, axis=1), -1, 1))
        np.add.at(vn, F[:, k], fn * ang[:, None])
    vn /= np.linalg.norm(vn, axis=1, keepdims=True)
    n = w @ vn[f]
    return n / np.linalg.norm(n)


@pytest.fixture(scope="module")
def colin():
    s = load_subject("colin27")
    return s, surface_of(s.mesh("outer_skull")), surface_of(s.mesh("inner_skull"))


def test_skull_figures_match_an_independent_ray_cast(colin):
    s, outer, inner = colin
    om, im = _gifti("oskull_2562.surf.gii"), _gifti("iskull_2562.surf.gii")
    rng = np.random.default_rng(7)
    cv = np.asarray(s.cortex.vertices)
    targets = cv[cv[:, 2] > 30][rng.choice(int((cv[:, 2] > 30).sum()), 5, replace=False)]
    dirs = rng.normal(size=(5, 3)) * 0.3 + (targets - [0, -20, 10]) / np.linalg.norm(targets - [0, -20, 10], axis=1, keepdims=True)
    dirs = -dirs / np.linalg.norm(dirs, axis=1, keepdims=True)  # into the head
    cr = skull_crossings(outer, inner, targets, dirs)
    for i in range(5):
        t, d = targets[i], dirs[i]
        ex, it_i, _ = _nearest_hit(im, t, -d)
        en, it_o, _ = _nearest_hit(om, t, -d)
        assert np.allclose(cr.exit_mm[i], ex, atol=1e-6) and np.allclose(cr.entry_mm[i], en, atol=1e-6)
        assert cr.path_mm[i] == pytest.approx(np.linalg.norm(en - ex), abs=1e-6)
        n_o, n_i = _normal_at(om, en, it_o), _normal_at(im, ex, it_i)
        assert cr.incidence_outer_deg[i] == pytest.approx(np.degrees(np.arccos(-d @ n_o)), abs=1e-4)
        assert cr.incidence_inner_deg[i] == pytest.approx(np.degrees(np.arccos(-d @ n_i)), abs=1e-4)
        _, _, thick = _nearest_hit(im, en - 1e-3 * n_o, -n_o)
        assert cr.thickness_mm[i] == pytest.approx(thick + 1e-3, abs=1e-4)
        assert 1.0 < cr.thickness_mm[i] < 15.0 and 0.0 <= cr.transmission_estimate[i] < 1.0
        critical = np.degrees(np.arcsin(1500.0 / 2800.0))
        assert (cr.transmission_estimate[i] == 0.0) == (cr.incidence_outer_deg[i] > critical)


def _shell(r_out=75.0, r_in=70.0):
    o = trimesh.creation.icosphere(subdivisions=6, radius=r_out)
    i = trimesh.creation.icosphere(subdivisions=6, radius=r_in)
    return surface_of(o), surface_of(i)


def test_concentric_spheres_closed_form():
    """Radial beam through a 5 mm shell: 0 deg, 5 mm, and the transmission by hand:
    two interfaces 4 Z1 Z2 / (Z1 + Z2)^2 and exp(-2 alpha L)."""
    outer, inner = _shell()
    m = Media()
    d = np.array([[0.0, 0.0, -1.0]])
    cr = skull_crossings(outer, inner, [[0.0, 0.0, 20.0]], d, frequency_khz=500.0, media=m)
    assert cr.incidence_outer_deg[0] < 0.5 and cr.incidence_inner_deg[0] < 0.5
    assert cr.thickness_mm[0] == pytest.approx(5.0, abs=0.05) and cr.path_mm[0] == pytest.approx(5.0, abs=0.05)
    z1, z2, z3 = m.rho_tissue_kg_m3 * m.c_tissue_m_s, m.rho_bone_kg_m3 * m.c_bone_m_s, m.rho_brain_kg_m3 * m.c_brain_m_s
    alpha = m.alpha_bone_db_cm_at_500khz / (20 * np.log10(np.e)) / 10.0  # Np/mm
    want = 4 * z1 * z2 / (z1 + z2) ** 2 * 4 * z2 * z3 / (z2 + z3) ** 2 * np.exp(-2 * alpha * 5.0)
    assert cr.transmission_estimate[0] == pytest.approx(want, rel=0.01)
    # an oblique beam (off-centre chord): incidence asin(b / R) at each surface, and no
    # longitudinal transmission beyond the critical angle asin(1500 / 2800) = 32.4 deg
    b = 30.0  # chord offset: outer incidence asin(30/75) = 23.6 deg, inner asin(30/70) = 25.4 deg
    cr = skull_crossings(outer, inner, [[b, 0.0, 0.0]], d)
    assert cr.incidence_outer_deg[0] == pytest.approx(np.degrees(np.arcsin(b / 75.0)), abs=0.3)
    assert cr.incidence_inner_deg[0] == pytest.approx(np.degrees(np.arcsin(b / 70.0)), abs=0.3)
    assert cr.path_mm[0] == pytest.approx(np.sqrt(75**2 - b**2) - np.sqrt(70**2 - b**2), abs=0.05)
    assert 0 < cr.transmission_estimate[0] < want
    cr = skull_crossings(outer, inner, [[45.0, 0.0, 0.0]], d)  # asin(45/75) = 36.9 deg
    assert cr.transmission_estimate[0] == 0.0


def test_accessibility_map_prefers_low_incidence():
    """On concentric spheres the radial beam (0 deg) is the best entry; every candidate is
    within reach and the best cost is the minimum."""
    outer, inner = _shell()
    skin = surface_of(trimesh.creation.icosphere(subdivisions=5, radius=80.0))
    t = np.array([0.0, 20.0, 30.0])
    g = TransducerGeometry()
    amap = accessibility_map(skin, outer, inner, t, g.reach_mm("centroid"))
    lo, hi = g.reach_mm("centroid")
    assert np.all((amap.skin_to_target_mm >= lo) & (amap.skin_to_target_mm <= hi))
    assert amap.cost[amap.best] == np.min(amap.cost)
    radial = t / np.linalg.norm(t)
    assert np.degrees(np.arccos(-amap.best_direction @ radial)) < 3.0
    assert np.ptp(amap.cost[np.isfinite(amap.cost)]) > 10.0  # the map discriminates


def test_accessibility_on_colin(colin):
    s, outer, inner = colin
    t = np.array([-37.0, -21.0, 58.0])
    g = TransducerGeometry()
    amap = accessibility_map(surface_of(s.skin), outer, inner, t, g.reach_mm("centroid"))
    fin = np.isfinite(amap.cost)
    assert fin.sum() > 50
    assert amap.cost[amap.best] < 10.0 and amap.cost[amap.best] <= np.percentile(amap.cost[fin], 5)


def test_plan_cli_adds_skull_and_old_files_read(tmp_path):
    csv = tmp_path / "t.csv"
    csv.write_text("name,x,y,z\nm1,-37,-21,58\noccipital,10,-90,10\n")
    out = tmp_path / "plan.json"
    r = run_cli("plan", "--subject", "colin27", "--targets", csv, "--tool", "transducer", "--out", out, "--json")
    assert r.returncode == 0, r.stderr
    d = r.json()
    assert d["version"] == 2
    s = load_subject("colin27")
    outer, inner = surface_of(s.mesh("outer_skull")), surface_of(s.mesh("inner_skull"))
    for p in d["poses"]:
        sk = p["skull"]
        assert set(sk) >= {"thickness_mm", "incidence_outer_deg", "incidence_inner_deg", "path_mm", "transmission_estimate"}
        T = np.array(p["image_from_tool"])
        cr = skull_crossings(outer, inner, [p["target_mm"]], T[None, :3, 2])
        assert sk["path_mm"] == pytest.approx(cr.path_mm[0]) and sk["incidence_outer_deg"] == pytest.approx(cr.incidence_outer_deg[0])
        # the entry lies on the beam axis, between the transducer face and the target
        e = np.array(sk["entry_mm"])
        assert np.linalg.norm(np.cross(e - T[:3, 3], T[:3, 2])) < 1e-6
    # a version-1 file (no skull field) still reads
    raw = json.loads(out.read_text())
    raw["version"] = 1
    for p in raw["poses"]:
        del p["skull"]
    old = tmp_path / "old.json"
    old.write_text(json.dumps(raw))
    plan = load_plan(old)
    assert plan.version == 1 and all(p.skull is None for p in plan.poses)


@pytest.mark.slow
def test_plan_skull_entry_lowers_incidence(tmp_path):
    csv = tmp_path / "t.csv"
    csv.write_text("name,x,y,z\nm1,-37,-21,58\noccipital,10,-90,10\n")
    base = run_cli("plan", "--subject", "colin27", "--targets", csv, "--tool", "transducer", "--json")
    best = run_cli("plan", "--subject", "colin27", "--targets", csv, "--tool", "transducer", "--skull-entry", "--json")
    assert base.returncode == 0 and best.returncode == 0, best.stderr
    g = TransducerGeometry()
    lo, hi = g.reach_mm("centroid")
    for a, b in zip(base.json()["poses"], best.json()["poses"]):
        worst = lambda p: max(p["skull"]["incidence_outer_deg"], p["skull"]["incidence_inner_deg"])  # noqa: E731
        assert worst(b) <= worst(a) + 0.5  # the map's entry is at least as good as skin-normal incidence
        assert lo - 1e-6 <= b["residuals"]["skin_to_target_mm"] <= hi + 1e-6
        assert b["residuals"]["focus_to_target_mm"] < 1e-6
    r = run_cli("plan", "--subject", "colin27", "--targets", csv, "--tool", "coil", "--skull-entry")
    assert r.returncode == 2 and "apply to --tool transducer" in r.stderr
    # the map itself: its best row is the entry the plan used
    out = tmp_path / "map.csv"
    r = run_cli("plan", "--subject", "colin27", "--targets", csv, "--tool", "transducer", "--skull-map", out)
    assert r.returncode == 0, r.stderr
    import csv as _csv

    rows = list(_csv.DictReader(out.open()))
    for p in best.json()["poses"]:
        mine = [r for r in rows if r["target"] == p["target"]]
        b = next(r for r in mine if r["best"] == "1")
        assert len(mine) > 50
        assert float(b["cost_deg"]) == pytest.approx(min(float(r["cost_deg"]) for r in mine if r["cost_deg"]))
        entry = np.array([float(b["entry_x_mm"]), float(b["entry_y_mm"]), float(b["entry_z_mm"])])
        assert np.linalg.norm(entry - np.array(p["contact_mm"])) < 0.5


def test_csv_export_carries_the_skull(colin, tmp_path):
    import csv as _csv

    from stimnav.planning.plan.formats.stimnav_csv import export_csv
    from stimnav.planning.plan.planner import build_plan
    from stimnav.planning.targets.target import Target

    s, outer, inner = colin
    plan = build_plan(s, [Target(name="m1", point_mm=np.array([-37.0, -21.0, 58.0]))], "transducer")
    rows = list(_csv.DictReader(export_csv(plan, tmp_path / "p.csv").open()))
    assert float(rows[0]["skull_path_mm"]) == pytest.approx(plan.poses[0].skull.path_mm)
    assert float(rows[0]["skull_transmission_estimate"]) == pytest.approx(plan.poses[0].skull.transmission_estimate)
