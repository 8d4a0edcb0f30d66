"""Targets the way clinicians and papers name them: MNI coordinates, 10-10 positions, presets.

Every named target comes out the same way: a scalp point (`entry_mm`), the cortex point it
reaches (`cortex_mm`) and the scalp-to-cortex distance, both the nearest (`depth_mm`) and
along the coil axis (`axis_depth_mm`, the coil placed as `planning.placement.coil` places it). Motor
threshold grows with that distance, about 2.8 % of stimulator output per mm (Stokes et al.
2005, J Neurophysiol 94:4520-4527), so it is shown with every target.

- MNI: `Subject.mni_to_image` takes MNI152 mm to this subject's image (through the subject's
  nonlinear warp where it has one, the affine otherwise; identity on Colin 27 and fsaverage,
  which are in MNI space). The image point is projected to the nearest cortex; the entry is
  the scalp point whose coil axis passes through that cortex point.
- 10-10 positions: `planning.targets.eeg` on the skin; the cortex point is the nearest below.
- Beam F3 (Beam, Borckardt, Reeves & George 2009, Brain Stimulation 2:50-54): from three tape
  measurements, nasion-inion over the vertex (NI), tragus-tragus over the vertex (TT) and the
  head circumference (HC), the BeamF3 calculator gives
      X = 0.1154 * HC            (along the circumference, from the midline to the left)
      Y = 0.2637 * (NI + TT) / 2 (from Cz towards the X point)
  These constants agree with a sphere model of the 10-20 system: on a sphere F3 lies
  0.2616 * (NI + TT) / 2 from Cz (computed in tests/planning/targets/test_named.py). Here the
  tape is laid on the skin: NI and TT are the midline and coronal curves of the 10-10
  construction (stimnav's lpa/rpa are pre-auricular points, next to the tragus); HC is the
  10-20 circumference through Fpz, T7, Oz and T8 (Jasper 1958; the curves of the 10-10
  construction); the X point lies X along it from Fpz (the midline), to the left; F3 lies Y
  along the scalp geodesic from Cz to the X point (a tape follows the geodesic). Taking the
  circumference over nasion and inion instead and X from the nasion moves Beam F3 about 4 mm
  further from the 10-10 F3 on both built-in heads (12.0 vs 8.0 mm on Colin 27).
- M1 hand knob: MNI (-37, -21, 58), the M1 centroid of Mayka, Corcos, Leurgans & Vaillancourt
  2006 (NeuroImage 31:1453-1474, HMAT), on the precentral knob that Yousry et al. 1997 (Brain
  120:141-157) identified as the hand area: a starting point for a hotspot search.
- "N cm anterior": from a target's scalp entry, N cm along the scalp in the anterior
  direction (inion -> nasion), on the skin curve in the plane of that direction and the scalp
  normal (the "5 cm rule": DLPFC 5 cm anterior of the motor hotspot, Pascual-Leone et al. 1996).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from stimnav.planning.files.atomic_write import atomic_open
from stimnav.planning.placement.coil import DEFAULT_COIL_RADIUS_MM, solve_contact
from stimnav.planning.targets.eeg import EegError, EegPositions, eeg_positions, walk_along
from stimnav.planning.placement.scalp import surface_of
from stimnav.planning.targets.target import Target

M1_HAND_MNI = np.array([-37.0, -21.0, 58.0])
BEAM_X_PER_HC = 0.1154
BEAM_Y_PER_MEAN = 0.2637
PRESETS = ("beam-f3", "m1-hand")


class NamedTargetError(ValueError):
    """A named target cannot be placed on this subject."""


@dataclass
class NamedSite:
    """A named site on this head (a 10-10 position, an MNI point, a preset): the scalp point,
    the cortex point below it and the distances between them; `target()` makes it a Target."""

    name: str
    entry_mm: np.ndarray  # scalp point
    cortex_mm: np.ndarray | None  # the cortex point it reaches (None: the subject has no cortex)
    depth_mm: float | None  # scalp to nearest cortex
    axis_depth_mm: float | None  # scalp to cortex along the coil axis (None: the axis misses it)
    source: str = ""
    image_mm: np.ndarray | None = None  # the point as given (MNI targets), image mm
    extra: dict = field(default_factory=dict)

    def to_json(self) -> dict:
        out = {
            "name": self.name,
            "source": self.source,
            "entry_mm": self.entry_mm.tolist(),
            "cortex_mm": None if self.cortex_mm is None else self.cortex_mm.tolist(),
            "depth_mm": self.depth_mm,
            "axis_depth_mm": self.axis_depth_mm,
        }
        if self.image_mm is not None:
            out["image_mm"] = self.image_mm.tolist()
        out.update(self.extra)
        return out

    def target(self, **kw) -> Target:
        """This site as the one target type (the planner's, the session's, the plan file's):
        the cortex point with the scalp point as its entry (the line of stimulation), placed
        under a scalp point; `kw` sets angle_deg, tool, notes."""
        if self.cortex_mm is None:
            raise NamedTargetError(f"{self.name}: no cortex point below the scalp (the subject has no cortex surface)")
        kw.setdefault("notes", self.source)
        return Target(name=self.name, point_mm=self.cortex_mm, entry_mm=self.entry_mm, surface="skin", **kw)


def in_mni(subject, sites: list[NamedSite]) -> list[dict]:
    """Each site's points in MNI152 mm (`Subject.image_to_mni`: through the subject's warp where
    it has one): {"entry_mm": scalp point, "cortex_mm": cortex point or None}, one batch."""
    if not sites:
        return []
    pts = [s.entry_mm for s in sites] + [s.cortex_mm for s in sites if s.cortex_mm is not None]
    m = np.asarray(subject.image_to_mni(np.asarray(pts, float)), float).reshape(-1, 3)
    out, k = [], len(sites)
    for s in sites:
        cortex = None
        if s.cortex_mm is not None:
            cortex, k = m[k].tolist(), k + 1
        out.append({"entry_mm": m[len(out)].tolist(), "cortex_mm": cortex})
    return out


def _cortex(subject):
    return subject.cortex if subject.has_mesh("cortex") else None


def parse_mni(texts) -> list[tuple[str, list[float]]]:
    """'X,Y,Z' items, as typed or pasted (also several in one item separated by ';', and
    brackets allowed) -> [(name, [x, y, z])], named mni1, mni2, ..."""
    import math

    out = []
    for text in [texts] if isinstance(texts, str) else texts:
        for part in text.split(";"):
            part = part.strip()
            if not part:
                continue
            bits = part.translate(str.maketrans("()[],", "     ")).split()
            try:
                xyz = [float(b) for b in bits]
            except ValueError:
                raise NamedTargetError(f"MNI point {part!r}: write three numbers X,Y,Z in mm, e.g. -38,44,26") from None
            if len(xyz) != 3 or not all(math.isfinite(v) for v in xyz):
                raise NamedTargetError(f"MNI point {part!r}: write three finite numbers X,Y,Z in mm, e.g. -38,44,26")
            out.append((f"mni{len(out) + 1}", xyz))
    if not out:  # `--mni=` or `--mni=";"`: asked for points, gave none
        raise NamedTargetError("--mni is empty: write three numbers X,Y,Z in mm, e.g. --mni=-38,44,26")
    return out


def scalp_to_cortex(subject, scalp_mm: np.ndarray, radius_mm: float = DEFAULT_COIL_RADIUS_MM):
    """For scalp points (N, 3): nearest cortex points (N, 3), their distance (N,) and the
    distance along the coil axis (the inward scalp patch normal) to the cortex (N,; NaN
    where the axis misses it). None, None, None if the subject has no cortex."""
    cortex = _cortex(subject)
    if cortex is None:
        return None, None, None
    p = np.atleast_2d(np.asarray(scalp_mm, float))
    q, d, _ = cortex.nearest.on_surface(p)
    n = surface_of(subject.skin).patch_normal(p, radius_mm)
    _, axis = surface_of(cortex).first_hit(p, -n)
    axis = np.where(np.isfinite(axis), axis, np.nan)
    return np.asarray(q, float), np.asarray(d, float), axis


def _on_skin(subject, points: np.ndarray) -> np.ndarray:
    q, _, _ = subject.skin.nearest.on_surface(np.atleast_2d(points))
    return np.asarray(q, float)


def target_at_scalp(subject, name: str, scalp_mm, source: str, **extra) -> NamedSite:
    """A target under a scalp point: the nearest cortex below it (as a click on the skin)."""
    p = np.asarray(scalp_mm, float)
    q, d, axis = scalp_to_cortex(subject, p)
    if q is None:
        return NamedSite(name, p, None, None, None, source, extra=extra)
    return NamedSite(name, p, q[0], float(d[0]), _f(axis[0]), source, extra=extra)


def _f(x) -> float | None:
    return None if x is None or not np.isfinite(x) else float(x)


def eeg_targets(subject, system: str = "10-10", positions: EegPositions | None = None) -> list[NamedSite]:
    """Every position of the 10-20 or 10-10 system on this subject, with its cortex below."""
    e = positions or subject_eeg(subject)
    pos = e.subset(system)
    names = list(pos)
    p = np.array([pos[k] for k in names])
    q, d, axis = scalp_to_cortex(subject, p)
    out = []
    for i, k in enumerate(names):
        if q is None:
            out.append(NamedSite(k, p[i], None, None, None, f"eeg {system}"))
        else:
            out.append(NamedSite(k, p[i], q[i], float(d[i]), _f(axis[i]), f"eeg {system}"))
    return out


def subject_eeg(subject) -> EegPositions:
    cached = subject.derived.get("eeg")
    if cached is None:
        try:
            cached = eeg_positions(subject.skin, subject.landmarks)
        except EegError as e:
            raise NamedTargetError(f"subject {subject.name!r}: {e}") from None
        subject.derived["eeg"] = cached
    return cached


def eeg_target(subject, name: str) -> NamedSite:
    e = subject_eeg(subject)
    from stimnav.planning.targets.eeg import canonical_name

    try:
        k = canonical_name(name, e.positions)
    except EegError as err:
        raise NamedTargetError(str(err)) from None
    return target_at_scalp(subject, k, e.positions[k], "eeg 10-10")


def mni_target(subject, xyz_mni, name: str = "mni") -> NamedSite:
    """An MNI152 point on this subject: projected to the nearest cortex, with the scalp entry
    whose coil axis passes through it."""
    m = np.asarray(xyz_mni, float).reshape(-1)
    if m.shape != (3,) or not np.all(np.isfinite(m)):
        raise NamedTargetError("an MNI point is three finite numbers X,Y,Z (mm)")
    p = np.asarray(subject.mni_to_image(m[None]), float).reshape(3)
    if not bool(surface_of(subject.skin).contains(p[None])[0]):
        raise NamedTargetError(
            f"MNI ({m[0]:g}, {m[1]:g}, {m[2]:g}) maps to ({p[0]:.1f}, {p[1]:.1f}, {p[2]:.1f}) mm on subject "
            f"{subject.name!r}, outside the head: give MNI152 mm of a point in the brain"
        )
    cortex = _cortex(subject)
    if cortex is None:
        target = p  # no cortex: the point itself is the target
    else:
        q, _, _ = cortex.nearest.on_surface(p[None])
        target = np.asarray(q[0], float)
    return _target_below(subject, name, target, "mni", image_mm=p, mni_given_mm=m.tolist())


def _target_below(subject, name: str, target: np.ndarray, source: str, **extra) -> NamedSite:
    """A target inside the head, with the coil's scalp entry above it."""
    skin = surface_of(subject.skin)
    s, n, conv = solve_contact(skin, target[None], DEFAULT_COIL_RADIUS_MM)
    if not np.all(np.isfinite(s[0])):
        s = _on_skin(subject, target[None])  # no axis through the target: the nearest scalp point
        axis = None
    else:
        axis = float(np.linalg.norm(s[0] - target))
    image_mm = extra.pop("image_mm", None)
    _, d_skin, _ = subject.skin.nearest.on_surface(target[None])
    cortex = target if _cortex(subject) is not None else None
    return NamedSite(name, np.asarray(s[0], float), cortex, float(d_skin[0]), axis, source, image_mm, extra)


