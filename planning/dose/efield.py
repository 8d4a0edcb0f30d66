"""Planning with the coil's E-field: depth and focality figures, best orientation, % MSO.

Depth and focality follow Deng, Lisanby & Peterchev 2013 (Brain Stimul 6:1, Sec. "Methods",
"Electric field characterization"): a spherical head of radius 85 mm whose brain is the
sphere of radius 70 mm (15 mm of scalp, skull and CSF); the coil tangent to the head
surface over the vertex. E_max is the largest |E| on the brain surface;

- d1/2 (half-value depth) = 70 mm - the radius of the deepest brain point where
  |E| >= E_max / 2;
- V1/2 = the brain volume where |E| >= E_max / 2; S1/2 (tangential spread) = V1/2 / d1/2.

stimnav evaluates these on a spherical grid (0.5 mm shells x ~1.5 deg), with the coil's
contact face on the 85 mm surface (its windings `winding_depth_mm` above).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from stimnav.planning.dose.coil_models import CoilModel
from stimnav.planning.dose.sphere import Sphere, efield_at, normal_component, rotate_about_axis
from stimnav.planning.placement.scalp import angle_of

DENG_HEAD_RADIUS_MM = 85.0
DENG_BRAIN_RADIUS_MM = 70.0


@dataclass(frozen=True)
class DepthFocality:
    d_half_cm: float
    s_half_cm2: float
    v_half_cm3: float
    e_max_v_m: float  # on the brain surface, per A/us


def vertex_pose(head_radius_mm: float = DENG_HEAD_RADIUS_MM) -> np.ndarray:
    """The coil on top of a sphere centred at the origin: face at z = R, axis -z."""
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])  # x stays, z points down into the head
    T[2, 3] = head_radius_mm
    return T


@lru_cache(maxsize=8)
def depth_focality(
    coil: CoilModel,
    head_radius_mm: float = DENG_HEAD_RADIUS_MM,
    brain_radius_mm: float = DENG_BRAIN_RADIUS_MM,
    dr_mm: float = 0.5,
    dtheta_deg: float = 1.5,
    theta_max_deg: float = 75.0,
) -> DepthFocality:
    """Deng et al. 2013's d1/2, V1/2 and S1/2 for the coil (module docstring)."""
    sphere = Sphere(np.zeros(3), head_radius_mm)
    T = vertex_pose(head_radius_mm)
    th = np.radians(np.arange(dtheta_deg / 2, theta_max_deg, dtheta_deg))
    nphi = int(round(360.0 / dtheta_deg))
    ph = (np.arange(nphi) + 0.5) * 2 * np.pi / nphi
    TH, PH = np.meshgrid(th, ph, indexing="ij")
    u = np.stack([np.sin(TH) * np.cos(PH), np.sin(TH) * np.sin(PH), np.cos(TH)], -1).reshape(-1, 3)
    surf = np.linalg.norm(efield_at(brain_radius_mm * u, T, coil, 1.0, sphere), axis=1)
    e_max = float(surf.max())
    half = 0.5 * e_max
    r = np.arange(brain_radius_mm - dr_mm / 2, 0.3 * brain_radius_mm, -dr_mm)
    dV = (r[:, None] ** 2) * dr_mm * np.sin(TH).reshape(1, -1) * np.radians(dtheta_deg) * (2 * np.pi / nphi)
    vol = 0.0
    deepest = brain_radius_mm
    for k, rk in enumerate(r):
        e = np.linalg.norm(efield_at(rk * u, T, coil, 1.0, sphere), axis=1)
        inside = e >= half
        if not inside.any():
            break
        vol += float(dV[k][inside].sum())
        deepest = rk - dr_mm / 2
        if np.any(inside & (TH.reshape(-1) > np.radians(theta_max_deg - 2 * dtheta_deg))):
            raise ValueError("half-value region reaches the edge of the evaluation cap: widen theta_max_deg")
    d_half = brain_radius_mm - deepest
    return DepthFocality(d_half / 10.0, vol / d_half / 100.0, vol / 1000.0, e_max)


@dataclass
class OrientationSweep:
    angles_deg: np.ndarray  # planning.targets.target convention (handle angle about the outward normal)
    poses: np.ndarray  # (A, 4, 4)
    e_at_target: np.ndarray  # (A, 3) V/m per A/us
    score: np.ndarray  # (A,)
    best: int

    @property
    def best_angle_deg(self) -> float:
        return float(self.angles_deg[self.best])


