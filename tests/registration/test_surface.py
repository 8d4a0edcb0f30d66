"""Surface refinement (point-to-plane ICP onto the skin) on the built-in head."""

from __future__ import annotations

import warnings
from functools import lru_cache

import numpy as np
import pytest
import trimesh

from stimnav.planning.subject.model import load_subject
from stimnav.registration import frames
from stimnav.registration.digitisation import PROTOCOL, head_frame, protocol_points
from stimnav.registration.errors import RegistrationWarning, SurfaceRefinementError
from stimnav.registration.points import fit_points
from stimnav.registration.skin_index import SkinIndex, skin_index
from stimnav.registration.surface import refine_on_surface
from stimnav.registration.tre import predicted_tre

LANDMARKS = ("nasion", "lpa", "rpa")

M1_MNI = np.array([-37.0, -21.0, 58.0])  # left M1 hand knob (MNI); projected onto the cortex below


@lru_cache(maxsize=1)
def head():
    """Built-in head (colin27): skin (image mm), the left-M1 target on its cortex, nasion z."""
    subject = load_subject("colin27")
    cortex = subject.cortex.vertices
    m1 = cortex[np.argmin(np.linalg.norm(cortex - M1_MNI, axis=1))]
    return subject.skin, m1


def upper_head_points(skin: trimesh.Trimesh, n: int, rng) -> np.ndarray:
    """n points spread evenly over the skin more than 10 mm above the nasion.

    Forehead, vertex, temples and the back of the head, spread the way an operator sweeps
    the pointer (farthest-point order from a random start).  Clumped random points carry
    less information: ~1.1 deg RMS rotation instead of ~0.85 deg for 40 points at 1 mm.
    """
    z_min = load_subject("colin27").landmarks["nasion"][2] + 10.0
    pts, _ = trimesh.sample.sample_surface(skin, 20000, seed=int(rng.integers(1 << 31)))
    pts = pts[pts[:, 2] > z_min]
    chosen = [int(rng.integers(len(pts)))]
    dist = np.linalg.norm(pts - pts[chosen[0]], axis=1)
    for _ in range(n - 1):
        chosen.append(int(np.argmax(dist)))
        dist = np.minimum(dist, np.linalg.norm(pts - pts[chosen[-1]], axis=1))
    return pts[chosen]


def perturb(truth: np.ndarray, centre: np.ndarray, rng, mm: float = 5.0, deg: float = 5.0):
    """truth moved by `deg` about a random axis through `centre` and `mm` along a random direction."""
    rot = frames.axis_angle(rng.normal(size=3), np.radians(deg))
    shift = rng.normal(size=3)
    shift *= mm / np.linalg.norm(shift)
    return frames.make_pose(rot, centre - rot @ centre + shift) @ truth


def scenario(seed: int, n: int = 40, noise_mm: float = 1.0):
    """Truth, 5 mm / 5 deg-off start, and noisy scalp points in tracker space.

    noise_mm is the 3-D RMS of the digitising noise (per-axis sigma noise/sqrt 3), the same
    convention as FLE.
    """
    skin, m1 = head()
    rng = np.random.default_rng(seed)
    truth = frames.make_pose(frames.axis_angle(rng.normal(size=3), rng.uniform(0, np.pi)),
                        rng.normal(scale=500, size=3))  # image_from_tracker
    on_skin = upper_head_points(skin, n, rng)
    tracker = frames.apply(frames.invert(truth), on_skin)
    tracker += rng.normal(scale=noise_mm / np.sqrt(3), size=tracker.shape)
    start = perturb(truth, skin.vertices.mean(axis=0), rng)
    return skin, m1, truth, start, tracker


def errors(truth, estimate, image_point):
    """(rotation deg, displacement mm at an image point) of estimate vs truth."""
    p_tracker = frames.apply(frames.invert(truth), image_point)
    return (np.degrees(frames.rotation_between(truth, estimate)),
            float(frames.displacement_at(truth, estimate, p_tracker)))


def test_noise_free_points_recover_the_truth_exactly():
    skin, m1, truth, start, pts = scenario(0, noise_mm=0.0)
    res = refine_on_surface(start, pts, skin)
    ang, mm = errors(truth, res.refined, m1)
    # to the resolution of the skin index (smoothed normals on a 40k-face mesh: ~0.05 mm)
    assert ang < 0.05 and mm < 0.05
    assert res.converged and res.rms_after_mm < 0.05 and res.rms_before_mm > 1


