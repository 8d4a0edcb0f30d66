"""Surface refinement: point-to-plane ICP of digitised scalp points onto the skin mesh.

Starts from the landmark fit `image_from_tracker` and moves it so that points digitised on
the scalp (in tracker/head-marker space) lie on the subject's skin.  Robust to outliers
(points lifted off the scalp, on hair or the ear) by Tukey's biweight on the point-to-plane
residuals (scale from the median absolute residual), and bounded: the change from the
landmark fit may not exceed `max_translation_mm` / `max_rotation_deg`, measured at the
centroid of the scalp points (the head, not the far-away tracker origin).  A change beyond
the bound raises `SurfaceRefinementError` (on_exceed="raise", the default: a large surface
correction usually means wrong landmarks or the wrong subject) or is scaled back to the
bound (on_exceed="clip", reported in the result).

Each step is Gauss-Newton on sum_i w_i (n_i . (p_i + w x (p_i - c) + t - q_i))^2 (Chen &
Medioni 1992; linearised small rotation, Low 2004), about the points' centroid c.

With `landmarks` (the image/tracker pairs of the landmark fit) the same step minimises one
weighted least-squares over everything the operator acquired (Gauss-Markov weights, each
residual by the inverse of its variance):

    sum_k |l_k + w x (l_k - c) + t - a_k|^2 / s_l^2  +  sum_i w_i (n_i . (...))^2 / s_p^2

with s_l^2 = FLE^2 / 3 and s_p^2 = noise^2 / 3, the per-axis variances of isotropic errors
of 3-D RMS `fle_mm` (landmarks) and `point_noise_mm` (scalp points).  On a near-spherical
head the scalp fixes translation well and rotation weakly, the landmarks the reverse, so
the joint fit is better than either alone.

Hair: with `lift_groups` (per point 0 = on bare skin, g >= 1 = over hair, an EEG cap, ...)
each group g gets an unknown offset l_g >= 0 along the normal, fitted with the pose:
the residual is n_i . (...) - l_g(i).  It is identifiable because group-0 points (forehead,
face, ears) pin the head's position; `lift_mm` reports the estimates.  `balance` (per point
a region label) scales each region's weights so that no region carries more than an average
region's share: many points on one patch cannot outvote the rest of the head.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np
import trimesh

from stimnav.registration import frames
from stimnav.registration.errors import RegistrationWarning, SurfaceRefinementError
from stimnav.registration.skin_index import SkinIndex, skin_index
from stimnav.registration.tre import DEFAULT_FLE_MM

TUKEY_C = 4.685  # 95 % efficiency at Gaussian noise
TUKEY_EFFICIENCY = 0.95
MIN_SCALE_MM = 0.3  # floor on the robust scale so noise-free points do not reject each other
MIN_POINTS = 6
DEFAULT_POINT_NOISE_MM = 1.0  # 3-D RMS scatter of pointer points on the scalp
# A landmark this many FLE (3-D RMS) from the joint fit is probably mis-touched: with
# Gaussian FLE a 3-D error beyond 2.5 FLE has probability 3e-4 per landmark (chi, 3 dof), and
# a residual after the fit is smaller still.
LANDMARK_WARN_FLE = 2.5
# Directions of the 6-DoF correction whose curvature (eigenvalue of J^T W J) is below this
# fraction of the largest are left unmoved and reported.  A head gives ~0.02, a sphere 0.
WEAK_RATIO = 1e-3
MAX_LIFT_MM = 12.0  # a pointer on hair, or an EEG electrode, sits at most this far off the skin


@dataclass(frozen=True)
class SurfaceRefinement:
    """Result of `refine_on_surface` (all transforms image_from_tracker)."""

    initial: np.ndarray
    refined: np.ndarray
    rms_before_mm: float  # RMS point-to-skin distance of all points, landmark fit
    rms_after_mm: float  # the same after refinement
    inlier_rms_after_mm: float  # RMS over the points the robust weights kept
    outliers: tuple[int, ...]  # indices of points given zero weight at the end
    change_mm: float  # displacement of the scalp points' centroid, landmark fit -> refined
    change_deg: float  # rotation angle between landmark fit and refined
    clipped: bool  # the change was scaled back to the bound
    iterations: int
    converged: bool
    centre_mm: np.ndarray  # image-space centroid of the scalp points (the change is about it)
    covariance: np.ndarray  # 6x6 of the final correction (rotation vector rad, translation mm)
    warnings: tuple[str, ...] = field(default=())
    # RMS landmark residual |T l_k - a_k| (mm) before/after; NaN when no landmarks were given
    landmark_rms_before_mm: float = float("nan")
    landmark_rms_after_mm: float = float("nan")
    lift_mm: tuple[float, ...] = field(default=())  # estimated offset of lift groups 1, 2, ... (mm)
    residuals_mm: np.ndarray | None = None  # final point-to-plane residuals, lift removed (mm)

    def predicted_tre(self, targets_image) -> np.ndarray:
        """Predicted RMS error (mm) of the refined transform at image target(s) from scalp noise.

        First-order propagation of the covariance of the 6-DoF correction (`_covariance`) to
        the target displacement w x (r - c) + t.  It counts only the
        scatter of the digitised points about the skin, not an error in the skin mesh itself.
        """
        r = np.atleast_2d(np.asarray(targets_image, dtype=float)) - self.centre_mm
        out = np.empty(len(r))
        for i, d in enumerate(r):
            g = np.hstack([-_skew(d), np.eye(3)])  # displacement = -[d]x w + t
            out[i] = np.sqrt(max(np.trace(g @ self.covariance @ g.T), 0.0))
        return out if np.ndim(targets_image) > 1 else out[0]

    def rotation_sd_deg(self) -> float:
        """Predicted RMS rotation error (deg) of the refined transform."""
        return float(np.degrees(np.sqrt(max(np.trace(self.covariance[:3, :3]), 0.0))))


def require_points(points: np.ndarray) -> None:
    """Refuse fewer scalp points than a surface fit needs."""
    if len(points) < MIN_POINTS:
        raise SurfaceRefinementError(f"{len(points)} scalp points; surface refinement needs at least {MIN_POINTS}, spread over the head")


def refine_on_surface(image_from_tracker: np.ndarray, points_tracker, skin, *,
                      max_translation_mm: float = 10.0, max_rotation_deg: float = 10.0,
                      on_exceed: str = "raise", max_iterations: int = 60,
                      tolerance_mm: float = 1e-3, landmarks=None, fle_mm: float = DEFAULT_FLE_MM,
                      point_noise_mm: float = DEFAULT_POINT_NOISE_MM, lift_groups=None,
                      balance=None, max_lift_mm: float = MAX_LIFT_MM) -> SurfaceRefinement:
    """Refine a landmark registration with scalp points.  skin: trimesh.Trimesh or SkinIndex.

    landmarks: None (scalp points only), or (image (K, 3), tracker (K, 3)) matched landmark
    pairs, fitted jointly with the points, weighted by fle_mm (one number, or one per landmark)
    and point_noise_mm (both 3-D RMS).  lift_groups: None, or (N,) ints (0 = bare skin, g >= 1
    = lifted by an unknown l_g in [0, max_lift_mm]).  balance: None, or (N,) region labels.
    """
    initial = np.asarray(image_from_tracker, dtype=float)
    if not frames.is_rigid(initial, 1e-6):
        raise SurfaceRefinementError("initial image_from_tracker is not a rigid 4x4 transform")
    p = np.asarray(points_tracker, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3:
        raise SurfaceRefinementError(f"scalp points must be an (N, 3) array of mm, got shape {p.shape}")
    if not np.all(np.isfinite(p)):
        raise SurfaceRefinementError("NaN or infinite scalp point coordinates: remove those rows")
    require_points(p)
    if on_exceed not in ("raise", "clip"):
        raise ValueError(f"on_exceed must be 'raise' or 'clip', got {on_exceed!r}")
    index = skin if isinstance(skin, SkinIndex) else skin_index(_as_mesh(skin))
    lm_image, lm0 = _landmark_pairs(landmarks, initial)
    fle = np.atleast_1d(np.asarray(fle_mm, dtype=float))
    for name, v in (("fle_mm", fle), ("point_noise_mm", np.atleast_1d(point_noise_mm))):
        if not np.all(np.isfinite(v)) or np.any(v <= 0):
            raise SurfaceRefinementError(f"{name} must be a positive number of mm, got {v if v.size > 1 else v[0]}")
    if lm0 is not None and fle.size not in (1, len(lm0)):
        raise SurfaceRefinementError(f"{fle.size} FLE values for {len(lm0)} landmarks: give one, or one per landmark")
    # per landmark residual row (3 per landmark): 1 / variance
    inv_var_l = np.repeat(np.broadcast_to(3.0 / fle**2, (len(lm0) if lm0 is not None else fle.size,)), 3)
    var_p = point_noise_mm**2 / 3.0
    groups, n_lift = _lift_groups(lift_groups, len(p))
    bal = _balance_weights(balance, len(p))
    lift = np.zeros(n_lift + 1)  # lift[0] = 0: bare skin

    p0 = frames.apply(initial, p)  # scalp points in image space under the landmark fit
    c = p0.mean(axis=0)
    radius = np.sqrt(((p0 - c) ** 2).sum(axis=1).mean())  # makes rotation and mm comparable
    before = index.signed_distance(p0)

    delta = np.eye(4)  # image-side correction: refined = delta @ initial
    converged = False
    it = 0
    steps: list[float] = []
    for it in range(1, max_iterations + 1):
        x = frames.apply(delta, p0)
        q, n, _ = index.nearest(x)
        r = np.einsum("ij,ij->i", x - q, n) - lift[groups]
        w = _tukey(r) * bal
        jac = np.hstack([np.cross(x - c, n) / radius, n, -_one_hot(groups, n_lift)])  # rotation in mm at `radius`
        jw = jac * w[:, None]
        h = jw.T @ jac / var_p
        g = jw.T @ r / var_p
        if lm0 is not None:
            xl = frames.apply(delta, lm0)
            jl = _landmark_jacobian(xl - c) / np.array([radius] * 3 + [1.0] * 3)
            h[:6, :6] += jl.T @ (jl * inv_var_l[:, None])
            g[:6] += jl.T @ ((xl - lm_image).ravel() * inv_var_l)
        # Truncated solve: no motion along directions the points do not constrain (a sphere
        # leaves rotation about its centre free; drifting there would only add error).
        step = -np.linalg.lstsq(h, g, rcond=WEAK_RATIO)[0]
        if n_lift:
            lift[1:] = np.clip(lift[1:] + step[6:], 0.0, max_lift_mm)  # hair lifts, never sinks
            step = step[:6]
        rot = frames.axis_angle(step[:3], np.linalg.norm(step[:3]) / radius) if np.any(step[:3]) else np.eye(3)
        delta = _about(rot, step[3:], c) @ delta
        size = float(np.linalg.norm(step))
        steps.append(size)
        # Done when the step is negligible, or when it stops shrinking at the scale of the
        # sample spacing: the nearest sample then flips back and forth (a 2-cycle of a few
        # hundredths of a mm), which is convergence at the resolution of the skin index.
        if size < tolerance_mm or (it > 2 and size < 0.2 * index.spacing_mm and size >= 0.95 * steps[-3]):
            converged = True
            break

    notes = []
    weak = _weakest_direction(h[:6, :6], radius)
    if weak is not None:
        notes.append(weak)
    change_mm, change_deg = _change(delta, c)
    clipped = False
    if change_mm > max_translation_mm or change_deg > max_rotation_deg:
        if on_exceed == "raise":
            raise SurfaceRefinementError(
                f"surface refinement would move the landmark registration by {change_mm:.1f} mm / "
                f"{change_deg:.1f} deg, beyond the bound {max_translation_mm:g} mm / "
                f"{max_rotation_deg:g} deg: check the landmarks and the subject, or raise the bound")
        delta = _clip(delta, c, max_translation_mm, max_rotation_deg)
        change_mm, change_deg = _change(delta, c)
        clipped = True
        notes.append(f"surface refinement was clipped to the bound {max_translation_mm:g} mm / {max_rotation_deg:g} deg")
    if not converged:
        notes.append(f"ICP did not converge in {max_iterations} iterations")
    if lm0 is not None:
        off = np.linalg.norm(frames.apply(delta, lm0) - lm_image, axis=1)
        fle_k = np.broadcast_to(fle, off.shape)
        if np.any(off > LANDMARK_WARN_FLE * fle_k):
            k = int(np.argmax(off / fle_k))
            notes.append(f"landmark {k} is {off[k]:.1f} mm from the joint fit, more than {LANDMARK_WARN_FLE:g} x FLE "
                         f"{fle_k[k]:g} mm: it pulls the fit; touch it again, or refine without the landmarks")
    for note in notes:
        warnings.warn(note, RegistrationWarning, stacklevel=2)

    x = frames.apply(delta, p0)
    q, n, _ = index.nearest(x)
    after = np.einsum("ij,ij->i", x - q, n) - lift[groups]
    keep = _tukey(after) > 0
    joint = None
    if lm0 is not None:
        jl = _landmark_jacobian(frames.apply(delta, lm0) - c)
        joint = (jl.T @ (jl * inv_var_l[:, None]), var_p)
    cov = _covariance(x, n, c, after, joint, _one_hot(groups, n_lift), bal)
    return SurfaceRefinement(
        initial=initial,
        refined=delta @ initial,
        rms_before_mm=float(np.sqrt(np.mean(before**2))),
        rms_after_mm=float(np.sqrt(np.mean(after**2))),
        inlier_rms_after_mm=float(np.sqrt(np.mean(after[keep] ** 2))) if keep.any() else float("nan"),
        outliers=tuple(int(i) for i in np.flatnonzero(~keep)),
        change_mm=change_mm,
        change_deg=change_deg,
        clipped=clipped,
        iterations=it,
        converged=converged,
        centre_mm=c,
        covariance=cov,
        warnings=tuple(notes),
        landmark_rms_before_mm=_landmark_rms(np.eye(4), lm0, lm_image),
        landmark_rms_after_mm=_landmark_rms(delta, lm0, lm_image),
        lift_mm=tuple(float(v) for v in lift[1:]),
        residuals_mm=after,
    )


def _lift_groups(lift_groups, n: int) -> tuple[np.ndarray, int]:
    if lift_groups is None:
        return np.zeros(n, dtype=int), 0
    g = np.asarray(lift_groups)
    if g.shape != (n,) or not np.issubdtype(g.dtype, np.integer) or np.any(g < 0):
        raise SurfaceRefinementError(f"lift_groups must be {n} integers >= 0 (0 = bare skin), one per scalp point")
    if not np.any(g == 0):
        raise SurfaceRefinementError("every scalp point is in a lift group: the lift is then not identifiable; "
                                     "digitise some bare skin (forehead, nose bridge, behind the ears)")
    return g.astype(int), int(g.max())


def _one_hot(groups: np.ndarray, n_lift: int) -> np.ndarray:
    """(N, n_lift): 1 where point i is in lift group j + 1."""
    return (groups[:, None] == np.arange(1, n_lift + 1)[None, :]).astype(float)


def _balance_weights(balance, n: int) -> np.ndarray:
    """Per-point factor <= 1: a region with more than the mean count per region is scaled to it."""
    if balance is None:
        return np.ones(n)
    lab = np.asarray(balance)
    if lab.shape != (n,):
        raise SurfaceRefinementError(f"balance must give one region label per scalp point ({n}), got shape {lab.shape}")
    _, inv, counts = np.unique(lab, return_inverse=True, return_counts=True)
    mean = n / len(counts)
    return np.minimum(1.0, mean / counts[inv])


def _as_mesh(skin) -> trimesh.Trimesh:
    if isinstance(skin, trimesh.Trimesh):
        return skin
    raise SurfaceRefinementError(f"skin must be a trimesh.Trimesh or SkinIndex, got {type(skin).__name__}")


def _landmark_pairs(landmarks, initial):
    """(image (K, 3), tracker landmarks mapped by the initial fit (K, 3)), or (None, None)."""
    if landmarks is None:
        return None, None
    try:
        a, b = (np.asarray(x, dtype=float) for x in landmarks)
    except (TypeError, ValueError):
        raise SurfaceRefinementError("landmarks must be a pair (image (K, 3), tracker (K, 3)) of mm arrays") from None
    if a.ndim != 2 or a.shape[1] != 3 or a.shape != b.shape or len(a) == 0:
        raise SurfaceRefinementError(
            f"landmarks must be matched (K, 3) image and tracker arrays, got shapes {a.shape} and {b.shape}")
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        raise SurfaceRefinementError("NaN or infinite landmark coordinates: remove those landmarks")
    return a, frames.apply(initial, b)


def _landmark_jacobian(d: np.ndarray) -> np.ndarray:
    """(3K, 6) derivative of the landmark residuals w x d + t by (w in rad, t in mm)."""
    j = np.zeros((len(d), 3, 6))
    # -[d]x, row by row: w x d = -d x w
    j[:, 0, 1], j[:, 0, 2] = d[:, 2], -d[:, 1]
    j[:, 1, 0], j[:, 1, 2] = -d[:, 2], d[:, 0]
    j[:, 2, 0], j[:, 2, 1] = d[:, 1], -d[:, 0]
    j[:, :, 3:] = np.eye(3)
    return j.reshape(-1, 6)


def _landmark_rms(delta, lm0, lm_image) -> float:
    if lm0 is None:
        return float("nan")
    return float(np.sqrt(np.mean(((frames.apply(delta, lm0) - lm_image) ** 2).sum(axis=1))))


def _tukey(r: np.ndarray) -> np.ndarray:
    """Tukey biweight weights; scale 1.4826 * median |r| (the residuals should centre on 0)."""
    scale = max(1.4826 * np.median(np.abs(r)), MIN_SCALE_MM)
    u = r / (TUKEY_C * scale)
    return np.where(np.abs(u) < 1, (1 - u**2) ** 2, 0.0)


def _about(rot: np.ndarray, t: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Rotate by rot about point c, then translate by t."""
    return frames.make_pose(rot, c - rot @ c + t)


