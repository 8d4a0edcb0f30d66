"""Grids projected on the scalp and continuous paths with stimulation-driven speed."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from stimnav.planning.targets.grids import make_grid, parse_grid_shape
from stimnav.planning.placement.paths import plan_path, stimulation_speed_mm_s
from stimnav.planning.placement.scalp import rotation_angle_deg, surface_of
from stimnav.planning.subject.model import load_subject

M1 = np.array([-38.0, -20.0, 58.0])
FIVE = np.array([[-40, -20, 60], [-30, -5, 65], [-15, 10, 68], [0, 15, 70], [20, 5, 66.0]])


@pytest.fixture(scope="module")
def head():
    s = load_subject("colin27")
    return s, surface_of(s.skin)


def test_50_point_grid(head):
    s, skin = head
    g = make_grid(skin, "M1", M1, 5, 10, 5.0, angle_deg=-45.0, orientation_deg=10.0)
    pl = g.placement
    assert len(g.names) == 50 and len(set(g.names)) == 50
    # the tangent-plane lattice is exact
    P = g.plane_mm.reshape(5, 10, 3)
    np.testing.assert_allclose(np.linalg.norm(np.diff(P, axis=1), axis=2), 5.0, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(np.diff(P, axis=0), axis=2), 5.0, atol=1e-9)
    # on the scalp, projection along the seed normal stretches spacing only slightly
    Q = pl.contact_mm.reshape(5, 10, 3)
    d = np.r_[np.linalg.norm(np.diff(Q, axis=1), axis=2).ravel(), np.linalg.norm(np.diff(Q, axis=0), axis=2).ravel()]
    assert 4.9 < d.min() and d.max() < 5.6
    # every node on the scalp, coil axis through its target, tangent to the patch
    _, dist, _ = trimesh.proximity.closest_point(s.skin, pl.image_from_tool[:, :3, 3])
    assert dist.max() < 0.5
    assert pl.residuals["axis_to_target_mm"].max() <= 0.1
    assert pl.residuals["normal_angle_deg"].max() <= 2.0
    # targets at the seed's depth, inside the head
    seed_depth = pl.residuals["depth_mm"][np.argmin(np.linalg.norm(g.plane_mm - g.plane_mm.mean(0), axis=1))]
    np.testing.assert_allclose(pl.residuals["depth_mm"], seed_depth, atol=1e-6)
    assert s.skin.contains(g.targets_mm).all()
    # orientation smooth across the grid: neighbours differ by little
    R = pl.image_from_tool[:, :3, :3].reshape(5, 10, 3, 3)
    step = rotation_angle_deg(R[:, :-1].reshape(-1, 3, 3), R[:, 1:].reshape(-1, 3, 3))
    assert step.max() < 6.0


@pytest.mark.slow
def test_grid_targets_on_the_cortex(head):
    s, skin = head
    g = make_grid(skin, "M1", M1, 3, 3, 8.0, target_on="cortex", cortex=s.cortex)
    _, dist, _ = trimesh.proximity.closest_point(s.cortex, g.targets_mm)
    assert dist.max() < 1e-6
    assert g.placement.residuals["axis_to_target_mm"].max() <= 0.1


def test_grid_input_errors(head):
    _, skin = head
    assert parse_grid_shape("5x10") == (5, 10)
    for bad in ("5", "0x3", "ax3", "5x"):
        with pytest.raises(ValueError, match="ROWSxCOLS"):
            parse_grid_shape(bad)
    with pytest.raises(ValueError, match="spacing"):
        make_grid(skin, "s", M1, 3, 3, 0.0)


def test_speed_formula():
    # 5 mm between points, 10 pulses at 1 Hz: 10 s per point -> 0.5 mm/s
    assert stimulation_speed_mm_s(5.0, 1.0, 10) == pytest.approx(0.5)
    assert stimulation_speed_mm_s(2.0, 20.0, 4) == pytest.approx(10.0)
    with pytest.raises(ValueError, match="frequency"):
        stimulation_speed_mm_s(5.0, 0.0, 10)
    with pytest.raises(ValueError, match="pulses"):
        stimulation_speed_mm_s(5.0, 1.0, 0)


@pytest.mark.parametrize("per_point, curve", [(1, "spline"), (4, "spline"), (1, "geodesic")])
def test_path_through_5_targets(head, per_point, curve):
    s, skin = head
    F, N, sp = 5.0, 10, 4.0
    p = plan_path(skin, [f"t{i}" for i in range(5)], FIVE, [-45, -30, 0, 20, 45], spacing_mm=sp,
                  frequency_hz=F, pulses_per_point=N, samples_per_point=per_point, curve=curve)
    speed = sp / (N / F)
    assert p.speed_mm_s == pytest.approx(speed)
    dt = np.diff(p.time_s)
    step = sp / per_point
    # every full step takes step / speed seconds; only the last one may be shorter
    np.testing.assert_allclose(dt[:-1], step / speed, rtol=1e-12)
    assert 0 < dt[-1] <= step / speed + 1e-12
    np.testing.assert_allclose(np.diff(p.arc_mm) / dt, speed, rtol=1e-9)
    # the contacts really are `step` apart on the scalp (chords of a curved path)
    chord = np.linalg.norm(np.diff(p.placement.contact_mm, axis=0), axis=1)
    assert np.all(np.abs(chord[:-1] - step) < 0.1 * step)
    # the path goes through every target's scalp point
    for c in p.node_placement.contact_mm:
        assert np.linalg.norm(p.polyline_mm - c, axis=1).min() < 1e-9
    # it lies on the scalp, and every sample keeps Zorn's constraints
    _, dist, _ = trimesh.proximity.closest_point(s.skin, p.placement.image_from_tool[:, :3, 3])
    assert dist.max() < 0.5
    assert p.placement.residuals["axis_to_target_mm"].max() <= 0.1
    assert p.placement.residuals["normal_angle_deg"].max() <= 2.0
    # smooth orientation: no jump between samples (per mm of travel, bounded and even)
    R = p.placement.image_from_tool[:, :3, :3]
    rot = rotation_angle_deg(R[:-1], R[1:]) / np.diff(p.arc_mm)
    assert rot.max() < 2.5  # deg per mm
    assert rot.max() < 2.5 * np.median(rot)
    # self-rotation follows the targets' angles at the nodes
    for a, arc in zip([-45, -30, 0, 20, 45], p.node_arc_mm):
        k = int(np.argmin(np.abs(p.arc_mm - arc)))
        if abs(p.arc_mm[k] - arc) < 1e-9:
            assert p.placement.residuals["angle_deg"][k] == pytest.approx(a, abs=1e-6)
    assert p.duration_s == pytest.approx(p.length_mm / speed)


def test_path_angle_wraps_the_short_way(head):
    _, skin = head
    p = plan_path(skin, ["a", "b"], FIVE[:2], [170, -170], spacing_mm=2, frequency_hz=1, pulses_per_point=1)
    a = np.unwrap(np.radians(p.placement.residuals["angle_deg"]))
    assert np.ptp(np.degrees(a)) < 25  # 20 deg the short way, not 340 the long way


def test_path_needs_two_targets(head):
    _, skin = head
    with pytest.raises(ValueError, match="at least 2"):
        plan_path(skin, ["a"], FIVE[:1], 0, spacing_mm=2, frequency_hz=1, pulses_per_point=1)


def _turn_deg(line, i, reach_mm=3.0):
    """Direction change of a polyline across point i, over +-reach_mm of arc."""
    d = np.linalg.norm(line - line[i], axis=1)
    before = line[max(j for j in range(i) if d[j] >= reach_mm)]
    after = line[min(j for j in range(i + 1, len(line)) if d[j] >= reach_mm)]
    a, b = line[i] - before, after - line[i]
    return np.degrees(np.arccos(a @ b / np.linalg.norm(a) / np.linalg.norm(b)))


def test_spline_path_has_no_corners_at_the_targets(head):
    # a zig-zag: the geodesic turns sharply at the middle targets, Zorn's spline does not
    _, skin = head
    zig = np.array([[-40, -30, 60], [-20, -10, 66], [-30, 10, 64], [-10, 25, 64.0]])
    kw = dict(spacing_mm=2, frequency_hz=1, pulses_per_point=1)
    geo = plan_path(skin, list("abcd"), zig, 0.0, curve="geodesic", **kw)
    spl = plan_path(skin, list("abcd"), zig, 0.0, curve="spline", **kw)
    for k in (1, 2):
        i_geo = int(np.argmin(np.linalg.norm(geo.polyline_mm - geo.node_placement.contact_mm[k], axis=1)))
        i_spl = int(np.argmin(np.linalg.norm(spl.polyline_mm - spl.node_placement.contact_mm[k], axis=1)))
        turn_geo, turn_spl = _turn_deg(geo.polyline_mm, i_geo), _turn_deg(spl.polyline_mm, i_spl)
        assert turn_geo > 30 and turn_spl < turn_geo / 3, (turn_geo, turn_spl)
        print(f"turn at target {k}: geodesic {turn_geo:.1f} deg, spline {turn_spl:.1f} deg")
    # and the spline lies on the scalp too
    import trimesh

    _, dist, _ = trimesh.proximity.closest_point(head[0].skin, spl.polyline_mm)
    assert dist.max() < 0.05
    with pytest.raises(ValueError, match="curve"):
        plan_path(skin, list("ab"), zig[:2], 0.0, curve="bezier", **kw)