def sweep_orientation(
    image_from_coil: np.ndarray,
    target_mm: np.ndarray,
    coil: CoilModel,
    sphere: Sphere,
    n_angles: int = 36,
    objective: str = "magnitude",
    target_normal: np.ndarray | None = None,
    field=None,
) -> OrientationSweep:
    """Turn the coil about its axis in `n_angles` steps; score each by |E| at the target
    (`magnitude`) or by E along the target's cortex normal, inward (`normal`: current into
    the sulcal wall / the crown, the sign that excites; use `abs_normal` for either sign)."""
    if objective not in ("magnitude", "normal", "abs_normal"):
        raise ValueError(f"objective {objective!r}: use magnitude, normal or abs_normal")
    if objective != "magnitude" and target_normal is None:
        raise ValueError("the normal-component objective needs the cortex normal at the target")
    a = np.arange(n_angles) * 2 * np.pi / n_angles
    poses = rotate_about_axis(image_from_coil, a)
    t = np.asarray(target_mm, float)[None]
    if field is None:
        e = np.array([efield_at(t, P, coil, 1.0, sphere)[0] for P in poses])
    else:
        e = np.array([field(t, P)[0] for P in poses])
    if objective == "magnitude":
        score = np.linalg.norm(e, axis=1)
    else:
        en = inward_normal_component(e, np.broadcast_to(target_normal, e.shape))
        score = en if objective == "normal" else np.abs(en)
    out = -poses[:, :3, 2]
    ang = np.degrees(angle_of(out, poses[:, :3, 0]))
    return OrientationSweep(ang, poses, e, score, int(np.argmax(score)))


MODELS = ("sphere", "bem")


class FieldModel:
    """The head model a plan's field comes from: `sphere` (fitted under each pose, closed form)
    or `bem` (the subject's own surfaces, planning.dose.bem_head). `at(points, pose)` is V/m per
    A/us; `cortex(pose)` the field on the subject's cortex vertices (the live map)."""

    def __init__(self, subject, coil: CoilModel, model: str = "sphere"):
        if model not in MODELS:
            raise ValueError(f"model {model!r}: use {' or '.join(MODELS)}")
        self.subject, self.coil, self.model = subject, coil, model
        self.precompute_s = 0.0
        self.head = None
        self._transfer = {}
        self._map = None
        self._maps = {}
        if model == "bem":
            from stimnav.planning.dose.bem_head import subject_head

            self.head = subject_head(subject)
            self.precompute_s = self.head.precompute_s

    def at(self, points_mm: np.ndarray, image_from_coil: np.ndarray, exact: bool = True) -> np.ndarray:
        p = np.atleast_2d(np.asarray(points_mm, float))
        if self.head is None:
            return efield_at(p, image_from_coil, self.coil, 1.0, subject_sphere(self.subject, image_from_coil), exact=exact)
        if len(p) <= 16:  # a few points (a target, a sweep): the precomputed transfer rows
            key = p.tobytes()
            if key not in self._transfer:
                self._transfer[key] = self.head.transfer(p)
            return self.head.efield_transfer(self._transfer[key], p, image_from_coil, self.coil)
        return self.head.efield(p, image_from_coil, self.coil)

    def cortex(self, image_from_coil: np.ndarray) -> np.ndarray:
        """E on the cortex vertices: for the BEM through its reduced cortex map (built, or read
        from the subject folder, on the first call; its seconds join precompute_s)."""
        if self.head is None:
            return self.at(self.subject.cortex.vertices, image_from_coil, exact=False)
        if self._map is None:
            from stimnav.planning.dose.bem_head import cortex_map

            self._map, seconds = cortex_map(self.subject, self.head, self.coil)
            self.precompute_s += seconds
        return self.head.efield_reduced(self._map, self.subject.cortex.vertices, image_from_coil, self.coil)

    def on_points(self, points_mm: np.ndarray, image_from_coil: np.ndarray) -> np.ndarray:
        """E at a fixed point set that is not the subject's cortex (the browser's decimated copy):
        for the BEM a reduced map for these points, built on the first call and kept in memory."""
        p = np.ascontiguousarray(points_mm, dtype=float)
        if self.head is None:
            return self.at(p, image_from_coil, exact=False)
        import hashlib

        from stimnav.planning.dose.bem_head import MAP_POSES, sample_poses

        key = hashlib.sha1(p.tobytes()).hexdigest()
        rm = self._maps.get(key)
        if rm is None:
            cx = np.asarray(self.subject.cortex.vertices, float)
            tg = cx[cx[:, 2] > np.quantile(cx[:, 2], 0.3)]
            t0 = time.perf_counter()
            rm = self._maps[key] = self.head.reduced_map(p, sample_poses(self.subject.skin, tg, MAP_POSES), self.coil)
            self.precompute_s += time.perf_counter() - t0
        return self.head.efield_reduced(rm, p, image_from_coil, self.coil)


def subject_sphere(subject, image_from_coil: np.ndarray, patch_radius_mm: float = 50.0) -> Sphere:
    """The head sphere under the coil, fitted to the subject's inner skull (its skin when it
    has none) — the surface that bounds the conductor's charges in the sphere model."""
    from stimnav.planning.dose.sphere import fit_head_sphere

    role = "inner_skull" if subject.has_mesh("inner_skull") else "skin"
    return fit_head_sphere(subject.mesh(role).vertices, image_from_coil, patch_radius_mm)


def cortex_normal_at(subject, point_mm: np.ndarray) -> np.ndarray:
    """Outward unit normal of the cortex mesh at its vertex nearest the point."""
    cx = subject.cortex
    i = int(np.argmin(np.linalg.norm(cx.vertices - np.asarray(point_mm, float), axis=1)))
    n = np.asarray(cx.vertex_normals[i], float)
    return n / np.linalg.norm(n)