def m1_hand(subject) -> NamedSite:
    t = mni_target(subject, M1_HAND_MNI, "m1-hand")
    t.source = "preset m1-hand"
    t.extra["reference"] = "Mayka et al. 2006 M1 centroid, MNI (-37, -21, 58)"
    return t


@dataclass
class BeamMeasurements:
    nasion_inion_mm: float
    tragus_tragus_mm: float
    circumference_mm: float
    x_mm: float
    y_mm: float
    x_point_mm: np.ndarray


def beam_measurements(subject, e: EegPositions | None = None) -> BeamMeasurements:
    e = e or subject_eeg(subject)
    ni = e.arcs["Nz-Cz-Iz"].length_mm
    tt = e.arcs["LPA-Cz-RPA"].length_mm
    left, right = e.arcs["Fpz-T7-Oz"], e.arcs["Fpz-T8-Oz"]
    hc = left.length_mm + right.length_mm
    x = BEAM_X_PER_HC * hc
    y = BEAM_Y_PER_MEAN * (ni + tt) / 2
    return BeamMeasurements(ni, tt, hc, x, y, left.at_mm(x))


# Adult heads on a tape (plane sections of a marching-cubes skin run ~1-2 cm longer than a taut
# tape, hence the upper ends): outside these, a landmark is off the anatomy, not the head large.
# The upper end is for landmarks by the 10-20 convention (landmark_conventions: Iz and the
# pre-auricular points sit lower than the most posterior point and fsaverage's ears, which adds
# ~2 cm to both arcs): Colin 27, a large head (circumference 620 mm), measures 397 mm.
ADULT_NI_TT_MM = (320.0, 410.0)
ADULT_HC_MM = (520.0, 640.0)


