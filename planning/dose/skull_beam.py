"""The skull along a focused-ultrasound beam: where it enters and leaves the bone, how thick
the bone is, at what angles the beam meets it, and an estimate of what gets through.

Geometry (the beam axis as a straight line, as PlanTUS and BabelBrain report it): going
outward from the target along the beam, the first crossing of the inner skull is where
the beam leaves the bone (`exit_mm`), the first crossing of the outer skull is where it
enters (`entry_mm`). Per beam:

- `path_mm`: length of the axis inside the bone, |entry - exit|;
- `thickness_mm`: the bone's local thickness at the entry, along the outer surface's
  inward normal to the inner skull (independent of the beam's tilt: path ~ thickness /
  cos(incidence) on parallel tables);
- `incidence_outer_deg`, `incidence_inner_deg`: angle between the beam and the surface
  normal where it crosses (the normal interpolated from the mesh's vertex normals over the
  hit triangle), 0 = normal incidence.

Transmission (an ESTIMATE, labelled so everywhere): intensity transmitted by the
longitudinal wave through two fluid-fluid interfaces and the bone between, incoherently
(no layer resonance, no shear conversion, no diploe scattering): the plane-wave intensity
coefficient tau = 4 Z1 Z2 / (Z1 + Z2)^2 with normal impedances Z = rho c / cos(theta)
(Kinsler et al., Fundamentals of Acoustics, 4th ed., Sec. 6.3, Eq. 6.3.9-6.3.12) at the
outer surface (soft tissue -> bone, Snell refraction; 0 beyond the longitudinal critical
angle asin(c_tissue / c_bone) ~ 33 deg) and at the inner surface (bone -> brain, for the
refracted ray's angle to the inner normal), times exp(-2 alpha L) for amplitude
attenuation alpha over the refracted path L. Material defaults: bone c = 2800 m/s, rho =
1850 kg/m^3, alpha = 4 dB/cm at 500 kHz scaled linearly with frequency, scalp and brain
water-like (c = 1500 m/s, rho = 1000 kg/m^3): the media of the ITRUSST benchmark (Aubry et
al. 2022, J Acoust Soc Am 152:1003); all are `Media` parameters. Hayner & Hynynen 2001 (J Acoust Soc Am 110:3319) show
what such a longitudinal-only plane-wave model leaves out (shear transmission above the
critical angle, layer resonances): use it to rank entries, not as a dose.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stimnav.planning.files.atomic_write import atomic_open
from stimnav.planning.placement.scalp import Surface

_EPS_MM = 1e-3


@dataclass(frozen=True)
class Media:
    c_tissue_m_s: float = 1500.0
    rho_tissue_kg_m3: float = 1000.0
    c_bone_m_s: float = 2800.0
    rho_bone_kg_m3: float = 1850.0
    c_brain_m_s: float = 1500.0
    rho_brain_kg_m3: float = 1000.0
    alpha_bone_db_cm_at_500khz: float = 4.0


@dataclass
class SkullCrossing:
    """Arrays over N beams (NaN where a beam misses a surface)."""

    entry_mm: np.ndarray  # (N, 3) on the outer skull
    exit_mm: np.ndarray  # (N, 3) on the inner skull
    thickness_mm: np.ndarray
    path_mm: np.ndarray
    incidence_outer_deg: np.ndarray
    incidence_inner_deg: np.ndarray
    transmission_estimate: np.ndarray  # intensity fraction, 0..1

    def row(self, i: int) -> dict:
        """One beam's figures as the plan file stores them (None where not defined)."""
        out = {}
        for k in ("thickness_mm", "incidence_outer_deg", "incidence_inner_deg", "path_mm", "transmission_estimate"):
            v = float(getattr(self, k)[i])
            out[k] = v if np.isfinite(v) else None
        return out