def test_five_mm_five_deg_off_with_40_noisy_points():
    """Start 5 mm / 5 deg off; 40 upper-head points with 1 mm noise; ten seeded trials.

    Every trial ends within 1 mm of the truth at the head centre and closer to the truth
    than the start in rotation and at the left-M1 target.  Rotation is what a head-shaped
    surface pins down least (it is close to a sphere: 40 points with 1 mm noise leave
    ~0.85 deg RMS, see `rotation_sd_deg`), so a single trial can end 1-2 deg off; the RMS
    rotation error over the trials is < 1 deg and each trial's error is within 3x its own
    predicted SD.
    """
    skin, m1 = head()
    centre = skin.vertices.mean(axis=0)
    rot_err, tre_before, tre_after = [], [], []
    for seed in range(10):
        _, _, truth, start, pts = scenario(seed)
        res = refine_on_surface(start, pts, skin)
        ang0, _ = errors(truth, start, m1)
        ang, mm_centre = errors(truth, res.refined, centre)
        _, m1_before = errors(truth, start, m1)
        _, m1_after = errors(truth, res.refined, m1)
        assert mm_centre < 1.0
        assert ang < ang0 and m1_after < m1_before
        assert ang < 3 * res.rotation_sd_deg()
        assert res.rms_after_mm < res.rms_before_mm
        assert 3.0 < res.change_deg < 7.0  # it undid (most of) the 5 deg perturbation
        rot_err.append(ang)
        tre_before.append(m1_before)
        tre_after.append(m1_after)
    assert np.sqrt(np.mean(np.square(rot_err))) < 1.0
    print(f"\nleft M1 TRE (RMS over 10 trials): landmark-only start {np.sqrt(np.mean(np.square(tre_before))):.2f} mm"
          f" -> refined {np.sqrt(np.mean(np.square(tre_after))):.2f} mm; rotation RMS "
          f"{np.sqrt(np.mean(np.square(rot_err))):.2f} deg")


def test_refinement_beats_a_three_landmark_fit():
    """The clinical case: nasion/LPA/RPA touched with FLE 2 mm, then 40 scalp points."""
    skin, m1 = head()
    landmarks = load_subject("colin27").landmarks
    names = ["nasion", "lpa", "rpa"]
    img = np.array([landmarks[n] for n in names])
    before, after = [], []
    for seed in range(10):
        rng = np.random.default_rng(200 + seed)
        truth = frames.make_pose(frames.axis_angle(rng.normal(size=3), rng.uniform(0, np.pi)),
                            rng.normal(scale=500, size=3))
        trk = frames.apply(frames.invert(truth), img) + rng.normal(scale=2 / np.sqrt(3), size=img.shape)
        fit = fit_points((names, img), (names, trk))
        pts = frames.apply(frames.invert(truth), upper_head_points(skin, 40, rng))
        pts += rng.normal(scale=1 / np.sqrt(3), size=pts.shape)
        res = refine_on_surface(fit.a_from_b, pts, skin)
        before.append(errors(truth, fit.a_from_b, m1)[1])
        after.append(errors(truth, res.refined, m1)[1])
    rms = lambda v: float(np.sqrt(np.mean(np.square(v))))  # noqa: E731
    assert rms(after) < 0.6 * rms(before)
    print(f"\nleft M1 TRE, RMS over 10 trials: nasion/LPA/RPA fit {rms(before):.2f} mm "
          f"(predicted {predicted_tre(img, m1, 2.0):.2f}) -> surface-refined {rms(after):.2f} mm")


def test_predicted_surface_tre_matches_monte_carlo():
    skin, m1 = head()
    rng = np.random.default_rng(42)
    on_skin = upper_head_points(skin, 40, rng)
    index = skin_index(skin)
    err, pred = [], []
    for _ in range(60):
        pts = on_skin + rng.normal(scale=1 / np.sqrt(3), size=on_skin.shape)
        res = refine_on_surface(np.eye(4), pts, index)
        err.append(frames.displacement_at(np.eye(4), res.refined, m1))
        pred.append(res.predicted_tre(m1))
    mc = np.sqrt(np.mean(np.square(err)))
    assert mc == pytest.approx(np.mean(pred), rel=0.15)


