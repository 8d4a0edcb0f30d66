"""Coil E-field in a sphere: the closed form against an independent numerical solution,
its physics (no radial component, no conductivity dependence), the coils' shape of field,
depth fall-off against Deng et al. 2013, orientation sweeps, %MSO and the CLI contract."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.special import roots_legendre, sph_harm_y

from stimnav.planning.dose.coil_models import figure_of_eight_70, get_coil, round_90
from stimnav.planning.dose.sphere import (
    Sphere,
    efield_at,
    efield_dipoles,
    fit_head_sphere,
    fit_sphere,
    mso_percent,
    rotate_about_axis,
)
from stimnav.planning.dose.efield import depth_focality, sweep_orientation, vertex_pose
from tests.conftest import assert_one_line_error, reference, run_cli

MU0_4PI = 1e-7


# --- an independent solution: primary field + surface-charge potential by spherical harmonics
def primary_dipole(r0, m):
    """-dA/dt of a magnetic dipole for dI/dt = 1 A/us: A = mu0/4pi m x (r - r0)/|r - r0|^3."""
    return lambda r: -MU0_4PI * 1e6 * np.cross(m, r - r0) / np.linalg.norm(r - r0, axis=-1, keepdims=True) ** 3


def solve_layered_sphere(points, primary, radii, sigmas, L=28):
    """E = E_p - grad(phi) inside concentric spheres: phi harmonic per region, continuous,
    with continuous normal current sigma (E_p - grad phi).n and none leaving the outer
    surface; phi expanded in spherical harmonics up to degree L (Gauss-Legendre x uniform
    quadrature of E_p.n on each interface), grad phi by central differences."""
    nt, nphi = L + 2, 2 * L + 2
    x, w = roots_legendre(nt)
    TH, PH = np.meshgrid(np.arccos(x), np.arange(nphi) * 2 * np.pi / nphi, indexing="ij")
    W = np.outer(w, np.full(nphi, 2 * np.pi / nphi))
    u = np.stack([np.sin(TH) * np.cos(PH), np.sin(TH) * np.sin(PH), np.cos(TH)], -1)
    g = [np.einsum("ijk,ijk->ij", primary(R * u), u) for R in radii]
    coef = []
    for l in range(1, L + 1):
        for mm in range(-l, l + 1):
            Y = sph_harm_y(l, mm, TH, PH)
            G = [np.sum(gi * np.conj(Y) * W) for gi in g]
            if len(radii) == 1:
                (R,) = radii
                coef.append((l, mm, G[0] * R ** (1 - l) / l, 0.0, 0.0))
            else:
                R1, R2 = radii
                s1, s2 = sigmas
                M = np.array([[0, l * R2 ** (l - 1), -(l + 1) * R2 ** (-l - 2)],
                              [R1**l, -(R1**l), -(R1 ** (-l - 1))],
                              [-s1 * l * R1 ** (l - 1), s2 * l * R1 ** (l - 1), -s2 * (l + 1) * R1 ** (-l - 2)]], complex)
                A, B, C = np.linalg.solve(M, np.array([G[1], 0, (s2 - s1) * G[0]]))
                coef.append((l, mm, A, B, C))

    def phi(P):
        rr = np.linalg.norm(P, axis=1)
        t, f = np.arccos(P[:, 2] / rr), np.arctan2(P[:, 1], P[:, 0])
        out = np.zeros(len(P), complex)
        for l, mm, A, B, C in coef:
            radial = A * rr**l if len(radii) == 1 else np.where(rr < radii[0], A * rr**l, B * rr**l + C * rr ** (-l - 1.0))
            out += radial * sph_harm_y(l, mm, t, f)
        return out.real

    h = 1e-6
    E = primary(points)
    for k in range(3):
        dp = np.zeros(3)
        dp[k] = h
        E[:, k] -= (phi(points + dp) - phi(points - dp)) / (2 * h)
    return E


@pytest.fixture(scope="module")
def one_dipole():
    rng = np.random.default_rng(0)
    r0 = np.array([0.01, -0.02, 0.105])  # m, sphere centre at the origin, R = 70 mm
    m = np.array([0.3, -0.2, 1.0]) * 1e-3
    P = rng.normal(size=(6, 3))
    P *= rng.uniform(0.02, 0.06, (6, 1)) / np.linalg.norm(P, axis=1, keepdims=True)
    ref = solve_layered_sphere(P, primary_dipole(r0, m), [0.07], [1.0])
    return r0, m, P, ref


def test_one_dipole_matches_independent_solution(one_dipole):
    r0, m, P, ref = one_dipole
    E = efield_dipoles(P * 1e3, r0[None] * 1e3, m[None], Sphere(np.zeros(3), 70.0))
    assert np.abs(E - ref).max() < 1e-4 * np.abs(ref).max()
    # the field is not trivially small or primary-only: the surface charges matter
    Ep = primary_dipole(r0, m)(P)
    assert np.abs(Ep - ref).max() > 0.1 * np.abs(ref).max()


def test_radial_component_vanishes(one_dipole):
    r0, m, P, ref = one_dipole
    u = P / np.linalg.norm(P, axis=1, keepdims=True)
    assert np.abs(np.einsum("ij,ij->i", ref, u)).max() < 1e-6 * np.abs(ref).max()  # the independent solution
    E = efield_dipoles(P * 1e3, r0[None] * 1e3, m[None], Sphere(np.zeros(3), 70.0))
    assert np.abs(np.einsum("ij,ij->i", E, u)).max() < 1e-9 * np.abs(E).max()


@pytest.mark.slow
def test_conductivity_does_not_matter(one_dipole):
    r0, m, P, ref = one_dipole
    inner = P[np.linalg.norm(P, axis=1) < 0.064]
    ref_in = solve_layered_sphere(inner, primary_dipole(r0, m), [0.07], [1.0])
    for s_shell in (1.0 / 80.0, 5.0):  # brain 0.33 S/m under a skull-like or a better-conducting shell
        E2 = solve_layered_sphere(inner, primary_dipole(r0, m), [0.065, 0.07], [0.33, 0.33 * s_shell])
        assert np.abs(E2 - ref_in).max() < 1e-4 * np.abs(ref_in).max()
    # control: the same solver does see the shell for a primary field no external magnetic
    # source makes (E_p = (0, 0, x^2): its homogeneous solution keeps a radial part inside),
    # so the equality above is physics, not a blind solver
    other = lambda r: np.stack([0 * r[..., 0], 0 * r[..., 0], r[..., 0] ** 2], -1)  # noqa: E731
    a = solve_layered_sphere(inner, other, [0.065, 0.07], [0.33, 0.33], L=5)
    b = solve_layered_sphere(inner, other, [0.065, 0.07], [0.33, 0.33 / 80.0], L=5)
    assert np.abs(a - b).max() > 0.05 * np.abs(a).max()


def test_winding_moments_equal_the_loops():
    """Sum of moments per wing = sum over its turns of pi a^2 (Ampere), per ampere."""
    c = figure_of_eight_70()
    p, m = c.dipoles()
    w = c.windings[0]
    a = w.inner_radius_mm + (np.arange(w.turns) + 0.5) * (w.outer_radius_mm - w.inner_radius_mm) / w.turns
    want = np.pi * np.sum(a**2) * 1e-6
    left = p[:, 1] < 0
    assert m[left, 2].sum() == pytest.approx(-w.sense * want, rel=1e-12)
    assert m[~left, 2].sum() == pytest.approx(w.sense * want, rel=1e-12)
    assert np.allclose(p[:, 2], -c.winding_depth_mm)


def test_figure_of_eight_peak_under_centre():
    c = figure_of_eight_70()
    T = vertex_pose(85.0)
    s = Sphere(np.zeros(3), 85.0)
    th = np.radians(np.linspace(0, 40, 81))
    ph = np.radians(np.arange(0, 360, 4))
    TH, PH = np.meshgrid(th, ph, indexing="ij")
    u = np.stack([np.sin(TH) * np.cos(PH), np.sin(TH) * np.sin(PH), np.cos(TH)], -1).reshape(-1, 3)
    E = efield_at(70.0 * u, T, c, 1.0, s)
    i = int(np.argmax(np.linalg.norm(E, axis=1)))
    assert np.linalg.norm(70.0 * u[i] - [0, 0, 70.0]) < 1.0
    # along the central windings, pointing away from the handle (tool -x = image -x here)
    e = E[i] / np.linalg.norm(E[i])
    assert e[0] < -0.999
    # the round coil's field vanishes on its axis and peaks under its windings
    Er = np.linalg.norm(efield_at(70.0 * u, T, round_90(), 1.0, s), axis=1)
    j = int(np.argmax(Er))
    assert Er[0] < 1e-6 * Er[j]
    assert 25.0 < np.linalg.norm(70.0 * u[j, :2]) < 55.0


def test_field_falls_with_depth_as_published():
    """Deng et al. 2013 (abstract, 50 coils in an 8.5 cm sphere): d1/2 1.0-3.5 cm for
    circular-field and 0.9-3.4 cm for figure-8-field coils; S1/2 >= 5 cm2 (figure-8) and
    >= 34 cm2 (circular). The round coil reaches deeper and spreads wider than the fig-8."""
    T = vertex_pose(85.0)
    s = Sphere(np.zeros(3), 85.0)
    z = np.linspace(70.0, 30.0, 41)
    e = np.linalg.norm(efield_at(np.c_[np.zeros_like(z), np.zeros_like(z), z], T, figure_of_eight_70(), 1.0, s), axis=1)
    assert np.all(np.diff(e) < 0)
    f8, rnd = depth_focality(figure_of_eight_70()), depth_focality(round_90())
    assert 0.9 <= f8.d_half_cm <= 3.4 and f8.s_half_cm2 >= 5.0
    assert 1.0 <= rnd.d_half_cm <= 3.5 and rnd.s_half_cm2 >= 34.0
    assert rnd.d_half_cm > f8.d_half_cm and rnd.s_half_cm2 > 2 * f8.s_half_cm2
    # at d1/2 below the fig-8's peak the on-axis field is half the cortex peak (definition)
    e_half = np.linalg.norm(efield_at([[0, 0, 70.0 - 10 * f8.d_half_cm]], T, figure_of_eight_70(), 1.0, s))
    assert e_half == pytest.approx(0.5 * f8.e_max_v_m, rel=0.03)


@pytest.fixture(scope="module")
def colin():
    from stimnav.planning.placement.coil import place_coils
    from stimnav.planning.placement.scalp import surface_of
    from stimnav.planning.subject.model import load_subject

    s = load_subject("colin27")
    pl = place_coils(surface_of(s.skin), np.array([[-37.0, -21.0, 58.0]]), -45.0)
    T = pl.image_from_tool[0]
    return s, T, fit_head_sphere(s.mesh("inner_skull").vertices, T)


def test_discretisation_and_far_grid_are_accurate(colin):
    """On the real cortex: the default dipole grid within 1 % of a 15x finer one, and the
    coarse far-field grid within 0.5 % of the cortex peak."""
    s, T, sph = colin
    v = np.asarray(s.cortex.vertices)
    for c in (figure_of_eight_70(), round_90()):
        exact = efield_at(v, T, c, 1.0, sph, exact=True)
        fine = efield_at(v, T, replace(c, rings=24, sectors=64, core_step_mm=2.0), 1.0, sph, exact=True)
        fast = efield_at(v, T, c, 1.0, sph)
        peak = np.linalg.norm(fine, axis=1).max()
        assert np.linalg.norm(exact - fine, axis=1).max() < 0.01 * peak, c.name
        assert np.linalg.norm(fast - exact, axis=1).max() < 0.005 * peak, c.name


def test_sphere_fit_recovers_a_known_sphere():
    rng = np.random.default_rng(3)
    u = rng.normal(size=(300, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    u = u[u[:, 2] > 0.6]
    s = fit_sphere(np.array([3.0, -4.0, 10.0]) + 77.0 * u + rng.normal(scale=0.05, size=u.shape))
    assert np.allclose(s.centre_mm, [3, -4, 10], atol=0.3) and s.radius_mm == pytest.approx(77.0, abs=0.3)


def test_colin_sphere_sits_under_the_coil(colin):
    s, T, sph = colin
    d = np.linalg.norm(s.mesh("inner_skull").vertices - sph.centre_mm, axis=1) - sph.radius_mm
    near = np.linalg.norm(s.mesh("inner_skull").vertices - T[:3, 3], axis=1) < 40
    assert np.median(np.abs(d[near])) < 2.0


def test_orientation_sweep_finds_a_constructed_normal():
    """On a sphere the fig-8 field at the target points along -x of the coil; a target
    normal made to lie along a known handle angle must be found by the sweep."""
    c = figure_of_eight_70()
    s = Sphere(np.zeros(3), 85.0)
    T = vertex_pose(85.0)
    t = np.array([0.0, 0.0, 70.0])
    phi = np.radians(70.0)  # rotate the coil by +70 deg about its z: E then along -(R x)
    want = rotate_about_axis(T, [phi])[0]
    n_out = want[:3, 0]  # outward normal along +x_coil: E (along -x) points inward
    sw = sweep_orientation(T, t, c, s, 36, "normal", n_out)
    got = sw.poses[sw.best][:3, 0]
    assert np.degrees(np.arccos(np.clip(got @ want[:3, 0], -1, 1))) < 5.1
    # rotating by 180 deg flips the field
    assert np.allclose(sw.e_at_target[0], -sw.e_at_target[18], atol=1e-9)
    # the score is E along the inward normal (-n_out): positive at the best angle, and the
    # quantity reported as the normal field (issue 29: the CLI printed it with the other sign)
    from stimnav.planning.dose.efield import inward_normal_component

    e = sw.e_at_target[sw.best]
    assert sw.score[sw.best] == pytest.approx(-float(e @ n_out)) and sw.score[sw.best] > 0
    assert inward_normal_component(e[None], n_out[None])[0] == pytest.approx(sw.score[sw.best])


def test_mso_percent():
    assert mso_percent(1.5, 150.0, 100.0) == pytest.approx(100.0)
    assert mso_percent(2.0, 100.0, 100.0) == pytest.approx(50.0)
    with pytest.raises(ValueError, match="positive"):
        mso_percent(0.0, 100.0)


def test_efield_needs_a_sphere():
    with pytest.raises(ValueError, match="sphere"):
        efield_at([[0, 0, 0]], np.eye(4), get_coil("fig8-70"))
    with pytest.raises(ValueError, match="unknown coil"):
        get_coil("fig8-99")


def test_cli_contract():
    reference("colin27", "single_subj_T1.nii")  # the subject's data is Colin 27
    r = run_cli("efield", "--subject", "colin27", "--target=-37,-21,58", "--coil", "fig8-70", "--optimise",
                "--field-v-m", "100", "--json")
    assert r.returncode == 0, r.stderr
    d = r.json()
    for k in ("image_from_coil", "sphere_centre_mm", "sphere_radius_mm", "dipoles", "e_at_target",
              "e_at_target_v_m", "best_angle_deg", "d_half_cm", "s_half_cm2", "mso_percent"):
        assert k in d, k
    T = np.array(d["image_from_coil"])
    dip = np.array(d["dipoles"])
    assert dip.shape[1] == 6 and len(dip) == len(figure_of_eight_70().dipoles()[0])
    # the printed dipoles and sphere reproduce the printed field
    e = efield_dipoles(np.array([d["target_mm"]]), dip[:, :3], dip[:, 3:],
                       Sphere(np.array(d["sphere_centre_mm"]), d["sphere_radius_mm"]))[0]
    assert np.allclose(e, d["e_at_target"], rtol=1e-9, atol=1e-12)
    assert np.linalg.norm(e) == pytest.approx(d["e_at_target_v_m"])
    assert d["mso_percent"] == pytest.approx(100.0 * 100.0 / (d["e_at_target_v_m"] * 100.0))
    assert np.allclose(T[:3, :3].T @ T[:3, :3], np.eye(3), atol=1e-9)


@pytest.mark.parametrize(
    "args, words",
    [
        (("--target", "1,2"), ["--target", "three numbers"]),
        (("--target=0,0,300",), ["no scalp point", "inside the head"]),
        (("--target=-37,-21,58", "--angle-deg", "10", "--optimise"), ["not allowed"]),
        (("--target=-37,-21,58", "--search-radius-mm", "5"), ["--optimise"]),
        (("--target=-37,-21,58", "--angle-deg", "nan"), ["--angle-deg", "finite"]),
        (("--target=-37,-21,58", "--field-v-m", "100", "--didt-max-a-per-us", "0"), ["positive"]),
    ],
)
def test_cli_bad_input(args, words):
    r = run_cli("efield", "--subject", "colin27", "--coil", "fig8-70", *args)
    assert_one_line_error(r, *words)


def test_position_search_never_loses_and_stays_in_radius(colin):
    from stimnav.planning.dose.efield import plan_efield

    s, _, _ = colin
    t = np.array([-37.0, -21.0, 58.0])
    c = figure_of_eight_70()
    base = plan_efield(s, t, c, optimise=True, objective="normal")
    moved = plan_efield(s, t, c, optimise=True, objective="normal", search_radius_mm=10.0)
    assert moved.sweep.score[moved.sweep.best] >= base.sweep.score[base.sweep.best] - 1e-12
    # the chosen axis passes within the radius of the target (placement is exact to < 0.1 mm)
    T = moved.image_from_coil
    assert np.linalg.norm(np.cross(t - T[:3, 3], T[:3, 2])) <= 10.0 + 0.1
    # the reported field is the field of the reported pose
    e = efield_at(t[None], T, c, 1.0, moved.sphere, exact=True)[0]
    assert np.allclose(e, moved.e_at_target)


def _loops_primary(coil, T, segments=72):
    """-dA/dt (dI/dt = 1 A/us) of the coil's windings as real circular wire loops (the turns
    at their radii, current circulating right-handed about each winding's moment), by the
    line integral A = mu0 I / 4 pi * sum dl / |r - l| (midpoint rule) — no dipoles."""
    mids, dls = [], []
    ph = np.arange(segments + 1) * 2 * np.pi / segments
    for w in coil.windings:
        n = np.array([0.0, 0.0, -w.sense])  # moment direction in the tool frame
        e1 = np.array([1.0, 0.0, 0.0])
        e2 = np.cross(n, e1)
        radii = w.inner_radius_mm + (np.arange(w.turns) + 0.5) * (w.outer_radius_mm - w.inner_radius_mm) / w.turns
        c = np.array([w.centre_mm[0], w.centre_mm[1], -coil.winding_depth_mm])
        for a in radii:
            pts = c + a * (np.cos(ph)[:, None] * e1 + np.sin(ph)[:, None] * e2)
            pts = pts @ T[:3, :3].T + T[:3, 3]
            mids.append(0.5 * (pts[1:] + pts[:-1]))
            dls.append(pts[1:] - pts[:-1])
    mid, dl = np.vstack(mids) * 1e-3, np.vstack(dls) * 1e-3

    def ep(r):
        flat = r.reshape(-1, 3)
        out = np.zeros_like(flat)
        for k in range(0, len(flat), 512):
            d = np.linalg.norm(flat[k:k + 512, None, :] - mid[None], axis=2)
            out[k:k + 512] = -MU0_4PI * 1e6 * np.einsum("pk,kj->pj", 1.0 / d, dl)
        return out.reshape(r.shape)

    return ep


@pytest.mark.slow
def test_coil_field_matches_wire_loops_in_a_sphere():
    """The whole coil model (winding geometry -> dipoles -> closed form) against wire loops'
    primary field plus the surface-charge solution (spherical harmonics): within 1 % of the
    peak on a 60 mm brain sphere under a 70 mm conductor (coil face on its surface), for
    both coils."""
    T = vertex_pose(70.0)
    rng = np.random.default_rng(5)
    u = rng.normal(size=(8, 3))
    u[:, 2] = np.abs(u[:, 2]) * 3
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    P = 60.0 * u
    for c in (figure_of_eight_70(), round_90()):
        ref = solve_layered_sphere(P * 1e-3, _loops_primary(c, T), [0.07], [1.0], L=28)
        E = efield_at(P, T, c, 1.0, Sphere(np.zeros(3), 70.0), exact=True)
        assert np.linalg.norm(E - ref, axis=1).max() < 0.01 * np.linalg.norm(ref, axis=1).max(), c.name


def test_efield_pose_is_the_plans_pose(colin):
    """`stimnav efield --angle-deg A` places the coil exactly as `stimnav plan` does."""
    from stimnav.planning.dose.efield import plan_efield
    from stimnav.planning.plan.planner import build_plan
    from stimnav.planning.targets.target import Target

    s, _, _ = colin
    t = np.array([-37.0, -21.0, 58.0])
    plan = build_plan(s, [Target(name="m1", point_mm=t, angle_deg=-45.0)], "coil")
    res = plan_efield(s, t, figure_of_eight_70(), angle_deg=-45.0)
    assert np.allclose(res.image_from_coil, plan.pose_matrices()[0], atol=1e-9)
    assert res.angle_deg == pytest.approx(-45.0, abs=1e-6)
