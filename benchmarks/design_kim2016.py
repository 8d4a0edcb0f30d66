"""Rerun the choice of kim2016's free design values for the built-in head and compare them
with the ones robots/models/kim2016_constants.py holds.  Run: `python benchmarks/design_kim2016.py`.

Kim & Lee 2016 give the SPM link angles (Table I) but not d1, d2, psi nor where
the SPM centre P0 sits on the head. Following their Sec. III-C:

1. 30 design points Q_i on the left postcentral gyrus of the Colin27 cortex (crowns, 3
   coronal rows y = -24, -30, -36 mm x 10 positions from near the midline down to above the
   Sylvian fissure): `robots.models.kim2016_design.postcentral_design_points`.
2. P0 = the point minimising the standard deviation of |P0 Q_i|.
3. d2 = 20 mm (the paper: non-zero "because of the space required for mechanical
   elements"; small against r so the SPM/RRP decomposition stays nearly ideal). r is set
   so the RRP centre P3 stays >= 25 mm outside the scalp and the stage keeps d >= 60 mm
   (transducer focal length 35 mm + its 12 mm housing + the RRP joint block) for every
   design point: r = max|P0 Q_i| + 60 mm, rounded up to 5 mm. d1 = sqrt(r^2 - d2^2) (Eq. 1).
4. The base orientation (F0's axes in the head) and psi minimise the mean moment
   transmissibility index I (Eq. 28) over the target workspace -- Eq. 29's objective with the
   link angles held at Table I -- where the target workspace is the paper's test poses
   (focus at Q_i, beam toward P0; the paper's own IK branch). Coarse grid; among the grid
   placements within 2 % of the best mean I, the most compact one (the SPM's arcs and base
   servos clear the skin at the smallest radius: the paper's compactness goal), refined by
   Nelder-Mead on the mean I.
5. The arcs' radius (drawing only: the kinematics depend on their angles alone) is the
   skin's largest distance under them over the target poses + 27 mm (servo bodies 22 mm
   under the arcs, 5 mm clearance).
6. Joint limits: the range the strip needs (radial and normal-incidence beams) plus margins.

The meshes are read only here (nibabel); robots/ itself never reads them.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from stimnav.robots.models.kim2016 import Kim2016  # noqa: E402
from stimnav.robots.models.kim2016_design import (  # noqa: E402
    evaluate_placement,
    min_spread_centre,
    postcentral_design_points,
    radial_poses,
    rotation_from_z_roll,
    spm_link_directions,
)

SRC = REPO / "assets" / "source" / "colin27"
D2_MM = 20.0
D_MIN_MM = 60.0
CLEARANCE_MM = 25.0


def load_mesh(name: str) -> tuple[np.ndarray, np.ndarray]:
    import nibabel as nib

    g = nib.load(str(SRC / f"{name}.surf.gii"))
    return g.agg_data("pointset").astype(float), g.agg_data("triangle").astype(int)


def load_head() -> tuple[tuple[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray], str]:
    """(cortex, skin) as (vertices, faces): the built-in subject's skin (extracted from the
    MRI by planning.subject.model) when available, else SPM's BEM scalp; SPM's cortex either way."""
    try:
        from stimnav.planning.subject.model import load_subject

        s = load_subject("colin27")
        return ((np.asarray(s.cortex.vertices, float), np.asarray(s.cortex.faces)),
                (np.asarray(s.skin.vertices, float), np.asarray(s.skin.faces)), "planning colin27 skin")
    except Exception as e:  # a checkout without planning's built-in subject
        print(f"(built-in subject not available: {e}; using the BEM scalp)")
        return load_mesh("cortex_20484"), load_mesh("scalp_2562"), "SPM BEM scalp_2562"


def ray_mesh(origin: np.ndarray, dirs: np.ndarray, V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Farthest hit distance of rays from `origin` on a triangle mesh (Moller-Trumbore)."""
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    e1, e2 = b - a, c - a
    out = []
    for d in dirs:
        p = np.cross(d, e2)
        det = np.einsum("ij,ij->i", e1, p)
        ok = np.abs(det) > 1e-12
        inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
        s = origin - a
        u = np.einsum("ij,ij->i", s, p) * inv
        qv = np.cross(s, e1)
        v = (qv @ d) * inv
        t = np.einsum("ij,ij->i", e2, qv) * inv
        hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
        out.append(t[hit].max() if np.any(hit) else np.nan)
    return np.array(out)