def test_outliers_are_rejected():
    skin, m1, truth, start, pts = scenario(3)
    rng = np.random.default_rng(3)
    normals = skin.vertex_normals[skin.kdtree.query(frames.apply(truth, pts[:5]))[1]]
    lifted = frames.apply(truth, pts[:5]) + normals * rng.uniform(8, 15, size=(5, 1))  # pointer off the scalp
    bad = np.vstack([frames.apply(frames.invert(truth), lifted), pts[5:]])
    res = refine_on_surface(start, bad, skin)
    assert set(range(5)) <= set(res.outliers)
    ang, mm = errors(truth, res.refined, m1)
    clean = refine_on_surface(start, pts[5:], skin)
    ang_c, mm_c = errors(truth, clean.refined, m1)
    assert abs(mm - mm_c) < 0.2 and abs(ang - ang_c) < 0.2


def test_change_beyond_the_bound_is_refused_or_clipped():
    skin, m1, truth, _, pts = scenario(5)
    far = perturb(truth, skin.vertices.mean(axis=0), np.random.default_rng(0), mm=8.0, deg=2.0)
    with pytest.raises(SurfaceRefinementError, match="beyond the bound 4 mm"):
        refine_on_surface(far, pts, skin, max_translation_mm=4.0)
    with pytest.warns(RegistrationWarning, match="clipped"):
        res = refine_on_surface(far, pts, skin, max_translation_mm=4.0, on_exceed="clip")
    assert res.clipped and res.change_mm == pytest.approx(4.0, abs=1e-6)
    assert res.change_deg < 10.0
    unbounded = refine_on_surface(far, pts, skin, max_translation_mm=20.0)
    assert not unbounded.clipped and unbounded.change_mm > 4.0
    assert unbounded.rms_after_mm < res.rms_after_mm < res.rms_before_mm


def test_change_is_reported_at_the_points_centroid():
    skin, m1, truth, start, pts = scenario(6)
    res = refine_on_surface(start, pts, skin)
    c_tracker = pts.mean(axis=0)
    assert res.change_mm == pytest.approx(float(frames.displacement_at(start, res.refined, c_tracker)), abs=1e-9)
    assert res.change_deg == pytest.approx(np.degrees(frames.rotation_between(start, res.refined)), abs=1e-9)


def test_skin_index_distance_matches_exact_closest_point():
    skin, _ = head()
    index = skin_index(skin)
    rng = np.random.default_rng(1)
    pts = skin.vertices[rng.choice(len(skin.vertices), 200)] + rng.normal(scale=1.5, size=(200, 3))
    _, exact, _ = trimesh.proximity.closest_point(skin, pts)
    # smoothed normals tilt the tangent plane slightly against the facets: < 0.1 mm at 3 mm
    assert np.abs(np.abs(index.signed_distance(pts)) - exact).max() < 0.1
    outward = skin.vertices[:50] + skin.vertex_normals[:50] * 2.0
    assert np.all(index.signed_distance(outward) > 0)


def test_skin_index_is_cached_per_mesh_and_rebuilt_on_change():
    mesh = trimesh.creation.icosphere(subdivisions=3, radius=80.0)
    first = skin_index(mesh, spacing_mm=2.0)
    assert skin_index(mesh, spacing_mm=2.0) is first
    mesh.vertices = mesh.vertices * 1.1
    assert skin_index(mesh, spacing_mm=2.0) is not first
    assert isinstance(first, SkinIndex)


def test_bad_surface_input():
    skin, _, truth, start, pts = scenario(7)
    with pytest.raises(SurfaceRefinementError, match="at least 6"):
        refine_on_surface(start, pts[:4], skin)
    nan = pts.copy()
    nan[2, 1] = np.nan
    with pytest.raises(SurfaceRefinementError, match="NaN"):
        refine_on_surface(start, nan, skin)
    with pytest.raises(SurfaceRefinementError, match=r"\(N, 3\)"):
        refine_on_surface(start, pts[:, :2], skin)
    with pytest.raises(SurfaceRefinementError, match="not a rigid"):
        refine_on_surface(np.diag([2.0, 1, 1, 1]), pts, skin)
    with pytest.raises(SurfaceRefinementError, match="trimesh"):
        refine_on_surface(start, pts, "skin.stl")
    with pytest.raises(ValueError, match="on_exceed"):
        refine_on_surface(start, pts, skin, on_exceed="ignore")


def test_weakly_constrained_points_warn():
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=80.0)
    pts = sphere.vertices[sphere.vertices[:, 2] > 20][::7][:40]
    with pytest.warns(RegistrationWarning, match="barely constrain a rotation"):
        res = refine_on_surface(np.eye(4), pts, sphere)
    assert res.warnings
    assert res.change_deg < 0.1  # it does not wander along the free rotation