def _change(delta: np.ndarray, c: np.ndarray) -> tuple[float, float]:
    moved = frames.apply(delta, c)
    return float(np.linalg.norm(moved - c)), float(np.degrees(frames.rotation_angle(delta[:3, :3])))


def _clip(delta, c, max_mm, max_deg) -> np.ndarray:
    """Scale the correction (rotation vector about c and c's displacement) back to the bound."""
    r = delta[:3, :3]
    ang = frames.rotation_angle(r)
    axis = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    shift = frames.apply(delta, c) - c
    s = min(1.0,
            max_mm / np.linalg.norm(shift) if np.linalg.norm(shift) > 0 else 1.0,
            np.radians(max_deg) / ang if ang > 0 else 1.0)
    rot = frames.axis_angle(axis, s * ang) if ang > 0 and np.linalg.norm(axis) > 0 else np.eye(3)
    return _about(rot, s * shift, c)


def _covariance(x, n, c, r, joint=None, lift_cols=None, bal=None) -> np.ndarray:
    """Covariance of the Tukey M-estimate of the 6-DoF correction (rad, mm).

    Huber's approximation (Huber 1981, Sec. 7.6, Eq. 6.5) over the m points inside the
    biweight's support:  Cov = [sum psi^2 / (m - 6)] / [mean psi']^2 * (J^T J)^-1, with
    psi(r) = w(r) r.  Unlike the full sandwich, (J^T J)^-1 stays positive definite when some
    psi' < 0; unlike IRLS's sigma^2 (J^T W J)^-1 it is not ~15 % optimistic for Tukey weights.
    joint: (landmark information J_l^T J_l / s_l^2, s_p^2) when the fit was joint.  Its
    covariance is then Gauss-Markov with the stated variances, the weights the fit used:
    (0.95 J^T J / s_p^2 + J_l^T J_l / s_l^2)^-1, 0.95 being the biweight's efficiency.  The
    residual scatter is no estimate of s_p there: the joint optimum trades surface residual
    for landmark residual, so the points' scatter grows exactly when the landmarks help.
    lift_cols (N, G): lift parameters fitted with the pose; the 6x6 returned is the pose block
    of the full inverse (the pose's uncertainty with the lifts unknown).  bal: the region
    factors, as the weights of a weighted fit (sandwich (J'BJ)^-1 J'B^2J (J'BJ)^-1).
    """
    scale = max(1.4826 * np.median(np.abs(r)), MIN_SCALE_MM)
    u = r / (TUKEY_C * scale)
    inside = np.abs(u) < 1
    m = int(inside.sum())
    if m <= 6:
        return np.full((6, 6), np.inf)
    ui, ri = u[inside], r[inside]
    psi = ri * (1 - ui**2) ** 2
    dpsi = (1 - ui**2) * (1 - 5 * ui**2)
    if dpsi.mean() <= 0:
        return np.full((6, 6), np.inf)
    jac = np.hstack([np.cross(x[inside] - c, n[inside]), n[inside]])  # rotation in rad here
    k = 6
    if lift_cols is not None and lift_cols.shape[1]:
        jac = np.hstack([jac, -lift_cols[inside]])
        k = jac.shape[1]
    b = np.ones(m) if bal is None else bal[inside]
    jb = jac * b[:, None]
    if joint is not None:
        lm_info, var_p = joint
        info = TUKEY_EFFICIENCY * jb.T @ jac / var_p
        info[:6, :6] += lm_info
        return np.linalg.pinv(info)[:6, :6]
    if m <= k:
        return np.full((6, 6), np.inf)
    factor = (psi**2).sum() / (m - k) / dpsi.mean() ** 2
    bread = np.linalg.pinv(jb.T @ jac)
    return (factor * bread @ (jb.T @ jb) @ bread)[:6, :6]


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])


def _weakest_direction(h: np.ndarray, radius: float) -> str | None:
    """A warning when the points barely constrain some motion (e.g. a sphere-like patch)."""
    vals, vecs = np.linalg.eigh(h)
    if vals[-1] <= 0 or vals[0] / vals[-1] > WEAK_RATIO:
        return None
    v = vecs[:, 0]
    kind = "rotation" if np.linalg.norm(v[:3]) > np.linalg.norm(v[3:]) else "translation"
    return (f"the scalp points barely constrain a {kind} (conditioning {vals[0] / vals[-1]:.1e}): "
            "digitise points over more of the head (forehead, temples, back)")