def landmark_warnings(subject) -> list[str]:
    """Head measurements from the landmarks that no adult head has, each naming what to check
    (e.g. a nasion found on the tip of the nose makes nasion-inion ~6 cm too long)."""
    if not all(k in subject.landmarks for k in ("nasion", "inion", "lpa", "rpa")):
        return []
    m = beam_measurements(subject)
    out = []
    lo, hi = ADULT_NI_TT_MM
    if not lo < m.nasion_inion_mm < hi:
        out.append(f"nasion-inion over the scalp is {m.nasion_inion_mm:.0f} mm (adults {lo:.0f}-{hi:.0f}): "
                   "check the nasion and inion and set them by clicking the skin")
    if not lo < m.tragus_tragus_mm < hi:
        out.append(f"ear to ear over the scalp is {m.tragus_tragus_mm:.0f} mm (adults {lo:.0f}-{hi:.0f}): "
                   "check lpa and rpa and set them by clicking the skin")
    lo, hi = ADULT_HC_MM
    if not lo < m.circumference_mm < hi:
        out.append(f"head circumference is {m.circumference_mm:.0f} mm (adults {lo:.0f}-{hi:.0f}): check the landmarks")
    return out


def beam_f3(subject) -> NamedSite:
    """F3 by the Beam 2009 formula from tape measurements on the skin, beside the 10-10 F3."""
    from stimnav.planning.placement.paths import scalp_geodesic

    e = subject_eeg(subject)
    m = beam_measurements(subject, e)
    line, _ = scalp_geodesic(surface_of(subject.skin), np.array([e.positions["Cz"], m.x_point_mm]))
    cum = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(line, axis=0), axis=1))]
    if m.y_mm > cum[-1]:
        raise NamedTargetError(f"Beam Y ({m.y_mm:.0f} mm) is longer than Cz to the X point ({cum[-1]:.0f} mm): check the landmarks")
    p = np.array([np.interp(m.y_mm, cum, line[:, i]) for i in range(3)])
    p = _on_skin(subject, p[None])[0]
    f3 = e.positions["F3"]
    return target_at_scalp(
        subject, "beam-f3", p, "preset beam-f3",
        measurements={
            "nasion_inion_mm": m.nasion_inion_mm,
            "tragus_tragus_mm": m.tragus_tragus_mm,
            "circumference_mm": m.circumference_mm,
            "x_mm": m.x_mm,
            "y_mm": m.y_mm,
            "x_point_mm": m.x_point_mm.tolist(),
        },
        eeg_f3_mm=f3.tolist(),
        to_eeg_f3_mm=float(np.linalg.norm(p - f3)),
    )