@pytest.mark.slow
def test_protocol_points_lie_on_the_traced_regions_off_the_fov_cuts():
    subject = load_subject("colin27")
    skin, lm = subject.skin, subject.landmarks
    pts = protocol_points(skin, lm, 40, 0)
    assert pts.shape == (40, 3) and len(np.unique(pts, axis=0)) == 40
    _, dist, _ = trimesh.proximity.closest_point(skin, pts)
    assert dist.max() < 1e-6
    lo, hi = skin.bounds  # colin27: face cut at y = 87 mm, ears at |x| = 87 mm, neck at z = -69 mm
    assert np.all(pts > lo + 2.0) and np.all(pts < hi - 2.0)
    hp = frames.apply(head_frame(lm), pts)
    assert np.all(np.abs(frames.apply(head_frame(lm), np.array([lm["lpa"], lm["rpa"]]))[:, 1:]) < 1e-9)
    nas_h = frames.apply(head_frame(lm), lm["nasion"])
    assert (np.linalg.norm(hp - nas_h, axis=1) < 15).sum() == 4  # nose bridge
    ears = (np.abs(hp[:, 0]) > 60) & (hp[:, 2] < 30)
    assert (ears & (hp[:, 0] < 0)).sum() == 5 and (ears & (hp[:, 0] > 0)).sum() == 5
    assert (hp[:, 2] > 115).sum() >= 5  # top of the head
    assert sum(r.share for r in PROTOCOL) == pytest.approx(1.0)
    assert not np.allclose(pts, protocol_points(skin, lm, 40, 1))  # the seed changes the set
    with pytest.raises(ValueError, match="inion"):
        protocol_points(skin, {k: lm[k] for k in LANDMARKS}, 40, 0)


def clinical(seed: int, n: int = 40, noise_mm: float = 1.0, fle_mm: float = 2.0):
    """Truth; nasion/LPA/RPA (image, noisy tracker) and their Arun fit; n noisy protocol points.

    noise_mm and fle_mm are 3-D RMS (per-axis sigma / sqrt 3).
    """
    subject = load_subject("colin27")
    rng = np.random.default_rng(seed)
    truth = frames.make_pose(frames.axis_angle(rng.normal(size=3), rng.uniform(0, np.pi)),
                        rng.normal(scale=500, size=3))
    img = np.array([subject.landmarks[k] for k in LANDMARKS])
    trk = frames.apply(frames.invert(truth), img) + rng.normal(scale=fle_mm / np.sqrt(3), size=img.shape)
    fit = fit_points((LANDMARKS, img), (LANDMARKS, trk)).a_from_b
    pts = frames.apply(frames.invert(truth), protocol_points(subject.skin, subject.landmarks, n, rng))
    pts += rng.normal(scale=noise_mm / np.sqrt(3), size=pts.shape)
    return truth, (img, trk), fit, pts, rng


def test_joint_fit_without_noise_recovers_the_truth_from_five_mm_five_deg_off():
    skin, m1 = head()
    truth, pairs, _, pts, rng = clinical(11, noise_mm=1e-9, fle_mm=1e-9)
    start = perturb(truth, skin.vertices.mean(axis=0), rng)
    res = refine_on_surface(start, pts, skin, landmarks=pairs)
    ang, mm = errors(truth, res.refined, m1)
    assert ang < 0.05 and mm < 0.05
    assert res.landmark_rms_after_mm < 0.05 < 5 < res.landmark_rms_before_mm
    assert np.isnan(refine_on_surface(start, pts, skin).landmark_rms_after_mm)


