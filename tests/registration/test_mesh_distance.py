"""registration.mesh_distance.closest_point: the exact closest points on a mesh, against
distances known by construction and against trimesh's own closest_point on real surfaces."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from stimnav.planning.subject.meshio import load_mesh
from stimnav.planning.subject.model import load_subject
from stimnav.registration.mesh_distance import closest_point
from tests.conftest import reference


def test_a_box_gives_the_distances_of_its_faces_edges_and_corners():
    box = trimesh.creation.box((20.0, 40.0, 60.0))  # corners at +-10, +-20, +-30
    pts = np.array([[0, 0, 35.0], [0, 0, 0.0], [13, 24, 0], [14, 23, 34], [5, -21, 10], [-10, 20, 30]])
    want = [5.0, 10.0, 5.0, np.sqrt(16 + 9 + 16), 1.0, 0.0]
    foot, d, tri = closest_point(box, pts)
    assert np.allclose(d, want, atol=1e-12)
    assert np.allclose(foot[0], [0, 0, 30]) and np.allclose(foot[3], [10, 20, 30]) and np.allclose(foot[4], [5, -20, 10])
    # the triangle named holds the point
    _, d_tri, _ = closest_point(trimesh.Trimesh(box.vertices, box.faces[tri[:1]]), foot[:1])
    assert d_tri[0] < 1e-12


def test_a_point_over_a_large_triangle_among_small_ones():
    """A decimated skin's shape: one flat triangle 100 mm across beside 1 mm ones; the point
    above its middle is nearest to it, not to the small triangles' ball."""
    small = trimesh.creation.icosphere(4, 5.0)
    small.apply_translation([0, 0, -20.0])
    big = trimesh.Trimesh([[-50, -30, 0], [50, -30, 0], [0, 60, 0.0]], [[0, 1, 2]])
    m = trimesh.util.concatenate([small, big])
    foot, d, tri = closest_point(m, np.array([[0.0, 0.0, 7.0], [0.0, 0.0, -9.0]]))
    assert np.allclose(d, [7.0, 6.0]) and np.allclose(foot[0], [0, 0, 0])
    assert tri[0] == len(m.faces) - 1 and tri[1] < len(small.faces)


def test_an_edited_mesh_is_indexed_again():
    m = trimesh.creation.icosphere(2, 10.0)
    assert closest_point(m, [[0, 0, 30.0]])[1][0] == pytest.approx(20.0, abs=0.05)
    m.vertices = m.vertices * 2.0
    assert closest_point(m, [[0, 0, 30.0]])[1][0] == pytest.approx(10.0, abs=0.1)


@pytest.mark.parametrize("which", ["skin", "cortex"])
def test_real_surfaces_agree_with_trimesh(which):
    """Colin 27's skin (decimated: flat triangles 40 mm across among 1.6 mm ones) and SPM12's
    cortex, points near and far: the distances of trimesh.proximity.closest_point to 1e-6 mm (their
    formulas round differently on sliver triangles: 1.2e-9 mm seen)."""
    m = load_subject("colin27").skin if which == "skin" else load_mesh(reference("colin27", "cortex_20484.surf.gii"))
    rng = np.random.default_rng(3)
    pts = np.concatenate([m.vertices[rng.choice(len(m.vertices), 120)] + rng.normal(scale=s, size=(120, 3)) for s in (0.3, 4.0, 40.0)])
    foot, d, tri = closest_point(m, pts)
    _, want, _ = trimesh.proximity.closest_point(m, pts)
    assert np.abs(d - want).max() < 1e-6
    assert np.allclose(np.linalg.norm(foot - pts, axis=1), d)
    # each foot lies on the triangle named: its distance to that triangle alone is 0
    corners = m.vertices[m.faces[tri]]
    n = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    assert np.abs(np.einsum("ij,ij->i", foot - corners[:, 0], n)).max() < 1e-9


def test_no_points_and_no_triangles():
    m = trimesh.creation.icosphere(1, 1.0)
    foot, d, tri = closest_point(m, np.zeros((0, 3)))
    assert foot.shape == (0, 3) and d.shape == (0,) and tri.shape == (0,)
    with pytest.raises(ValueError, match="no triangles"):
        closest_point(trimesh.Trimesh(np.zeros((0, 3)), np.zeros((0, 3), int)), [[0, 0, 0.0]])
