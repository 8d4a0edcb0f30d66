"""TMS coil placement on the real scalp (Zorn et al. 2012, Sec. III-A and Fig. 4).

Zorn's three constraints: (1) the line orthogonal to the contact plane through the coil
centre passes through the target; (2) the contact plane is tangent to the head; (3) any
self-rotation can be chosen. On a non-spherical scalp "tangent" is taken over a patch of
coil size (`Surface.patch_normal`, radius `radius_mm`), not one facet.

Together (1) and (2) are a fixed point: find the scalp point s whose patch normal n(s)
points at the target t, i.e. s = t + depth * n(s). We iterate s_{k+1} = first skin hit of
the ray from t along n(s_k). On a sphere of radius R with the target at depth d this maps
the angular error e -> (d / R) e, a contraction (~0.25 for cortex under the scalp), so ~10
vectorised iterations reach 1e-6 mm. Zorn (Sec. V-B) takes the closest facet whose normal
points at the target; the fixed point is its continuous, patch-sized version.

Tool frame (`image_from_tool`): origin at the coil centre on its contact face (lifted by
`gap_mm` off the scalp along the normal), z along the coil normal INTO the head, x along
the handle (see `planning.targets.target` for `angle_deg`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from stimnav.planning.placement.scalp import Surface, angle_of, frames, handle_direction

DEFAULT_COIL_RADIUS_MM = 35.0  # half the footprint of a 70 mm figure-of-eight wing pair


@dataclass(frozen=True)
class CoilGeometry:
    radius_mm: float = DEFAULT_COIL_RADIUS_MM  # the scalp patch the face must be tangent to
    gap_mm: float = 0.0  # hair / spacer between the scalp and the coil face

    def __post_init__(self) -> None:
        if not (np.isfinite(self.radius_mm) and 5.0 <= self.radius_mm <= 100.0):
            raise ValueError(f"coil radius {self.radius_mm} mm is out of range: give 5-100 mm")
        if not (np.isfinite(self.gap_mm) and 0.0 <= self.gap_mm <= 30.0):
            raise ValueError(f"coil gap {self.gap_mm} mm is out of range: give 0-30 mm")


@dataclass
class CoilPlacement:
    """Arrays over N targets."""

    image_from_tool: np.ndarray  # (N, 4, 4)
    contact_mm: np.ndarray  # (N, 3) scalp point under the coil centre
    normal: np.ndarray  # (N, 3) outward coil normal (= -tool z)
    residuals: dict[str, np.ndarray] = field(default_factory=dict)  # name_with_unit -> (N,)
    converged: np.ndarray | None = None  # (N,) bool
    warnings: list[list[str]] = field(default_factory=list)


def solve_contact(
    surface: Surface, targets_mm: np.ndarray, radius_mm: float, tol_mm: float = 1e-4, max_iter: int = 80
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Scalp points s with patch normal n(s) through each target: (s, n, converged)."""
    t = np.atleast_2d(np.asarray(targets_mm, float))
    N = len(t)
    _, vi = surface.vertex_tree.query(t)
    n = surface.patch_normal(surface.vertices[vi], radius_mm)
    s = np.full((N, 3), np.nan)
    done = np.zeros(N, bool)
    active = np.flatnonzero(np.all(np.isfinite(n), axis=1))
    prev_step = np.full(N, np.inf)
    for it in range(max_iter):
        if len(active) == 0:
            break
        hit, _, tri = surface.first_hit(t[active], n[active], with_faces=True)
        ok = tri >= 0
        act = active[ok]
        hit, tri = hit[ok], tri[ok]
        step = np.linalg.norm(hit - s[act], axis=1)
        step[~np.isfinite(step)] = np.inf
        s[act] = hit
        n_new = surface.patch_normal_on(hit, tri, radius_mm)
        good = np.all(np.isfinite(n_new), axis=1)
        # the plain iteration can cycle on saddle-shaped patches: damp when a step grows
        grow = good & (step > prev_step[act]) & (it > 5)
        n_new[grow] = n[act][grow] + n_new[grow]
        n_new[grow] /= np.linalg.norm(n_new[grow], axis=1, keepdims=True)
        n[act[good]] = n_new[good]
        prev_step[act] = step
        conv = good & (step < tol_mm)
        done[act[conv]] = True
        active = act[good & ~conv]
    return s, n, done


