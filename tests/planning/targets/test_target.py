"""Targets: ray picks, CSV reading, validation, and the angle convention."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from stimnav.planning.placement.scalp import angle_of, handle_direction, reference_direction
from stimnav.planning.subject.model import load_subject
from stimnav.planning.targets.target import Target, TargetError, pick, read_targets_csv, target_from_click, validate_targets


@pytest.fixture(scope="module")
def subject():
    s = load_subject("colin27")
    s.skin
    return s


def test_pick_returns_the_nearest_hit_on_a_box():
    box = trimesh.creation.box(extents=(100, 100, 100))  # faces at +-50
    # from outside above: the top face, not the bottom one
    p = pick(box, [10, -5, 200], [0, 0, -1])
    np.testing.assert_allclose(p, [10, -5, 50], atol=1e-6)
    # oblique ray: hit lies on the ray at the first face it crosses
    o, d = np.array([-200.0, 0, 0]), np.array([1.0, 0.2, 0.0])
    p = pick(box, o, d)
    assert abs(p[0] + 50) < 1e-6 and abs(p[1] - 150 * 0.2) < 1e-6


def test_pick_on_the_skin_is_on_the_surface_and_first(subject):
    skin = subject.skin
    o = np.array([0.0, -20.0, 250.0])
    d = np.array([0.1, 0.05, -1.0])
    p = pick(skin, o, d)
    _, dist, _ = trimesh.proximity.closest_point(skin, p[None])
    assert dist[0] < 1e-6
    locs, _, _ = skin.ray.intersects_location(o[None], (d / np.linalg.norm(d))[None], multiple_hits=True)
    assert np.linalg.norm(p - o) <= np.linalg.norm(locs - o, axis=1).min() + 1e-6
    t = target_from_click(skin, o, d, "vertex-click")
    assert t.name == "vertex-click" and np.allclose(t.point_mm, p)


def test_pick_miss_is_a_clear_error(subject):
    with pytest.raises(TargetError, match="misses"):
        pick(subject.skin, [0, 0, 300], [0, 0, 1])


def test_csv_forms_header_comments(tmp_path):
    f = tmp_path / "t.csv"
    f.write_text(
        "name,x,y,z,entry_x,entry_y,entry_z,angle_deg\n"
        "# a comment\n"
        "a,1,2,3\n"
        "b,1,2,3,-45\n"
        "\n"
        "c,1,2,3,4,5,6\n"
        "d,1,2,3,4,5,6,30\n"
    )
    ts = read_targets_csv(f, tool="transducer")
    assert [t.name for t in ts] == ["a", "b", "c", "d"]
    assert ts[0].entry_mm is None and ts[0].angle_deg == 0.0
    assert ts[1].angle_deg == -45.0 and ts[1].entry_mm is None
    assert np.allclose(ts[2].entry_mm, [4, 5, 6]) and ts[2].angle_deg == 0.0
    assert np.allclose(ts[3].entry_mm, [4, 5, 6]) and ts[3].angle_deg == 30.0
    assert all(t.tool == "transducer" for t in ts)


@pytest.mark.parametrize(
    "text, words",
    [
        ("a,1,2\n", ["t.csv:1", "fields"]),
        ("a,1,2,3\nb,1,x,3\n", ["t.csv:2", "'x'", "not a number"]),
        ("a,1,2,3\na,4,5,6\n", ["t.csv:2", "repeats line 1"]),
        ("a,1,nan,3\n", ["t.csv:1", "finite"]),
        ("a,1,2,3,1,2,3\n", ["t.csv:1", "entry equals the target"]),
        (",1,2,3\n", ["t.csv:1", "empty target name"]),
        ("# nothing\n", ["no targets"]),
    ],
)
def test_csv_errors_name_file_and_line(tmp_path, text, words):
    f = tmp_path / "t.csv"
    f.write_text(text)
    with pytest.raises(TargetError) as e:
        read_targets_csv(f)
    msg = str(e.value)
    assert "\n" not in msg
    for w in words:
        assert w in msg, (w, msg)


def test_csv_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError):
        read_targets_csv(tmp_path / "nope.csv")


def test_validate_targets_outside_head(subject):
    inside = Target("m1", [-38, -20, 58])
    validate_targets([inside], subject.skin)
    with pytest.raises(TargetError, match=r"'far'.*outside the head"):
        validate_targets([inside, Target("far", [0, 0, 150])], subject.skin)
    with pytest.raises(TargetError, match="twice"):
        validate_targets([inside, Target("m1", [0, 0, 0])], subject.skin)


def test_target_rejects_bad_values():
    with pytest.raises(TargetError, match="three numbers"):
        Target("a", [1, 2])
    with pytest.raises(TargetError, match="finite"):
        Target("a", [1, 2, 3], angle_deg=float("nan"))
    with pytest.raises(TargetError, match="coil or transducer"):
        Target("a", [1, 2, 3], tool="laser")


def test_angle_convention_on_the_vertex_and_the_side():
    up = np.array([[0.0, 0.0, 1.0]])
    # zero: posterior; +90 deg: to the right (+x), counter-clockwise seen from above
    np.testing.assert_allclose(handle_direction(up, 0.0), [[0, -1, 0]], atol=1e-12)
    np.testing.assert_allclose(handle_direction(up, np.pi / 2), [[1, 0, 0]], atol=1e-12)
    # left M1 convention: -45 deg points posterolateral (back and to the left)
    h = handle_direction(up, np.radians(-45))[0]
    assert h[0] < 0 and h[1] < 0
    # on the left side of the head (normal -x) the reference is still posterior
    left = np.array([[-1.0, 0.0, 0.0]])
    np.testing.assert_allclose(reference_direction(left), [[0, -1, 0]], atol=1e-12)
    # forehead/occiput fallbacks: superior / inferior
    np.testing.assert_allclose(reference_direction(np.array([[0.0, 1.0, 0.0]])), [[0, 0, 1]], atol=1e-12)
    np.testing.assert_allclose(reference_direction(np.array([[0.0, -1.0, 0.0]])), [[0, 0, -1]], atol=1e-12)
    # round trip over random normals and angles
    rng = np.random.default_rng(3)
    n = rng.normal(size=(200, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    a = rng.uniform(-np.pi, np.pi, 200)
    h = handle_direction(n, a)
    assert np.allclose(np.einsum("ij,ij->i", h, n), 0, atol=1e-12)
    np.testing.assert_allclose(angle_of(n, h), a, atol=1e-9)