def preset_target(subject, preset: str) -> NamedSite:
    if preset == "beam-f3":
        return beam_f3(subject)
    if preset == "m1-hand":
        return m1_hand(subject)
    raise NamedTargetError(f"unknown preset {preset!r}: use {' or '.join(PRESETS)}")


def anterior_of(subject, target: NamedSite, distance_mm: float, name: str | None = None) -> NamedSite:
    """The target `distance_mm` anterior of another along the scalp (the 5 cm rule)."""
    if not (np.isfinite(distance_mm) and distance_mm > 0):
        raise NamedTargetError(f"the distance along the scalp must be > 0 mm (got {distance_mm})")
    lm = subject.landmarks
    fwd = lm["nasion"] - lm["inion"] if "nasion" in lm and "inion" in lm else np.array([0.0, 1.0, 0.0])
    n = surface_of(subject.skin).patch_normal(target.entry_mm[None], 10.0)[0]
    try:
        arc = walk_along(subject.skin, target.entry_mm, fwd, n, distance_mm)
    except EegError as e:
        raise NamedTargetError(str(e)) from None
    out = target_at_scalp(subject, name or f"{target.name}+{distance_mm / 10:g}cm", arc.points[-1], f"{distance_mm / 10:g} cm anterior of {target.name}")
    out.extra["from"] = target.name
    out.extra["along_scalp_mm"] = arc.length_mm
    return out