def inward_normal_component(e: np.ndarray, outward_normals: np.ndarray) -> np.ndarray:
    """E along the inward cortex normal, V/m (N,): the quantity the `normal` objective maximises
    and the one reported as the normal field. `cortex_normal_at` gives the outward normal (the
    mesh's), so the sign is turned here, once, for both."""
    return -normal_component(e, outward_normals)


@dataclass
class EfieldPlan:
    image_from_coil: np.ndarray
    sphere: Sphere
    dipoles_mm: np.ndarray
    moments: np.ndarray
    e_at_target: np.ndarray  # V/m per A/us
    best_angle_deg: float | None
    angle_deg: float
    sweep: OrientationSweep | None
    contact_mm: np.ndarray
    # E along the inward cortex normal at the target (inward_normal_component), V/m per A/us;
    # None without a cortex surface
    e_normal_inward: float | None = None


def plan_efield(
    subject,
    target_mm,
    coil: CoilModel,
    angle_deg: float | None = 0.0,
    optimise: bool = False,
    objective: str = "magnitude",
    n_angles: int = 36,
    search_radius_mm: float = 0.0,
    search_step_mm: float = 5.0,
    gap_mm: float = 0.0,
    model: str | FieldModel = "sphere",
) -> EfieldPlan:
    """The coil over the target (tangent to the scalp, axis through the target, as
    `planning.placement.coil` places it) and its field there; with `optimise`, the self-rotation (and,
    with `search_radius_mm`, the axis point within that radius of the target) that
    maximises the objective at the target. `model`: `sphere`, `bem` or a FieldModel (reused
    across calls: the BEM's transfer rows stay cached)."""
    from stimnav.planning.placement.coil import DEFAULT_COIL_RADIUS_MM, CoilGeometry, place_coils
    from stimnav.planning.dose.sphere import coil_dipoles
    from stimnav.planning.placement.scalp import surface_of

    t = np.asarray(target_mm, float)
    skin = surface_of(subject.skin)
    geom = CoilGeometry(radius_mm=DEFAULT_COIL_RADIUS_MM, gap_mm=gap_mm)  # as `stimnav plan` places it
    base = place_coils(skin, t[None], 0.0 if angle_deg is None else angle_deg, geom)
    normal = cortex_normal_at(subject, t) if objective != "magnitude" else None
    fm = model if isinstance(model, FieldModel) else FieldModel(subject, coil, model)
    if not optimise:
        T = base.image_from_tool[0]
        sph = subject_sphere(subject, T)
        d, m = coil_dipoles(coil, T)
        e = fm.at(t[None], T)[0]
        return EfieldPlan(T, sph, d, m, e, None, float(base.residuals["angle_deg"][0]), None, base.contact_mm[0],
                          _inward(subject, t, e, normal))
    # candidate axis points: the target and a hexagonal grid around it, in the plane
    # tangent to the scalp over the target, at the target's depth
    cands = [t]
    if search_radius_mm > 0:
        n_out = base.normal[0]
        e1 = base.image_from_tool[0][:3, 0]
        e2 = np.cross(n_out, e1)
        k = int(search_radius_mm // search_step_mm)
        for i in range(-k, k + 1):
            for j in range(-k, k + 1):
                off = search_step_mm * ((i + 0.5 * j) * e1 + (j * np.sqrt(3) / 2) * e2)
                if 0 < np.linalg.norm(off) <= search_radius_mm + 1e-9:
                    cands.append(t + off)
    cands = np.array(cands)
    pl = place_coils(skin, cands, 0.0, geom)
    best = None
    for c in range(len(cands)):
        T0 = pl.image_from_tool[c]
        sph = subject_sphere(subject, T0)
        sw = sweep_orientation(T0, t, coil, sph, n_angles, objective, normal, None if fm.head is None else fm.at)
        if best is None or sw.score[sw.best] > best[0].score[best[0].best]:
            best = (sw, sph, pl.contact_mm[c])
    sw, sph, contact = best
    T = sw.poses[sw.best]
    d, m = coil_dipoles(coil, T)
    e = fm.at(t[None], T)[0]
    return EfieldPlan(T, sph, d, m, e, sw.best_angle_deg, sw.best_angle_deg, sw, contact, _inward(subject, t, e, normal))


def _inward(subject, t: np.ndarray, e: np.ndarray, normal: np.ndarray | None) -> float | None:
    if normal is None:
        if not subject.has_mesh("cortex"):
            return None
        normal = cortex_normal_at(subject, t)
    return float(inward_normal_component(e[None], normal[None])[0])


__all__ = [
    "EfieldPlan",
    "FieldModel",
    "MODELS",
    "cortex_normal_at",
    "inward_normal_component",
    "plan_efield",
    "subject_sphere",
    "DENG_BRAIN_RADIUS_MM",
    "DENG_HEAD_RADIUS_MM",
    "DepthFocality",
    "OrientationSweep",
    "depth_focality",
    "sweep_orientation",
    "vertex_pose",
]