def place_coils(
    surface: Surface,
    targets_mm: np.ndarray,
    angles_deg: np.ndarray | float = 0.0,
    geometry: CoilGeometry = CoilGeometry(),
) -> CoilPlacement:
    """Coil poses for N targets (vectorised)."""
    t = np.atleast_2d(np.asarray(targets_mm, float))
    s, n, conv = solve_contact(surface, t, geometry.radius_mm)
    bad = ~np.all(np.isfinite(s), axis=1)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ValueError(
            f"no scalp point found above target {i} at {np.round(t[i], 1).tolist()} mm: "
            "is it inside the head?"
        )
    return coil_poses_at(surface, s, n, t, np.broadcast_to(np.radians(angles_deg), (len(t),)), geometry, conv)


def coil_poses_at(
    surface: Surface,
    contact_mm: np.ndarray,
    normal: np.ndarray,
    targets_mm: np.ndarray,
    angles_rad: np.ndarray,
    geometry: CoilGeometry,
    converged: np.ndarray | None = None,
    handles: np.ndarray | None = None,
) -> CoilPlacement:
    """Poses at given scalp contacts and outward normals, with every residual measured
    afresh. `handles` (tangent x axes) override `angles_rad` when given (paths, grids)."""
    s = np.atleast_2d(contact_mm)
    n = np.atleast_2d(normal)
    t = np.atleast_2d(targets_mm)
    c = s + geometry.gap_mm * n
    x = handle_direction(n, angles_rad) if handles is None else handles
    T = frames(c, -n, x)
    # residuals, measured from the pose itself
    z_out = -T[:, :3, 2]
    patch = surface.patch_normal(s, geometry.radius_mm)
    local = surface.local_normal(s)
    rel = t - T[:, :3, 3]
    axis_dist = np.linalg.norm(np.cross(rel, z_out), axis=1)
    res = {
        "normal_angle_deg": _angle_deg(z_out, patch),
        "local_normal_angle_deg": _angle_deg(z_out, local),
        "axis_to_target_mm": axis_dist,
        "scalp_gap_mm": surface.axial_gap(T[:, :3, 3], z_out),
        "depth_mm": np.linalg.norm(rel, axis=1),
        "clearance_mm": surface.clearance(s, z_out, geometry.radius_mm),
        "angle_deg": np.degrees(angle_of(z_out, T[:, :3, 0])),
    }
    conv = np.ones(len(s), bool) if converged is None else converged
    warns: list[list[str]] = []
    fov_floor = surface.vertices[:, 2].min() + 2.0
    for i in range(len(s)):
        w = []
        if not conv[i]:
            w.append("placement did not converge: the scalp under the coil is not convex enough here")
        if res["normal_angle_deg"][i] > 2.0:
            w.append(f"coil face {res['normal_angle_deg'][i]:.1f} deg off the scalp patch tangent")
        if res["clearance_mm"][i] < -1.0:
            w.append(
                f"scalp rises {-res['clearance_mm'][i]:.1f} mm through the coil face off-centre: "
                "contact will not be at the coil centre"
            )
        if s[i, 2] < fov_floor:
            w.append("contact lies on the lower cut of the image field of view, not on real scalp")
        warns.append(w)
    return CoilPlacement(T, s, n, res, conv, warns)


def _angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    a = a / np.linalg.norm(a, axis=1, keepdims=True)
    b = b / np.linalg.norm(b, axis=1, keepdims=True)
    return np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", a, b), -1.0, 1.0)))


__all__ = ["CoilGeometry", "CoilPlacement", "DEFAULT_COIL_RADIUS_MM", "coil_poses_at", "place_coils", "solve_contact"]
