"""The boundary-element E-field (issue 26): the exact triangle integral, agreement with the
sphere's closed form on concentric shells (where no conductivity matters), the transfer rows
equal to the direct solve, the per-subject cache, and bad surfaces refused."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from stimnav.planning.dose import bem
from stimnav.planning.dose.bem_head import SIGMA_S_M, BemError, build_head, subject_head
from stimnav.planning.dose.coil_models import get_coil
from stimnav.planning.dose.sphere import Sphere, efield_at
from stimnav.planning.subject.model import SubjectManifest, load_subject, write_manifest
from tests.conftest import assert_one_line_error, run_cli

NO_DECIMATION = {k: 10**9 for k in ("scalp", "outer_skull", "inner_skull", "brain")}
RADII = {"scalp": 94.0, "outer_skull": 88.0, "inner_skull": 82.0, "brain": 80.0}


def _pose(radius_mm=94.0):
    from benchmarks.bench_bem import sphere_pose

    return sphere_pose(radius_mm)


def _errors(E, ref):
    from benchmarks.bench_bem import spheres_errors

    return spheres_errors(E, ref)


def _shells(scalp_sub=2, inner_sub=1, brain_r=80.0):
    return [("scalp", trimesh.creation.icosphere(scalp_sub, RADII["scalp"]), SIGMA_S_M["scalp"]),
            ("outer_skull", trimesh.creation.icosphere(inner_sub, RADII["outer_skull"]), SIGMA_S_M["skull"]),
            ("inner_skull", trimesh.creation.icosphere(inner_sub, RADII["inner_skull"]), SIGMA_S_M["csf"]),
            ("brain", trimesh.creation.icosphere(inner_sub, brain_r), SIGMA_S_M["brain"])]


@pytest.fixture(scope="module")
def coarse_head():
    return build_head(_shells(), NO_DECIMATION)


def test_triangle_integral_equals_fine_quadrature():
    """The closed-form integral of (p - r')/|p - r'|^3 over a triangle, against a 180k-point
    midpoint rule, at a far point and at one 0.5 mm above the triangle."""
    rng = np.random.default_rng(1)
    tri = rng.normal(size=(1, 3, 3)) * 5
    A, B, C = tri[0]
    n = 600
    u, v = np.meshgrid((np.arange(n) + 0.5) / n, (np.arange(n) + 0.5) / n)
    keep = u + v < 1
    q = A + u[keep, None] * (B - A) + v[keep, None] * (C - A)
    area = 0.5 * np.linalg.norm(np.cross(B - A, C - A))
    nrm = np.cross(B - A, C - A) / (2 * area)
    for p in (np.array([4.0, -3.0, 6.0]), tri[0].mean(0) + 0.5 * nrm):
        R = p - q
        brute = (R / np.linalg.norm(R, axis=1)[:, None] ** 3).sum(0) * area / len(q)
        assert np.allclose(bem.triangle_field(p[None], tri)[0], brute, rtol=3e-3, atol=3e-3 * np.abs(brute).max())


def test_near_pairs_are_every_pair_within_reach_even_beside_one_large_triangle():
    """The banded search finds exactly the (point, triangle) pairs closer than NEAR_FACTOR of the
    triangle's size that a brute-force distance table finds, on two surfaces of different
    sizes, one of them with a triangle ten times the others (a decimated neck cap)."""
    fine = trimesh.creation.icosphere(3, radius=90.0)
    v = np.asarray(fine.vertices).copy()
    f = np.asarray(fine.faces)
    v[f[0]] = v[f[0]].mean(0) + 10.0 * (v[f[0]] - v[f[0]].mean(0))  # one large triangle
    coarse = trimesh.creation.icosphere(2, radius=80.0)
    el = bem.elements_from_surfaces([(v, f), (coarse.vertices, coarse.faces)], [0.465, 0.275], [0.0, 0.465])
    rng = np.random.default_rng(0)
    pts = np.vstack([el.centroids_mm, rng.uniform(-100, 100, size=(300, 3))])
    for points, exclude in ((el.centroids_mm, True), (pts, False)):
        pi, ej = bem._near_pairs(points, el, exclude_self=exclude)
        d = np.linalg.norm(points[:, None] - el.centroids_mm[None], axis=2)
        want = d < bem.NEAR_FACTOR * el.size_mm[None]
        if exclude:
            np.fill_diagonal(want, False)
        got = np.zeros_like(want)
        got[pi, ej] = True
        assert len(pi) == want.sum() and np.array_equal(got, want)
        assert want[:, 0].sum() > 10 * np.median(want.sum(0))  # the large triangle reaches far


def test_coarse_shells_follow_the_closed_form(coarse_head):
    """Even 560 triangles give the sphere's field within 8 % of the peak (a sign or jump error
    would be 100 %); the fine-mesh figure (<= 2 %) is the slow test below."""
    coil = get_coil("fig8-70")
    T = _pose()
    pts = trimesh.creation.icosphere(2, 75.0).vertices
    ref = efield_at(pts, T, coil, 1.0, Sphere(np.zeros(3), 82.0), exact=True)
    assert _errors(coarse_head.efield(pts, T, coil), ref)["vec_over_peak"] < 0.08


def test_transfer_rows_equal_the_direct_solve(coarse_head):
    """The shortcut (field operator times the stored factors' inverse, applied to E_p.n) gives what
    solving the system afresh for this pose gives."""
    from stimnav.planning.dose.sphere import coil_dipoles

    coil = get_coil("fig8-70")
    T = _pose()
    pts = np.array([[10.0, 5.0, 70.0], [-20.0, 0.0, 60.0], [0.0, 30.0, 50.0]])
    fast = coarse_head.efield_transfer(coarse_head.transfer(pts), pts, T, coil)
    el = coarse_head.elements
    d, m = coil_dipoles(coil, T)
    b = 2 * el.kappa * np.einsum("ij,ij->i", bem.primary_field(el.centroids_mm, d, m), el.normals)
    q = np.linalg.solve(bem.system_matrix(el), b)
    direct = bem.primary_field(pts, d, m) + (bem.FieldPoints(pts, el).dense() @ q).reshape(-1, 3)
    assert np.allclose(fast, direct, rtol=1e-4, atol=1e-4 * np.abs(direct).max())
    # and the cortex-map path (centroid sum + sparse near part) is the same operator
    assert np.allclose(coarse_head.efield(pts, T, coil), direct, rtol=1e-4, atol=1e-4 * np.abs(direct).max())


def _subject_folder(folder, scalp_r=94.0, outer_r=88.0, open_scalp=False):
    folder.mkdir(parents=True, exist_ok=True)
    meshes = {"skin": (3, scalp_r), "scalp_bem": (2, scalp_r), "outer_skull": (1, outer_r), "inner_skull": (2, 82.0),
              "brain": (1, 80.0), "cortex": (2, 75.0)}
    for role, (sub, r) in meshes.items():
        m = trimesh.creation.icosphere(sub, r)
        if open_scalp and role == "scalp_bem":
            m = trimesh.Trimesh(m.vertices, m.faces[:-3], process=False)
        m.export(folder / f"{role}.ply")
    write_manifest(folder, SubjectManifest(name="shells", meshes={k: f"{k}.ply" for k in meshes},
                                           landmarks={"nasion": [0, 94, 0], "lpa": [-94, 0, 0], "rpa": [94, 0, 0]}))
    return folder


@pytest.mark.slow  # over a second: out of the quick loop
def test_the_head_is_cached_in_the_subject_folder_and_rebuilt_when_a_mesh_changes(tmp_path):
    folder = _subject_folder(tmp_path / "s")
    first = subject_head(load_subject(folder))
    assert first.precompute_s > 0
    files = list((folder / "bem").glob("bem-*.npz"))
    assert len(files) == 1
    again = subject_head(load_subject(folder))  # a new process would read the file: no precompute
    assert again.precompute_s == 0.0
    assert np.array_equal(again.lu, first.lu) and np.array_equal(again.piv, first.piv)
    # the scalp changes (re-segmented): the cache key changes, the head is rebuilt, the stale file goes
    m = trimesh.load(folder / "scalp_bem.ply")
    m.vertices *= 1.01
    m.export(folder / "scalp_bem.ply")
    rebuilt = subject_head(load_subject(folder))
    assert rebuilt.precompute_s > 0
    assert not np.allclose(rebuilt.surfaces[0][0], first.surfaces[0][0])
    now = list((folder / "bem").glob("bem-*.npz"))
    assert len(now) == 1 and now[0] != files[0]


def test_intersecting_or_open_surfaces_are_refused(tmp_path):
    with pytest.raises(BemError, match="intersect"):
        subject_head(load_subject(_subject_folder(tmp_path / "x", outer_r=96.0)))
    with pytest.raises(BemError, match="not one closed surface"):
        subject_head(load_subject(_subject_folder(tmp_path / "o", open_scalp=True)))


@pytest.mark.slow
def test_efield_cli_reports_the_model_and_its_costs(tmp_path):
    folder = _subject_folder(tmp_path / "s")
    args = ("efield", "--subject", str(folder), "--target=10,5,70", "--coil", "fig8-70", "--json")
    cold = run_cli(*args, "--model", "bem")
    assert cold.returncode == 0, cold.stderr
    d = cold.json()
    assert d["model"] == "bem" and d["precompute_s"] > 0 and d["per_pose_ms"] > 0
    warm = run_cli(*args, "--model", "bem").json()
    assert warm["precompute_s"] == 0.0  # read from the subject folder's cache
    assert warm["e_at_target"] == pytest.approx(d["e_at_target"], rel=1e-6)
    sph = run_cli(*args, "--model", "sphere").json()
    assert sph["model"] == "sphere" and sph["precompute_s"] == 0.0 and sph["per_pose_ms"] > 0
    # even these coarse shells (320 scalp triangles) agree with the closed form at the target within 15 %
    assert np.linalg.norm(np.subtract(d["e_at_target"], sph["e_at_target"])) < 0.15 * sph["e_at_target_v_m"]


@pytest.mark.slow  # over a second in the quick loop
def test_efield_cli_refuses_a_head_whose_surfaces_intersect(tmp_path):
    folder = _subject_folder(tmp_path / "x", outer_r=96.0)
    r = run_cli("efield", "--subject", str(folder), "--target=10,5,70", "--coil", "fig8-70", "--model", "bem")
    assert_one_line_error(r, "intersect")


@pytest.mark.slow
def test_the_spheres_subject_agrees_with_the_closed_form_within_2_percent_everywhere():
    """The built-in verification head at its resolution (5120 triangles on the scalp and on the
    inner skull and brain around the 2 mm CSF layer, 1280 on the outer skull: its manifest's
    `bem_faces`): BEM vs the closed form at every one of the 2562 cortex points, in magnitude
    (relative to the local closed-form |E|) and direction (within the angle whose chord is 2 %),
    for the four fig8-70 poses of benchmarks/bench_bem.py. Measured (docs/dose.md): 0.14-0.16 %
    of the peak, every point 1.90-1.94 % and 0.75 deg."""
    from benchmarks.bench_bem import SPHERE_POSES, sphere_pose

    s = load_subject("spheres")
    coil = get_coil("fig8-70")
    head = subject_head(s)
    assert head.n == 5120 + 1280 + 5120 + 5120
    pts = s.cortex.vertices
    for t, a in SPHERE_POSES:
        T = sphere_pose(target=t, angle_deg=a)
        ref = efield_at(pts, T, coil, 1.0, Sphere(np.zeros(3), 82.0), exact=True)
        e = _errors(head.efield(pts, T, coil), ref)
        assert e["vec_over_peak"] < 0.003
        assert e["mag_max_10pc"] < 0.01 and e["ang_max_10pc_deg"] < 0.7
        assert e["mag_max"] < 0.02 and e["ang_max_deg"] < np.degrees(np.arcsin(0.02))  # every point


@pytest.mark.slow
def test_the_reduced_cortex_map_equals_the_direct_path(tmp_path):
    """The cortex map (a basis of the fields of sampled coil poses) reproduces the direct
    BEM exactly for the poses it was built from and within 1 % of the peak for new ones."""
    from stimnav.planning.dose.bem_head import cortex_map, sample_poses

    s = load_subject(_subject_folder(tmp_path / "s"))
    coil = get_coil("fig8-70")
    head = subject_head(s)
    rm, seconds = cortex_map(s, head, coil, count=200)
    assert seconds > 0 and cortex_map(s, head, coil, count=200)[1] == 0.0  # cached beside the head
    cx = s.cortex.vertices
    built = sample_poses(s.skin, cx[cx[:, 2] > np.quantile(cx[:, 2], 0.3)], 200)
    from stimnav.planning.dose.sphere import coil_dipoles

    for T, tol in ((built[3], 1e-3), (_pose(), 1e-2)):
        d, m = coil_dipoles(coil, T)
        peak = np.linalg.norm(head.efield(cx, T, coil), axis=1).max()
        direct = head.field_points(cx).field(head.charges(d, m))  # the secondary field, solved afresh
        fast = rm.field(head.primary_normal(d, m))
        assert np.linalg.norm(fast - direct, axis=1).max() < tol * peak
    # the whole field through the map (its primary on the sphere model's far grid) stays within 1 %
    T = _pose()
    direct = head.efield(cx, T, coil)
    assert np.linalg.norm(head.efield_reduced(rm, cx, T, coil) - direct, axis=1).max() < 0.01 * np.linalg.norm(direct, axis=1).max()


@pytest.mark.slow
def test_field_model_serves_plans_and_other_point_sets(tmp_path):
    """plan_efield(model="bem") reads the BEM at the target; a point set that is not the cortex
    (the browser's decimated copy) gets a map of its own that follows the direct BEM."""
    from stimnav.planning.dose.efield import FieldModel, plan_efield

    s = load_subject(_subject_folder(tmp_path / "s"))
    coil = get_coil("fig8-70")
    fm = FieldModel(s, coil, "bem")
    t = np.array([10.0, 5.0, 70.0])
    plan = plan_efield(s, t, coil, model=fm)
    assert np.allclose(plan.e_at_target, fm.head.efield(t[None], plan.image_from_coil, coil)[0], rtol=1e-4, atol=1e-5)
    pts = trimesh.creation.icosphere(1, 72.0).vertices
    direct = fm.head.efield(pts, plan.image_from_coil, coil)
    got = fm.on_points(pts, plan.image_from_coil)
    assert np.linalg.norm(got - direct, axis=1).max() < 0.01 * np.linalg.norm(direct, axis=1).max()
    with pytest.raises(ValueError, match="model"):
        FieldModel(s, coil, "fem")


def test_model_is_refused_outside_tms_motor():
    r = run_cli("simulate", "--experiment", "kim2016-fig9", "--model", "bem")
    assert_one_line_error(r, "tms-motor")