def normal_incidence_beams(Q: np.ndarray, scalp: np.ndarray) -> np.ndarray:
    """Beam through each focus from the nearest scalp point (perpendicular entry)."""
    i = np.argmin(np.linalg.norm(scalp[None] - Q[:, None], axis=2), axis=1)
    s = Q - scalp[i]
    return s / np.linalg.norm(s, axis=1, keepdims=True)


def objective(robot: Kim2016, P: np.ndarray) -> tuple[float, float, np.ndarray]:
    """(mean I, max I, joints) over the paper's radial poses at the points P (robot frame),
    on the paper's IK branch; inf if any is out of reach."""
    P, S = radial_poses(P)
    Is, qs = [], []
    for p, s in zip(P, S):
        q = robot.ik_paper(p, s)
        if q is None:
            return math.inf, math.inf, np.empty((0, 5))
        Is.append(robot.transmissibility(q))
        qs.append(q)
    return float(np.mean(Is)), float(np.max(Is)), np.array(qs)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.parse_args()
    from scipy.optimize import minimize

    (cortex, _), (scalp, scalp_f), scalp_name = load_head()
    print(f"head: {scalp_name}, {len(scalp)} vertices")
    Q = postcentral_design_points(cortex)
    p0 = min_spread_centre(Q)
    dist = np.linalg.norm(Q - p0, axis=1)
    dirs = (Q - p0) / dist[:, None]
    scalp_r = ray_mesh(p0, dirs, scalp, scalp_f)
    r = 5.0 * math.ceil((dist.max() + D_MIN_MM) / 5.0)
    assert r - np.nanmax(scalp_r) >= CLEARANCE_MM, "P3 would not clear the scalp"
    d1 = math.sqrt(r * r - D2_MM * D2_MM)
    print(f"design points: {len(Q)}; P0 = {np.round(p0, 2)} mm; |P0 Q| = {dist.mean():.1f} +- {dist.std():.2f} "
          f"(min {dist.min():.1f}, max {dist.max():.1f}) mm; scalp along them {np.nanmin(scalp_r):.1f}.."
          f"{np.nanmax(scalp_r):.1f} mm; r = {r:.1f} mm, d1 = {d1:.3f} mm, d2 = {D2_MM} mm")

    def robot(psi_deg: float) -> Kim2016:
        return Kim2016(d1_mm=d1, d2_mm=D2_MM, psi_deg=psi_deg, head_from_robot=np.eye(4))

    def placed(x):
        el, az, roll, _ = x
        z = np.array([math.sin(el) * math.cos(az), math.sin(el) * math.sin(az), math.cos(el)])
        return rotation_from_z_roll(z, roll)

    import trimesh

    skin_mesh = trimesh.Trimesh(scalp, scalp_f, process=False)

    def skin_extent(dirs_head: np.ndarray) -> float:
        """Farthest skin hit from P0 along the directions (mm)."""
        loc, ray_i, _ = skin_mesh.ray.intersects_location(np.repeat(p0[None], len(dirs_head), 0), dirs_head)
        return float(np.linalg.norm(loc - p0, axis=1).max()) if len(loc) else 0.0

    def spm_clearance_radius(k: Kim2016, R: np.ndarray, qs: np.ndarray) -> float:
        dirs = np.vstack([spm_link_directions(k, q, 6) for q in qs])
        return skin_extent(dirs @ R.T)

    def f(x):
        R = placed(x)
        return objective(robot(math.degrees(x[3])), (Q - p0) @ R)[0]

    step = math.radians(15.0)
    grid = []
    for psi in np.radians([0.0, 90.0, 180.0, 270.0]):
        k = robot(math.degrees(psi))
        for el in np.arange(0.0, math.pi + 1e-9, step):
            for az in np.arange(0.0, 2 * math.pi - 1e-9, step):
                for roll in np.arange(0.0, 2 * math.pi - 1e-9, step):
                    R = placed((el, az, roll, psi))
                    m = objective(k, (Q - p0) @ R)[0]
                    if math.isfinite(m):
                        grid.append((m, (el, az, roll, psi)))
    grid.sort(key=lambda g: g[0])
    compact = []
    for m0, x0 in [g for g in grid if g[0] <= 1.02 * grid[0][0]][:60]:
        k = robot(math.degrees(x0[3]))
        R = placed(x0)
        qs = objective(k, (Q - p0) @ R)[2]
        compact.append((spm_clearance_radius(k, R, qs), m0, x0))
    compact.sort(key=lambda c: (round(c[0], 1), c[1]))
    print(f"grid: best mean I {grid[0][0]:.4f}; {len(compact)} placements within 2 %: skin under the SPM "
          f"{compact[0][0]:.1f}..{compact[-1][0]:.1f} mm from P0; the most compact has mean I {compact[0][1]:.4f}")
    best = minimize(f, np.array(compact[0][2]), method="Nelder-Mead", options=dict(xatol=1e-4, fatol=1e-6, maxiter=600))
    x = best.x
    psi_deg = round(math.degrees(x[3]) % 360.0, 2)
    R = placed(x)
    k = robot(psi_deg)
    P = (Q - p0) @ R
    mean_i, max_i, q_rad = objective(k, P)
    skin_under = spm_clearance_radius(k, R, q_rad)
    arc_radius = 5.0 * math.ceil((skin_under + 27.0) / 5.0)
    print(f"SPM arcs: the skin reaches {skin_under:.1f} mm from P0 under them; arc radius {arc_radius:.0f} mm")
    # Normal-incidence beams too (what planning will ask for): their joint ranges.
    Sn = normal_incidence_beams(Q, scalp) @ R
    q_ni, i_ni = evaluate_placement(k, P, Sn, q_rad)
    tilt = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", Sn, -P / np.linalg.norm(P, axis=1, keepdims=True)), -1, 1)))
    print(f"base: z0 (theta1 axis) in head = {np.round(R[:, 2], 4)}, x0 = {np.round(R[:, 0], 4)}; psi = {psi_deg} deg")
    print(f"transmissibility over the radial target poses: mean {mean_i:.4f}, max {max_i:.4f}")
    print(f"normal-incidence beams: tilt from radial {tilt.min():.1f}..{tilt.max():.1f} deg; reached (branch nearest the radial pose's) "
          f"{np.isfinite(q_ni[:, 0]).sum()}/{len(Q)}; I max {np.nanmax(i_ni):.4f}")
    allq = np.vstack([q_rad, q_ni[np.isfinite(q_ni[:, 0])]])
    deg = np.degrees(allq[:, :4])
    for i, nm in enumerate(["theta1", "theta2", "theta3", "theta4"]):
        print(f"  {nm}: {deg[:, i].min():8.2f} .. {deg[:, i].max():8.2f} deg")
    print(f"  d: {allq[:, 4].min():8.2f} .. {allq[:, 4].max():8.2f} mm")

    def lim(v, margin):
        return 5.0 * math.floor((v.min() - margin) / 5.0), 5.0 * math.ceil((v.max() + margin) / 5.0)

    t1 = lim(deg[:, 0], 20.0)
    t2 = lim(deg[:, 1], 20.0)
    dl = lim(allq[:, 4], 15.0)
    limits = [("theta1", "revolute", *t1), ("theta2", "revolute", *t2), ("theta3", "revolute", -35.0, 35.0),
              ("theta4", "revolute", -35.0, 35.0), ("d", "prismatic", *dl)]
    from stimnav.robots.models import kim2016_constants as K

    # the values robots/ uses are kept in robots/models/kim2016_constants.py (by hand, from a
    # run of this script); this run says whether they still reproduce
    rows = [("d1_mm", d1, K.D1_MM), ("psi_deg", psi_deg, K.PSI_DEG), ("arc_radius_mm", arc_radius, K.ARC_RADIUS_MM),
            ("|P0 - constants| mm", float(np.linalg.norm(p0 - K.P0_HEAD_MM)), 0.0),
            ("base angle to constants, deg", math.degrees(math.acos(np.clip((np.trace(R.T @ K.HEAD_FROM_ROBOT[:3, :3]) - 1) / 2,
                                                                             -1.0, 1.0))), 0.0),
            ("|Q - constants| max mm", float(np.abs(Q - K.DESIGN_POINTS_HEAD_MM).max()), 0.0)]
    print("this run vs robots/models/kim2016_constants.py:")
    for name, now, kept in rows:
        print(f"  {name:32s} {now:12.6g}  (constants {kept:.6g})")
    same_limits = [tuple(x) for x in limits] == [tuple(x) for x in K.JOINT_LIMITS]
    print(f"  joint limits {'the same' if same_limits else 'differ: ' + repr(limits)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