@pytest.mark.slow
def test_joint_fit_beats_landmark_only_and_surface_only():
    """Nasion/LPA/RPA with FLE 2 mm plus 40 protocol points at 1 mm (both 3-D RMS), 12 trials.

    The landmarks fix rotation where the near-spherical scalp is weak, the scalp fixes
    translation: the weighted joint fit is better than either in rotation and at left M1,
    reaches the same optimum from 5 mm / 5 deg off, and its predicted rotation SD is right.
    """
    skin, m1 = head()
    centre = skin.vertices.mean(axis=0)
    rot = {k: [] for k in ("landmarks", "surface", "joint")}
    tre = {k: [] for k in rot}
    pred = []
    for seed in range(12):
        truth, pairs, fit, pts, rng = clinical(300 + seed)
        surface = refine_on_surface(fit, pts, skin)
        joint = refine_on_surface(fit, pts, skin, landmarks=pairs, fle_mm=2.0, point_noise_mm=1.0)
        far = refine_on_surface(perturb(truth, centre, rng), pts, skin, landmarks=pairs)
        assert np.degrees(frames.rotation_between(joint.refined, far.refined)) < 0.05
        assert float(frames.displacement_at(joint.refined, far.refined, pts.mean(axis=0))) < 0.05
        for k, t in (("landmarks", fit), ("surface", surface.refined), ("joint", joint.refined)):
            ang, mm = errors(truth, t, m1)
            rot[k].append(ang)
            tre[k].append(mm)
        pred.append(joint.rotation_sd_deg())
    rms = {k: float(np.sqrt(np.mean(np.square(v)))) for k, v in rot.items()}
    rms_tre = {k: float(np.sqrt(np.mean(np.square(v)))) for k, v in tre.items()}
    assert rms["joint"] < rms["surface"] < rms["landmarks"]
    assert rms_tre["joint"] < rms_tre["surface"] < 0.6 * rms_tre["landmarks"]
    assert rms["joint"] == pytest.approx(np.sqrt(np.mean(np.square(pred))), rel=0.3)
    print(f"\nrotation RMS (deg) landmark-only {rms['landmarks']:.2f}, surface {rms['surface']:.2f}, "
          f"joint {rms['joint']:.2f}; left-M1 TRE RMS (mm) {rms_tre['landmarks']:.2f} / "
          f"{rms_tre['surface']:.2f} / {rms_tre['joint']:.2f}")


def test_bad_joint_input():
    skin, _, truth, start, pts = scenario(7)
    img = np.zeros((3, 3))
    with pytest.raises(SurfaceRefinementError, match="matched"):
        refine_on_surface(start, pts, skin, landmarks=(img, img[:2]))
    with pytest.raises(SurfaceRefinementError, match="NaN"):
        refine_on_surface(start, pts, skin, landmarks=(img, np.full((3, 3), np.nan)))
    with pytest.raises(SurfaceRefinementError, match="pair"):
        refine_on_surface(start, pts, skin, landmarks=img)
    with pytest.raises(SurfaceRefinementError, match="fle_mm"):
        refine_on_surface(start, pts, skin, landmarks=(img, img), fle_mm=0.0)
    with pytest.raises(SurfaceRefinementError, match="point_noise_mm"):
        refine_on_surface(start, pts, skin, point_noise_mm=-1.0)


@pytest.mark.slow
def test_per_trial_within_1_mm_1_deg_with_80_protocol_points():
    """The issue's per-trial claim, with the point count it needs.

    With 40 points at 1 mm (3-D RMS) it does not hold in every trial: the solver reaches
    the first-order optimum (ICP from the truth lands on the same answer), and the data
    leave ~0.6 deg RMS rotation (surface only; ~0.5 deg jointly with nasion/LPA/RPA at FLE
    2 mm), so ~7 % (2 %) of trials end over 1 deg (benchmarks/bench_surface_accuracy.py, 100
    trials).  With 80 protocol points every one of 100 trials was within 1 mm at the head
    centre and 1 deg (worst 0.73 deg, 0.66 mm).  Here: 20 other seeded trials, start 5 mm / 5 deg
    off (the landmark-only fit), surface points only and jointly with the landmarks.
    """
    skin, m1 = head()
    centre = skin.vertices.mean(axis=0)
    for seed in range(20):
        truth, pairs, _, pts, rng = clinical(500 + seed, n=80)
        start = perturb(truth, centre, rng)
        ang0, m1_0 = errors(truth, start, m1)
        for res in (refine_on_surface(start, pts, skin),
                    refine_on_surface(start, pts, skin, landmarks=pairs)):
            ang, mm = errors(truth, res.refined, centre)
            assert ang < 1.0 and mm < 1.0
            assert ang < ang0 and errors(truth, res.refined, m1)[1] < m1_0


def test_joint_fit_warns_about_a_mis_touched_landmark():
    skin, _ = head()
    truth, (img, trk), fit, pts, rng = clinical(21)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the clean set raises no warning
        refine_on_surface(fit, pts, skin, landmarks=(img, trk))
    bad = trk.copy()
    bad[1] += [0.0, 12.0, 0.0]  # LPA touched 12 mm off
    with pytest.warns(RegistrationWarning, match="landmark 1 is .* from the joint fit"):
        res = refine_on_surface(fit, pts, skin, landmarks=(img, bad))
    assert res.landmark_rms_after_mm > 4