def smooth_normals(surface: Surface, points: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Vertex normals interpolated barycentrically over the hit faces (unit, outward)."""
    import trimesh

    f = surface.faces[faces]
    tri = surface.vertices[f]
    bary = trimesh.triangles.points_to_barycentric(tri, points)
    vn = np.asarray(surface.mesh.vertex_normals, float)[f]
    n = np.einsum("ij,ijk->ik", bary, vn)
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def _interface_tau(z1: np.ndarray, z2: np.ndarray) -> np.ndarray:
    return 4.0 * z1 * z2 / (z1 + z2) ** 2


def skull_crossings(
    outer: Surface,
    inner: Surface,
    targets_mm: np.ndarray,
    directions: np.ndarray,
    frequency_khz: float = 500.0,
    media: Media = Media(),
) -> SkullCrossing:
    """Skull figures for beams (N, 3 unit directions, into the head) through targets."""
    t = np.atleast_2d(np.asarray(targets_mm, float))
    d = np.atleast_2d(np.asarray(directions, float))
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    t = np.broadcast_to(t, d.shape)
    n_beams = len(d)
    exit_p, _, fi = inner.first_hit(t, -d, with_faces=True)
    entry_p, _, fo = outer.first_hit(t, -d, with_faces=True)
    ok = (fi >= 0) & (fo >= 0)
    nan = np.full(n_beams, np.nan)
    thick, path, inc_o, inc_i, trans = nan.copy(), nan.copy(), nan.copy(), nan.copy(), nan.copy()
    if ok.any():
        n_o = smooth_normals(outer, entry_p[ok], fo[ok])
        n_i = smooth_normals(inner, exit_p[ok], fi[ok])
        dd = d[ok]
        path[ok] = np.linalg.norm(entry_p[ok] - exit_p[ok], axis=1)
        cos_o = np.clip(-np.einsum("ij,ij->i", dd, n_o), -1.0, 1.0)
        cos_i = np.clip(-np.einsum("ij,ij->i", dd, n_i), -1.0, 1.0)
        inc_o[ok] = np.degrees(np.arccos(cos_o))
        inc_i[ok] = np.degrees(np.arccos(cos_i))
        # local thickness: from the entry inward along the outer normal to the inner skull
        _, dist_n = inner.first_hit(entry_p[ok] - _EPS_MM * n_o, -n_o)
        thick[ok] = dist_n + _EPS_MM
        trans[ok] = _transmission(outer, inner, entry_p[ok], dd, n_o, cos_o, frequency_khz, media)
    return SkullCrossing(entry_p, exit_p, thick, path, inc_o, inc_i, trans)


def _transmission(outer, inner, entry, d, n_o, cos_o, frequency_khz, m: Media) -> np.ndarray:
    """Intensity fraction through the bone (module docstring); 0 beyond the critical angle."""
    ct, cb, cr = m.c_tissue_m_s, m.c_bone_m_s, m.c_brain_m_s
    sin_o = np.sqrt(np.clip(1.0 - cos_o**2, 0.0, 1.0))
    sin_b = sin_o * cb / ct
    out = np.zeros(len(d))
    ok = sin_b < 1.0
    if not ok.any():
        return out
    cos_b = np.sqrt(1.0 - sin_b[ok] ** 2)
    tau1 = _interface_tau(m.rho_tissue_kg_m3 * ct / cos_o[ok], m.rho_bone_kg_m3 * cb / cos_b)
    # refracted ray (vector Snell): tangential part scaled by cb/ct, normal part to cos_b
    n_in = -n_o[ok]
    dk = d[ok]
    tang = dk - np.einsum("ij,ij->i", dk, n_in)[:, None] * n_in
    r = (cb / ct) * tang + cos_b[:, None] * n_in
    r /= np.linalg.norm(r, axis=1, keepdims=True)
    hit, L, fi = inner.first_hit(entry[ok] + _EPS_MM * r, r, with_faces=True)
    good = fi >= 0
    tau = np.zeros(ok.sum())
    if good.any():
        n_i = smooth_normals(inner, hit[good], fi[good])
        cos_bi = np.clip(-np.einsum("ij,ij->i", r[good], n_i), 1e-6, 1.0)  # bone side, inner surface
        sin_r = np.sqrt(1.0 - cos_bi**2) * cr / cb  # brain side (slower: no critical angle)
        cos_r = np.sqrt(np.clip(1.0 - sin_r**2, 0.0, 1.0))
        tau2 = _interface_tau(m.rho_bone_kg_m3 * cb / cos_bi, m.rho_brain_kg_m3 * cr / np.maximum(cos_r, 1e-6))
        alpha_np_mm = m.alpha_bone_db_cm_at_500khz * (frequency_khz / 500.0) / 8.686 / 10.0
        tau[good] = tau1[good] * tau2 * np.exp(-2.0 * alpha_np_mm * (L[good] + _EPS_MM))
    out[ok] = tau
    return out


@dataclass
class AccessibilityMap:
    """Candidate entries (skin vertices within the transducer's reach of the target)."""

    skin_entry_mm: np.ndarray  # (M, 3)
    directions: np.ndarray  # (M, 3) beam directions into the head
    skin_to_target_mm: np.ndarray
    crossing: SkullCrossing
    cost: np.ndarray  # max(incidence_outer, incidence_inner); inf where unusable
    best: int

    @property
    def best_direction(self) -> np.ndarray:
        return self.directions[self.best]


def accessibility_map(
    skin: Surface,
    outer: Surface,
    inner: Surface,
    target_mm: np.ndarray,
    reach_mm: tuple[float, float],
    frequency_khz: float = 500.0,
    media: Media = Media(),
    max_candidates: int = 4000,
) -> AccessibilityMap:
    """PlanTUS-like map: for every skin vertex whose distance to the target lies within the
    transducer's reach (so the focal zone can sit on the target), the skull figures of the
    beam from it through the target; the best entry keeps the larger of the two skull
    incidence angles lowest. Vertices hidden behind a fold (the beam's first skin crossing
    is not the vertex) are excluded."""
    t = np.asarray(target_mm, float)
    lo, hi = reach_mm
    v = skin.vertices
    r = np.linalg.norm(v - t, axis=1)
    cand = np.flatnonzero((r >= lo) & (r <= hi))
    if len(cand) == 0:
        raise ValueError(f"no scalp point lies {lo:.0f}-{hi:.0f} mm from the target: the transducer cannot reach it")
    if len(cand) > max_candidates:
        cand = cand[np.linspace(0, len(cand) - 1, max_candidates).astype(int)]
    dirs = (t - v[cand]) / r[cand, None]
    _, dist = skin.first_hit(np.broadcast_to(t, dirs.shape), -dirs)
    first = np.abs(dist - r[cand]) < 0.5
    cr = skull_crossings(outer, inner, t, dirs, frequency_khz, media)
    cost = np.maximum(cr.incidence_outer_deg, cr.incidence_inner_deg)
    cost = np.where(first & np.isfinite(cost), cost, np.inf)
    if not np.isfinite(cost).any():
        raise ValueError("no beam within reach crosses the skull cleanly to the target")
    return AccessibilityMap(v[cand], dirs, r[cand], cr, cost, int(np.argmin(cost)))


MAP_FIELDS = ["target", "entry_x_mm", "entry_y_mm", "entry_z_mm", "skin_to_target_mm", "thickness_mm",
              "incidence_outer_deg", "incidence_inner_deg", "path_mm", "transmission_estimate", "cost_deg", "best"]


def write_accessibility_csv(maps: dict[str, AccessibilityMap], path) -> "Path":
    """One row per candidate entry per target (MAP_FIELDS); `best` marks the chosen entry."""
    import csv
    from pathlib import Path

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(MAP_FIELDS)
        for name, m in maps.items():
            c = m.crossing
            for i in range(len(m.cost)):
                vals = [*m.skin_entry_mm[i], m.skin_to_target_mm[i], c.thickness_mm[i], c.incidence_outer_deg[i],
                        c.incidence_inner_deg[i], c.path_mm[i], c.transmission_estimate[i], m.cost[i]]
                w.writerow([name] + ["" if not np.isfinite(v) else f"{v:.4f}" for v in vals] + [int(i == m.best)])
    return path


__all__ = ["AccessibilityMap", "MAP_FIELDS", "write_accessibility_csv", "Media", "SkullCrossing", "accessibility_map", "skull_crossings", "smooth_normals"]