def write_targets_csv(targets: list[NamedSite], path) -> "Path":
    """`name,x,y,z,entry_x,entry_y,entry_z` (image mm): the cortex point and its scalp entry,
    the file `stimnav plan --targets` reads."""
    import csv
    from pathlib import Path

    missing = [t.name for t in targets if t.cortex_mm is None]
    if missing:
        raise NamedTargetError(
            f"no cortex point for {missing[0]}: the subject has no cortex surface; add one with "
            "`stimnav subject build --cortex FILE` to write targets a plan can use"
        )
    path = Path(path)
    with atomic_open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["name", "x", "y", "z", "entry_x", "entry_y", "entry_z"])
        for t in targets:
            w.writerow([t.name, *(f"{v:.3f}" for v in t.cortex_mm), *(f"{v:.3f}" for v in t.entry_mm)])
    return path


__all__ = [
    "M1_HAND_MNI",
    "NamedSite",
    "NamedTargetError",
    "PRESETS",
    "anterior_of",
    "beam_f3",
    "beam_measurements",
    "eeg_target",
    "eeg_targets",
    "in_mni",
    "m1_hand",
    "mni_target",
    "parse_mni",
    "preset_target",
    "scalp_to_cortex",
    "subject_eeg",
    "target_at_scalp",
    "write_targets_csv",
]
