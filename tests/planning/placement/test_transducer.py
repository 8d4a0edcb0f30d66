"""Transducer placement: focal point on target, entry lines, normal incidence vs brute force."""

from __future__ import annotations

import numpy as np
import pytest

from stimnav.planning.placement.scalp import surface_of
from stimnav.planning.subject.model import load_subject
from stimnav.planning.placement.transducer import TransducerGeometry, incidence, place_transducer


@pytest.fixture(scope="module")
def head():
    s = load_subject("colin27")
    cv = np.asarray(s.cortex.vertices)
    skin = surface_of(s.skin)
    d, _ = skin.vertex_tree.query(cv)
    pool = cv[(cv[:, 2] > 25) & (d < 25) & (d > 12)]
    targets = pool[np.random.default_rng(4).choice(len(pool), 6, replace=False)]
    return s, skin, targets


def brute_force_min_incidence(skin, t, g: TransducerGeometry, mode: str) -> float:
    """Every skin vertex within reach as the entry; the beam from it through the target
    must cross the skin first at that vertex."""
    lo, hi = g.reach_mm(mode)
    r = np.linalg.norm(skin.vertices - t, axis=1)
    c = np.flatnonzero((r >= lo) & (r <= hi))
    inc, _, dist = incidence(skin, t, (t - skin.vertices[c]) / r[c, None], g.aperture_mm / 2)
    first = np.abs(dist - r[c]) < 0.5
    return float(inc[first].min())


@pytest.mark.parametrize("mode", ["centroid", "near_edge", "far_edge"])
def test_focal_point_on_target(head, mode):
    _, skin, targets = head
    g = TransducerGeometry(max_standoff_mm=80.0)
    for t in targets:
        p = place_transducer(skin, t, g, focus_mode=mode, angle_deg=20.0)
        T = p.image_from_tool
        # the chosen point of the focal zone, computed from the pose alone
        aim = T[:3, 3] + g.aim_offset_mm(mode) * T[:3, 2]
        assert np.linalg.norm(aim - t) <= 0.1
        assert p.residuals["focus_to_target_mm"] <= 0.1
        # the focus is where the geometry says, along the beam into the head
        expected = {"centroid": 0.0, "near_edge": 20.0, "far_edge": -20.0}[mode]
        assert np.isclose((T[:3, 3] - t) @ T[:3, 2], expected, atol=1e-9)
        # the beam enters through the skin at the reported entry, heading inward
        assert (t - p.entry_mm) @ T[:3, 2] > 0
        assert np.isclose(p.residuals["standoff_mm"] + p.residuals["skin_to_target_mm"],
                          g.focal_distance_mm + g.aim_offset_mm(mode), atol=1e-6)
        assert np.isclose(p.residuals["angle_deg"], 20.0, atol=1e-9)


def test_given_entry_sets_the_beam(head):
    _, skin, targets = head
    t = targets[0]
    entry = t + np.array([-10.0, 5.0, 40.0])
    p = place_transducer(skin, t, entry_mm=entry)
    d = (t - entry) / np.linalg.norm(t - entry)
    np.testing.assert_allclose(p.image_from_tool[:3, 2], d, atol=1e-12)
    assert p.residuals["axis_to_target_mm"] < 1e-9
    # the reported skin entry lies on the entry->target line
    e = p.entry_mm
    assert np.linalg.norm(np.cross(e - t, d)) < 1e-6


def test_normal_incidence_within_1_deg_of_brute_force(head):
    _, skin, targets = head
    g = TransducerGeometry()
    for t in targets:
        p = place_transducer(skin, t, g)
        bf = brute_force_min_incidence(skin, t, g, "centroid")
        assert p.residuals["incidence_skin_deg"] <= bf + 1.0
        lo, hi = g.reach_mm("centroid")
        assert lo <= p.residuals["skin_to_target_mm"] <= hi


def test_normal_incidence_when_reach_binds(head):
    # a short standoff range forces a longer skin-to-target path than the normal one:
    # the optimum lies on the reach boundary, found by the search, not the fixed point
    _, skin, targets = head
    g = TransducerGeometry(min_standoff_mm=5.0, max_standoff_mm=20.0)  # skin-to-target 40-55 mm
    for t in targets[:3]:
        p = place_transducer(skin, t, g)
        bf = brute_force_min_incidence(skin, t, g, "centroid")
        assert bf > 5.0  # the constraint really binds here
        assert p.residuals["incidence_skin_deg"] <= bf + 1.0
        assert 40.0 - 1e-6 <= p.residuals["skin_to_target_mm"] <= 55.0 + 1e-6
        assert not p.warnings


def test_outer_skull_incidence_is_reported(head):
    s, skin, targets = head
    skull = surface_of(s.mesh("outer_skull"))
    p = place_transducer(skin, targets[1], skull=skull, skull_weight=1.0)
    assert "incidence_skull_deg" in p.residuals
    alone = place_transducer(skin, targets[1])
    inc_skull_alone = incidence(skull, targets[1], alone.image_from_tool[None, :3, 2], 15.0)[0][0]
    # optimising for both never does worse on the sum than the scalp-only choice
    assert (p.residuals["incidence_skin_deg"] + p.residuals["incidence_skull_deg"]
            <= alone.residuals["incidence_skin_deg"] + inc_skull_alone + 1e-6)


def test_unreachable_and_bad_geometry(head):
    _, skin, targets = head
    with pytest.raises(ValueError, match="cannot reach"):
        place_transducer(skin, targets[0], TransducerGeometry(focal_distance_mm=10.0, min_standoff_mm=9.0, max_standoff_mm=9.5))
    with pytest.raises(ValueError, match="positive"):
        TransducerGeometry(focal_distance_mm=-1)
    with pytest.raises(ValueError, match="focus mode"):
        TransducerGeometry().aim_offset_mm("middle")
    far = place_transducer(skin, targets[0], TransducerGeometry(min_standoff_mm=0, max_standoff_mm=5),
                           entry_mm=targets[0] + [0, 0, 60])
    assert far.warnings and "reach" in far.warnings[0]
