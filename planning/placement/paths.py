"""Continuous coil paths over the scalp through ordered targets (Zorn et al. 2012, Sec. V-B).

Zorn plans a continuous rTMS path in three steps: a scalp point per cortical target, a
smooth curve between them, and sampling "with the reference velocity at each sampled point
derived from the stimulation frequency and the imposed number of pulses per stimulation
point". Here:

1. Each target gets its coil placement (`planning.placement.coil`): scalp contact s_i, depth d_i.
2. The curve (`curve="spline"`, Zorn's choice): a cubic spline (scipy `CubicSpline`)
   through the contacts, parameterised by the scalp geodesic distance between them
   (potpourri3d's edge-flip geodesic solver on the skin mesh), densely sampled and
   projected back onto the scalp along the patch normal, so the path is smooth through
   the targets (no corner: the robot need not stop) and lies on the scalp.
   `curve="geodesic"` keeps the piecewise geodesic itself (shortest, with corners).
3. Stimulation points lie every `spacing_mm` of arc along the curve. Each receives
   `pulses_per_point` pulses at `frequency_hz`, i.e. it takes N / F seconds, during which
   the coil moves on by one spacing:

       speed_mm_s = spacing_mm / (pulses_per_point / frequency_hz)

   Samples are taken `samples_per_point` times per spacing (1: one sample per
   stimulation point); sample k is at arc a_k and time a_k / speed. Speed is measured
   along the scalp contact path (the coil centre, lifted by a gap, moves a little faster
   over convex scalp).
4. At each sample the contact is re-projected onto the scalp along the patch normal, the
   target is interpolated at the interpolated depth below it, and the coil pose keeps
   Zorn's constraints there. The self-rotation `angle_deg` is interpolated along the arc
   between the targets' angles (the shorter way round), so orientation changes smoothly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stimnav.planning.placement.coil import CoilGeometry, CoilPlacement, coil_poses_at, place_coils
from stimnav.planning.placement.scalp import Surface


@dataclass
class Path:
    names: list[str]
    node_names: list[str]
    arc_mm: np.ndarray  # (M,) arc length of each sample along the scalp path
    time_s: np.ndarray  # (M,)
    speed_mm_s: float
    spacing_mm: float
    frequency_hz: float
    pulses_per_point: int
    node_arc_mm: np.ndarray  # (K,) arc length at each ordered target
    polyline_mm: np.ndarray  # the scalp curve (P, 3)
    targets_mm: np.ndarray  # (M, 3) interpolated targets under the samples
    placement: CoilPlacement  # (M) poses
    node_placement: CoilPlacement  # (K) poses at the ordered targets

    @property
    def length_mm(self) -> float:
        return float(self.node_arc_mm[-1])

    @property
    def duration_s(self) -> float:
        return self.length_mm / self.speed_mm_s


def stimulation_speed_mm_s(spacing_mm: float, frequency_hz: float, pulses_per_point: int) -> float:
    """Zorn 2012 Sec. V-B: each stimulation point gets N pulses at F Hz (N / F seconds)
    while the coil advances one spacing."""
    if not (np.isfinite(frequency_hz) and frequency_hz > 0):
        raise ValueError(f"stimulation frequency must be > 0 Hz (got {frequency_hz})")
    if not (int(pulses_per_point) == pulses_per_point and pulses_per_point >= 1):
        raise ValueError(f"pulses per point must be a whole number >= 1 (got {pulses_per_point})")
    if not (np.isfinite(spacing_mm) and spacing_mm > 0):
        raise ValueError(f"path spacing must be > 0 mm (got {spacing_mm})")
    return float(spacing_mm) * float(frequency_hz) / float(pulses_per_point)


def scalp_geodesic(skin: Surface, points_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A polyline on the skin through the given surface points, geodesic between each
    pair: (polyline (P, 3), index of each given point in it)."""
    solver = skin.geodesic_solver()
    p = np.atleast_2d(points_mm)
    _, vi = skin.vertex_tree.query(p)
    pieces = [p[:1]]
    is_node = [np.ones(1, bool)]
    for k in range(len(p) - 1):
        if vi[k] != vi[k + 1]:
            seg = np.asarray(solver.find_geodesic_path(int(vi[k]), int(vi[k + 1])), float)
            inner = seg[1:-1]
        else:
            inner = np.empty((0, 3))
        pieces += [inner, p[k + 1 : k + 2]]
        is_node += [np.zeros(len(inner), bool), np.ones(1, bool)]
    line = np.concatenate(pieces)
    node = np.concatenate(is_node)
    # drop repeated points (a node on its nearest vertex) but never a node
    keep = np.r_[True, np.linalg.norm(np.diff(line, axis=0), axis=1) > 1e-9] | node
    line, node = line[keep], node[keep]
    return line, np.flatnonzero(node)


