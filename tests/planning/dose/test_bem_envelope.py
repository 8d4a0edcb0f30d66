"""The brain/CSF boundary made from the cortex (issue 26, planning.dose.bem_envelope): a closed,
smooth envelope that encloses every cortical read-out point with a margin and lies inside the
inner skull; clipped where the skull comes close; refused only when the cortex is not inside
the skull. The four-compartment head built on it follows the closed form on shells (where no
conductivity matters), and its cache is rebuilt when the cortex changes."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from stimnav.planning.dose import bem_envelope
from stimnav.planning.dose.bem_head import BemError, _winding_number, check_nested, subject_head, subject_layers
from stimnav.planning.dose.bem_envelope import make_envelope
from stimnav.planning.subject.model import SubjectManifest, load_subject, write_manifest
from stimnav.registration.mesh_distance import closest_point
from tests.conftest import assert_one_line_error, run_cli


def _folded(radius_mm: float, amplitude_mm: float, lobes: int = 5, sub: int = 4) -> trimesh.Trimesh:
    """A sphere with gyri: r = R + a sin(k theta) cos(k phi) (its sulci ~ 2 a deep)."""
    m = trimesh.creation.icosphere(sub, 1.0)
    v = np.asarray(m.vertices)
    th, ph = np.arccos(np.clip(v[:, 2], -1, 1)), np.arctan2(v[:, 1], v[:, 0])
    r = radius_mm + amplitude_mm * np.sin(lobes * th) * np.cos(lobes * ph)
    return trimesh.Trimesh(v * r[:, None], m.faces, process=False)


@pytest.fixture(scope="module")
def small_head():
    cortex = _folded(30.0, 3.0, lobes=12, sub=5)  # sulci ~8 mm wide, 6 mm deep
    skull = trimesh.creation.icosphere(3, 40.0)
    return cortex, skull, make_envelope(cortex, skull, faces=1280)


def test_the_envelope_encloses_the_cortex_with_a_margin_inside_the_skull(small_head):
    cortex, skull, env = small_head
    m = env.mesh
    assert m.is_watertight and m.body_count == 1 and m.volume > 0 and len(m.faces) <= 1300
    assert env.csf_points == 0
    w = _winding_number(np.asarray(cortex.vertices), np.asarray(m.vertices), np.asarray(m.faces))
    assert np.all(w > 0.5)  # every read-out point inside the brain compartment
    assert env.min_margin_mm >= 1.0  # ... and not on its charged sheet (MARGIN_MM 2, less the decimation's chords)
    check_nested([("inner skull", skull), ("brain envelope", m)])  # strictly inside the skull
    assert env.min_gap_mm >= bem_envelope.MIN_MM
    # sulci filled: the envelope is far smoother than the cortex (sulci narrower than the closing ball's 12 mm)
    # over the sulci: their fundi lie deeper under it than the crowns (by 3 of the 6 mm sulcal depth here)
    rc = np.linalg.norm(cortex.vertices, axis=1)
    _, d, _ = closest_point(m, np.asarray(cortex.vertices))
    assert np.median(d[rc < 27.5]) > np.median(d[rc > 32.5]) + 2.0


@pytest.mark.slow  # over a second in the quick loop
def test_where_the_skull_comes_close_the_envelope_is_clipped_not_refused():
    """Gyri that reach within 1 mm of the inner skull: the envelope keeps inside the skull; the
    points closer than 2 MIN_MM are left in the CSF layer and counted, the others enclosed."""
    cortex = _folded(34.0, 5.5)  # crowns at 39.5 mm, the skull at 40.5
    skull = trimesh.creation.icosphere(3, 40.5)
    env = make_envelope(cortex, skull, faces=1280)
    check_nested([("inner skull", skull), ("brain envelope", env.mesh)])
    w = _winding_number(np.asarray(cortex.vertices), np.asarray(env.mesh.vertices), np.asarray(env.mesh.faces))
    assert env.csf_points == int((w < 0.5).sum())
    assert 0 < env.csf_points < 0.25 * len(cortex.vertices)
    _, d, _ = closest_point(skull, np.asarray(cortex.vertices)[w < 0.5])
    assert d.max() < 2 * bem_envelope.MARGIN_MM + 1.0  # only points near the skull are left out


def test_a_cortex_outside_the_inner_skull_is_refused_in_one_line():
    with pytest.raises(BemError, match="outside the inner skull") as e:
        make_envelope(trimesh.creation.icosphere(2, 45.0), trimesh.creation.icosphere(2, 40.0))
    assert "\n" not in str(e.value)


def _cortex_only_folder(folder, cortex_r=75.0):
    """Shells like the spheres head's but, like Colin 27 and built heads, no brain surface of its
    own: the cortex the field is read on is the only surface inside the inner skull."""
    folder.mkdir(parents=True, exist_ok=True)
    meshes = {"skin": (3, 94.0), "scalp_bem": (3, 94.0), "outer_skull": (2, 88.0), "inner_skull": (2, 82.0),
              "cortex": (3, cortex_r)}
    for role, (sub, r) in meshes.items():
        trimesh.creation.icosphere(sub, r).export(folder / f"{role}.ply")
    write_manifest(folder, SubjectManifest(name="cortex-shells", meshes={k: f"{k}.ply" for k in meshes},
                                           landmarks={"nasion": [0, 94, 0], "lpa": [-94, 0, 0], "rpa": [94, 0, 0]}))
    return folder


def test_a_cortex_outside_the_inner_skull_exits_2_from_the_cli(tmp_path):
    folder = _cortex_only_folder(tmp_path / "x", cortex_r=85.0)
    r = run_cli("efield", "--subject", str(folder), "--target=10,5,70", "--coil", "fig8-70", "--model", "bem")
    assert_one_line_error(r, "outside the inner skull")


@pytest.mark.slow  # builds two four-compartment heads (~10 s)
def test_four_compartments_from_the_cortex_follow_the_closed_form_and_are_cached(tmp_path):
    from benchmarks.bench_bem import sphere_pose, spheres_errors
    from stimnav.planning.dose.coil_models import get_coil
    from stimnav.planning.dose.sphere import Sphere, efield_at

    folder = _cortex_only_folder(tmp_path / "s")
    s = load_subject(folder)
    names = [n for n, _, _ in subject_layers(s)]
    assert len(names) == 4 and names[-1].startswith("brain_envelope")
    assert [n for n, _, _ in subject_layers(s, csf=False)] == ["scalp", "outer_skull", "inner_skull"]
    head = subject_head(s)
    assert head.precompute_s > 0 and len(head.surfaces) == 4
    assert head.notes["csf_points"] == 0 and head.notes["envelope_margin_mm"] > 1.0
    # spherical shells whatever the conductivities: the closed form, as coarse meshes and an envelope
    # that is a sphere only to the voxels' ~0.5 mm allow (3.7 % of the peak measured; 0.9 % without it)
    coil, T = get_coil("fig8-70"), sphere_pose()
    pts = np.asarray(s.cortex.vertices)
    ref = efield_at(pts, T, coil, 1.0, Sphere(np.zeros(3), 82.0), exact=True)
    assert spheres_errors(head.efield(pts, T, coil), ref)["vec_over_peak"] < 0.05
    # the cache: read again without a precompute (the envelope too) ...
    again = subject_head(load_subject(folder))
    assert again.precompute_s == 0.0 and again.notes == head.notes
    assert np.array_equal(again.surfaces[3][0], head.surfaces[3][0])
    # ... and rebuilt, with a new envelope, when the cortex changes
    trimesh.creation.icosphere(3, 72.0).export(folder / "cortex.ply")
    rebuilt = subject_head(load_subject(folder))
    assert rebuilt.precompute_s > 0 and rebuilt.key != head.key
    assert np.linalg.norm(rebuilt.surfaces[3][0], axis=1).mean() < np.linalg.norm(head.surfaces[3][0], axis=1).mean() - 2.0
    assert len(list((folder / "bem").glob("bem-*.npz"))) == 1
