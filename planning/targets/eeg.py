"""10-20 and 10-10 positions on the subject's own skin (Jurcak et al. 2007, the "UI" system).

Jurcak, Tsuzuki & Dan, "10/20, 10/10, and 10/5 systems revisited: their validity as relative
head-surface-based positioning systems", NeuroImage 34:1600-1611 (2007), define the
*unambiguous illustrative* (UI) 10-10 system from four landmarks, Nz, Iz, LPA and RPA, by
plane sections of the head surface, each divided in percentages of its length:

1. The midline curve is the skin cut by the plane through Nz, Iz and Cz; the central coronal
   curve the skin cut by the plane through LPA, RPA and Cz; Cz is the point that halves both
   (found by iterating: halve the midline, put the coronal plane through that point, halve
   the coronal curve, repeat until the two midpoints agree).
2. Midline Nz -> Iz in 10 % steps: Nz, Fpz, AFz, Fz, FCz, Cz, CPz, Pz, POz, Oz, Iz.
   Coronal LPA -> RPA in 10 % steps: T9 (= LPA), T7, C5, C3, C1, Cz, C2, C4, C6, T8, T10 (= RPA).
3. Circumferential curves (plane through the two midline ends and the side point), each half
   (front to T7, T7 to back) in fifths, 10 % steps of a symmetric curve, so that T7 is the
   coronal curve's point and no second T7 arises: Fpz-T7-Oz gives Fp1, AF7, F7, FT7, T7, TP7, P7, PO7, O1 (left) and
   Fp2 ... O2 (right); Nz-T9-Iz gives F9, FT9, TP9, P9, PO9, I1 and the right ones.
4. The curves across the head through a midline point (plane through the left point, the
   midline point and the right point), each half in quarters (halves for AF and PO):
   F7-Fz-F8 gives F5, F3, F1, F2, F4, F6, and likewise FC, CP, P; AF7-AFz-AF8 gives AF3, AF4;
   PO7-POz-PO8 gives PO3, PO4.

The 10-20 subset: Fp1, Fpz, Fp2, F7, F3, Fz, F4, F8, T7, C3, Cz, C4, T8, P7, P3, Pz, P4, P8,
O1, Oz, O2 (T7/T8/P7/P8 are the old T3/T4/T5/T6; both names are accepted).

Landmarks: stimnav's `lpa`/`rpa` are pre-auricular points (see the subject's
`landmark_method`), `nasion` and `inion` the skin nasion and the external occipital
protuberance; Jurcak's LPA/RPA are pre-auricular points too, but where the MRI marks them
differs by a centimetre between conventions (DESIGN.md, "Landmark definitions disagree"),
and every position inherits that.

Lengths are measured along the polyline the plane cuts from the triangle mesh, so the
split points are exact for that polyline; against the smooth head the error is of the
order of the chord error of the mesh, well under a millimetre for 2-4 mm triangles.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import trimesh

SYSTEMS = ("10-20", "10-10")
LANDMARKS = ("nasion", "inion", "lpa", "rpa")
ALIASES = {"T3": "T7", "T4": "T8", "T5": "P7", "T6": "P8"}

MIDLINE = ("Nz", "Fpz", "AFz", "Fz", "FCz", "Cz", "CPz", "Pz", "POz", "Oz", "Iz")
CORONAL = ("T9", "T7", "C5", "C3", "C1", "Cz", "C2", "C4", "C6", "T8", "T10")
UPPER_LEFT = ("Fpz", "Fp1", "AF7", "F7", "FT7", "T7", "TP7", "P7", "PO7", "O1", "Oz")
UPPER_RIGHT = ("Fpz", "Fp2", "AF8", "F8", "FT8", "T8", "TP8", "P8", "PO8", "O2", "Oz")
# 10 % and 20 % of the lower curve (N1, AF9) lie on the face and are not part of the 10-10 set.
LOWER_LEFT = (None, None, None, "F9", "FT9", "T9", "TP9", "P9", "PO9", "I1", None)
LOWER_RIGHT = (None, None, None, "F10", "FT10", "T10", "TP10", "P10", "PO10", "I2", None)
# (left end, midline point, right end, names from left to right between them)
ROWS = (
    ("AF7", "AFz", "AF8", (None, "AF3", None), (None, "AF4", None)),
    ("F7", "Fz", "F8", ("F5", "F3", "F1"), ("F2", "F4", "F6")),
    ("FT7", "FCz", "FT8", ("FC5", "FC3", "FC1"), ("FC2", "FC4", "FC6")),
    ("TP7", "CPz", "TP8", ("CP5", "CP3", "CP1"), ("CP2", "CP4", "CP6")),
    ("P7", "Pz", "P8", ("P5", "P3", "P1"), ("P2", "P4", "P6")),
    ("PO7", "POz", "PO8", (None, "PO3", None), (None, "PO4", None)),
)
SUBSET_10_20 = (
    "Fp1", "Fpz", "Fp2", "F7", "F3", "Fz", "F4", "F8", "T7", "C3", "Cz", "C4", "T8",
    "P7", "P3", "Pz", "P4", "P8", "O1", "Oz", "O2",
)


# The 10-10 names row by row, front to back, each row from left to right (a picker's order).
LAYOUT = (
    ("Nz",),
    ("Fp1", "Fpz", "Fp2"),
    ("AF7", "AF3", "AFz", "AF4", "AF8"),
    ("F9", "F7", "F5", "F3", "F1", "Fz", "F2", "F4", "F6", "F8", "F10"),
    ("FT9", "FT7", "FC5", "FC3", "FC1", "FCz", "FC2", "FC4", "FC6", "FT8", "FT10"),
    ("T9", "T7", "C5", "C3", "C1", "Cz", "C2", "C4", "C6", "T8", "T10"),
    ("TP9", "TP7", "CP5", "CP3", "CP1", "CPz", "CP2", "CP4", "CP6", "TP8", "TP10"),
    ("P9", "P7", "P5", "P3", "P1", "Pz", "P2", "P4", "P6", "P8", "P10"),
    ("PO9", "PO7", "PO3", "POz", "PO4", "PO8", "PO10"),
    ("O1", "Oz", "O2"),
    ("I1", "Iz", "I2"),
)


def position_names() -> tuple[str, ...]:
    return tuple(n for row in LAYOUT for n in row)


class EegError(ValueError):
    """The 10-10 construction cannot be made on this head (landmarks missing or odd)."""


@dataclass
class Arc:
    """A piece of a plane section of the skin, as a polyline from its start to its end."""

    points: np.ndarray  # (P, 3)
    origin: np.ndarray  # a point of the plane
    normal: np.ndarray  # the plane's unit normal
    cum: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        self.cum = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(self.points, axis=0), axis=1))]

    @property
    def length_mm(self) -> float:
        return float(self.cum[-1])

    def at_mm(self, s_mm: float) -> np.ndarray:
        s = float(np.clip(s_mm, 0.0, self.cum[-1]))
        return np.array([np.interp(s, self.cum, self.points[:, i]) for i in range(3)])

    def at(self, fraction: float) -> np.ndarray:
        return self.at_mm(fraction * self.length_mm)

    def param_mm(self, point: np.ndarray) -> float:
        """Arc length to the polyline point nearest `point`."""
        return float(_nearest_param(self.points, self.cum, np.asarray(point, float))[0])


def _nearest_param(points: np.ndarray, cum: np.ndarray, q: np.ndarray) -> tuple[float, float]:
    """(arc length, distance) of the point of polyline `points` nearest q."""
    a, b = points[:-1], points[1:]
    ab = b - a
    L2 = np.einsum("ij,ij->i", ab, ab)
    t = np.clip(np.einsum("ij,ij->i", q - a, ab) / np.where(L2 > 0, L2, 1.0), 0.0, 1.0)
    d = np.linalg.norm(a + t[:, None] * ab - q, axis=1)
    k = int(np.argmin(d))
    return float(cum[k] + t[k] * np.sqrt(L2[k])), float(d[k])


def section_loops(mesh: trimesh.Trimesh, origin, normal) -> list[np.ndarray]:
    """The closed curves (each (P, 3), last point = first) the plane cuts from the mesh."""
    path = mesh.section(plane_normal=np.asarray(normal, float), plane_origin=np.asarray(origin, float))
    if path is None:
        return []
    out = []
    for loop in path.discrete:
        loop = np.asarray(loop, float)
        if np.linalg.norm(loop[0] - loop[-1]) > 1e-6:
            loop = np.vstack([loop, loop[:1]])  # a closed section (the skin is watertight)
        out.append(loop)
    return out


def _cum(loop: np.ndarray) -> np.ndarray:
    return np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(loop, axis=0), axis=1))]


def _walk(loop: np.ndarray, cum: np.ndarray, s0: float, s1: float) -> np.ndarray:
    """The polyline along a closed loop from arc length s0 to s1 (s0 <= s1 <= s0 + length)."""
    L = cum[-1]
    pts = np.vstack([loop[:-1], loop[:-1], loop[:-1], loop[:1]])
    cs = np.r_[cum[:-1], cum[:-1] + L, cum[:-1] + 2 * L, 3 * L]
    s0, s1 = s0 % L, s0 % L + (s1 - s0)
    inner = (cs > s0) & (cs < s1)
    at = lambda s: np.array([np.interp(s, cs, pts[:, i]) for i in range(3)])
    return np.vstack([at(s0), pts[inner], at(s1)])


def section_arc(mesh: trimesh.Trimesh, start, via, end) -> Arc:
    """The skin curve cut by the plane through start, via and end, from (the curve point
    nearest) start to end, on the side that passes via."""
    a, c, b = (np.asarray(p, float) for p in (start, via, end))
    n = np.cross(c - a, b - a)
    if np.linalg.norm(n) < 1e-6 * max(np.linalg.norm(c - a), 1.0) ** 2:
        raise EegError("three points of a 10-10 curve are in line; check the landmarks")
    n /= np.linalg.norm(n)
    best = None
    for loop in section_loops(mesh, a, n):
        cum = _cum(loop)
        fits = [_nearest_param(loop, cum, p) for p in (a, c, b)]
        worst = max(f[1] for f in fits)
        if best is None or worst < best[0]:
            best = (worst, loop, cum, [f[0] for f in fits])
    if best is None:
        raise EegError("a 10-10 plane misses the skin; check the landmarks lie on the head")
    _, loop, cum, (sa, sc, sb) = best
    L = cum[-1]
    fwd = lambda s: (s - sa) % L  # arc length walking forwards from start
    if not fwd(sc) <= fwd(sb):  # via is not on the forward way: walk the loop the other way
        loop, cum = loop[::-1], L - cum[::-1]
        sa, sb = L - sa, L - sb
        fwd = lambda s: (s - sa) % L
    return Arc(_walk(loop, cum, sa, sa + fwd(sb)), a, n)


def walk_along(mesh: trimesh.Trimesh, start, direction, normal, distance_mm: float) -> Arc:
    """The skin curve from `start` for `distance_mm`, heading along the tangent `direction`,
    in the plane spanned by `direction` and the surface `normal` at start."""
    p, t, n = (np.asarray(v, float) for v in (start, direction, normal))
    t = t - (t @ n) * n
    if np.linalg.norm(t) < 1e-9:
        raise EegError("the walking direction is along the surface normal; pick another direction")
    t /= np.linalg.norm(t)
    pn = np.cross(n, t)
    loops = section_loops(mesh, p, pn)
    if not loops:
        raise EegError("the point is not on the skin")
    fits = [(_nearest_param(lp, _cum(lp), p), lp) for lp in loops]
    (s0, _), loop = min(fits, key=lambda f: f[0][1])
    cum = _cum(loop)
    k = int(np.searchsorted(cum, s0, side="right")) - 1
    k = min(max(k, 0), len(loop) - 2)
    if (loop[k + 1] - loop[k]) @ t < 0:
        loop, cum = loop[::-1], cum[-1] - cum[::-1]
        s0 = cum[-1] - s0
    if distance_mm >= cum[-1]:
        raise EegError(f"{distance_mm:.0f} mm is longer than the whole skin curve ({cum[-1]:.0f} mm)")
    return Arc(_walk(loop, cum, s0, s0 + distance_mm), p, pn)


@dataclass
class EegPositions:
    positions: dict[str, np.ndarray]  # name -> skin point (image mm)
    arcs: dict[str, Arc]  # curve name -> the arc the positions were cut from
    cz_iterations: int
    cz_mismatch_mm: float  # |midline midpoint - coronal midpoint| at the end
    landmarks: dict[str, np.ndarray]

    def subset(self, system: str) -> dict[str, np.ndarray]:
        if system not in SYSTEMS:
            raise EegError(f"unknown EEG system {system!r}: use 10-20 or 10-10")
        if system == "10-10":
            return dict(self.positions)
        return {k: self.positions[k] for k in SUBSET_10_20}

    def get(self, name: str) -> np.ndarray:
        return self.positions[canonical_name(name, self.positions)]


def canonical_name(name: str, known) -> str:
    """The 10-10 name for a name as typed (case-insensitive; T3/T4/T5/T6 accepted)."""
    by_lower = {k.lower(): k for k in known}
    key = ALIASES.get(name.strip().upper(), name.strip())
    k = by_lower.get(key.lower())
    if k is None:
        raise EegError(f"unknown 10-10 position {name!r}: use a name like F3, Cz, FC1 or T7 (see `stimnav targets --eeg 10-10`)")
    return k


def _up(lm: dict[str, np.ndarray]) -> np.ndarray:
    u = np.cross(lm["rpa"] - lm["lpa"], lm["nasion"] - lm["inion"])
    return u / np.linalg.norm(u)


def check_landmarks(landmarks: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    missing = [k for k in LANDMARKS if k not in landmarks]
    if missing:
        raise EegError(
            f"the subject has no {', '.join(missing)} landmark{'s' if len(missing) > 1 else ''}: "
            "10-10 positions need nasion, inion, lpa and rpa (add them to subject.json)"
        )
    lm = {k: np.asarray(landmarks[k], float) for k in LANDMARKS}
    if np.linalg.norm(lm["nasion"] - lm["inion"]) < 50 or np.linalg.norm(lm["rpa"] - lm["lpa"]) < 50:
        raise EegError("nasion-inion or lpa-rpa are less than 5 cm apart: check the landmarks (image mm)")
    if (lm["rpa"] - lm["lpa"]) @ np.array([1.0, 0, 0]) <= 0:
        raise EegError("rpa is not to the right of lpa (image +x): the landmarks are swapped or the image is not RAS")
    return lm


def eeg_positions(skin: trimesh.Trimesh, landmarks: dict[str, np.ndarray], tol_mm: float = 0.01, max_iter: int = 60) -> EegPositions:
    """Every 10-10 position of the UI system on this skin, from nasion, inion, lpa, rpa."""
    lm = check_landmarks(landmarks)
    nz, iz, lpa, rpa = lm["nasion"], lm["inion"], lm["lpa"], lm["rpa"]
    up = _up(lm)
    # start Cz on the skin straight above the landmarks' centre
    centre = (nz + iz + lpa + rpa) / 4
    loc, _, _ = skin.ray.intersects_location((centre + 400 * up)[None], (-up)[None], multiple_hits=False)
    if len(loc) == 0:
        raise EegError("no skin above the landmarks' centre: check the landmarks are on this head")
    cz = np.asarray(loc[0], float)
    it = 0
    for it in range(1, max_iter + 1):
        mid = section_arc(skin, nz, cz, iz).at(0.5)
        new = section_arc(skin, lpa, mid, rpa).at(0.5)
        step = np.linalg.norm(new - cz)
        cz = new
        if step < tol_mm:
            break
    sag = section_arc(skin, nz, cz, iz)
    cor = section_arc(skin, lpa, cz, rpa)
    mismatch = float(np.linalg.norm(sag.at(0.5) - cor.at(0.5)))
    pos: dict[str, np.ndarray] = {}
    arcs = {"Nz-Cz-Iz": sag, "LPA-Cz-RPA": cor}
    for names, arc in ((MIDLINE, sag), (CORONAL, cor)):
        for k, name in enumerate(names):
            pos.setdefault(name, arc.at(k / 10))
    pos["Cz"] = cz
    # each half of a circumferential curve in fifths, so T7 (T9) is the coronal curve's point
    for names, key, side in (
        (UPPER_LEFT, "Fpz-T7-Oz", "T7"), (UPPER_RIGHT, "Fpz-T8-Oz", "T8"),
        (LOWER_LEFT, "Nz-T9-Iz", "T9"), (LOWER_RIGHT, "Nz-T10-Iz", "T10"),
    ):
        arc = arcs[key] = section_arc(skin, pos[names[0] or "Nz"], pos[side], pos[names[-1] or "Iz"])
        s_side = arc.param_mm(pos[side])
        for k, name in enumerate(names):
            if name is None or name in pos:
                continue
            pos[name] = arc.at_mm(s_side * k / 5 if k < 5 else s_side + (arc.length_mm - s_side) * (k - 5) / 5)
    for left, mid, right, lnames, rnames in ROWS:
        arc = arcs[f"{left}-{mid}-{right}"] = section_arc(skin, pos[left], pos[mid], pos[right])
        s_mid = arc.param_mm(pos[mid])
        n = len(lnames) + 1
        for k, name in enumerate(lnames, start=1):
            if name is not None:
                pos[name] = arc.at_mm(s_mid * k / n)
        for k, name in enumerate(rnames, start=1):
            if name is not None:
                pos[name] = arc.at_mm(s_mid + (arc.length_mm - s_mid) * k / n)
    return EegPositions(pos, arcs, it, mismatch, lm)


__all__ = [
    "ALIASES",
    "Arc",
    "EegError",
    "EegPositions",
    "SUBSET_10_20",
    "SYSTEMS",
    "canonical_name",
    "check_landmarks",
    "eeg_positions",
    "position_names",
    "section_arc",
    "section_loops",
    "walk_along",
]