def _spline_on_scalp(
    skin: Surface, geodesic: np.ndarray, node_idx: np.ndarray, radius_mm: float, step_mm: float = 0.5
) -> tuple[np.ndarray, np.ndarray]:
    """Zorn's cubic spline through the nodes, parameterised by geodesic arc length,
    projected onto the scalp: (polyline, node indices)."""
    from scipy.interpolate import CubicSpline

    cum = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(geodesic, axis=0), axis=1))]
    u_nodes = cum[node_idx]
    keep = np.r_[True, np.diff(u_nodes) > 1e-9]  # coincident nodes would break the spline
    spline = CubicSpline(u_nodes[keep], geodesic[node_idx][keep], bc_type="natural")
    u = np.unique(np.r_[np.arange(0.0, u_nodes[-1], step_mm), u_nodes])
    p = spline(u)
    q = skin.project_along(p, skin.patch_normal(p, radius_mm), lift_mm=10.0)
    miss = ~np.all(np.isfinite(q), axis=1)
    q[miss] = p[miss]
    idx = np.searchsorted(u, u_nodes)
    q[idx] = geodesic[node_idx]  # the nodes exactly (they are on the scalp already)
    return q, idx


def plan_path(
    skin: Surface,
    names: list[str],
    targets_mm: np.ndarray,
    angles_deg,
    *,
    spacing_mm: float,
    frequency_hz: float,
    pulses_per_point: int,
    samples_per_point: int = 1,
    geometry: CoilGeometry = CoilGeometry(),
    prefix: str = "path",
    curve: str = "spline",
) -> Path:
    t = np.atleast_2d(np.asarray(targets_mm, float))
    if len(t) < 2:
        raise ValueError("a path needs at least 2 ordered targets")
    if not (int(samples_per_point) == samples_per_point and samples_per_point >= 1):
        raise ValueError("samples per point must be a whole number >= 1")
    speed = stimulation_speed_mm_s(spacing_mm, frequency_hz, pulses_per_point)
    ang = np.broadcast_to(np.asarray(angles_deg, float), (len(t),))
    nodes = place_coils(skin, t, ang, geometry)
    if curve not in ("spline", "geodesic"):
        raise ValueError(f"path curve {curve!r}: use spline or geodesic")
    line, node_idx = scalp_geodesic(skin, nodes.contact_mm)
    if curve == "spline":
        line, node_idx = _spline_on_scalp(skin, line, node_idx, geometry.radius_mm)
    seg = np.linalg.norm(np.diff(line, axis=0), axis=1)
    cum = np.r_[0.0, np.cumsum(seg)]
    node_arc = cum[node_idx]
    length = cum[-1]
    step = spacing_mm / samples_per_point
    arcs = np.arange(0.0, length + 1e-9, step)
    if length - arcs[-1] > 1e-6:
        arcs = np.r_[arcs, length]
    pts = np.stack([np.interp(arcs, cum, line[:, i]) for i in range(3)], 1)
    n_guess = skin.patch_normal(pts, geometry.radius_mm)
    q = skin.project_along(pts, n_guess, lift_mm=10.0)
    bad = ~np.all(np.isfinite(q), axis=1)
    q[bad] = pts[bad]
    n = skin.patch_normal(q, geometry.radius_mm)
    depth_nodes = np.linalg.norm(nodes.contact_mm - t, axis=1)
    depth = np.interp(arcs, node_arc, depth_nodes)
    samples_t = q - depth[:, None] * n
    # unwrap node angles the shorter way, then interpolate along the arc
    a = np.radians(ang).copy()
    a = np.r_[a[0], a[0] + np.cumsum((np.diff(a) + np.pi) % (2 * np.pi) - np.pi)]
    a_s = np.interp(arcs, node_arc, a)
    placement = coil_poses_at(skin, q, n, samples_t, a_s, geometry)
    names_s = [f"{prefix}_{k:04d}" for k in range(len(arcs))]
    return Path(
        names=names_s,
        node_names=list(names),
        arc_mm=arcs,
        time_s=arcs / speed,
        speed_mm_s=speed,
        spacing_mm=float(spacing_mm),
        frequency_hz=float(frequency_hz),
        pulses_per_point=int(pulses_per_point),
        node_arc_mm=node_arc,
        polyline_mm=line,
        targets_mm=samples_t,
        placement=placement,
        node_placement=nodes,
    )


__all__ = ["Path", "plan_path", "scalp_geodesic", "stimulation_speed_mm_s"]
