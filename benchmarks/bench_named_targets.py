"""Named targets, measured: 10-10 on Colin 27 vs a published MNI table (per position), Beam F3
vs 10-10 F3 on the built-in and the real heads, the hand knob on the cortex, per-call times.

Real heads (../shared/reference/real_heads: IXI012 and IXI015 NIfTIs, the Trio MPRAGE DICOM
folder): each is built by `build_subject` as a user would (the ANTs warp of Colin 27, the
landmarks found on the head's own skin by planning.subject.landmarks), once per run. Their head
measurements are checked against the adult range (NI, TT ~ 33-40 cm, HC ~ 53-62 cm); the warp
is checked by an MNI -> subject -> MNI round trip over Colin 27's cortex points.

    python benchmarks/bench_named_targets.py
"""

from __future__ import annotations

import csv
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from stimnav.planning.targets import named as nt  # noqa: E402
from stimnav.planning.targets.eeg import eeg_positions  # noqa: E402
from stimnav.planning.subject.model import load_subject  # noqa: E402

TABLE = ROOT / "tests" / "data" / "eeg1010_ui_mni_simnibs.csv"
REAL = ROOT.parent / "shared" / "reference" / "real_heads" / "ixi"
TRIO = ROOT.parent / "shared" / "reference" / "real_heads" / "trio_mprage_dicom"


def published_table() -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    ref, fid = {}, {}
    with TABLE.open() as f:
        for row in csv.DictReader(line for line in f if not line.startswith("#")):
            (ref if row["kind"] == "position" else fid)[row["name"]] = np.array(
                [float(row[k]) for k in ("x_mm", "y_mm", "z_mm")]
            )
    return ref, fid


def real_heads() -> list[tuple[str, Path]]:
    """The real heads of ../shared/reference/real_heads: the two IXI NIfTIs and the Trio DICOM folder."""
    return [(t1.name.split("_")[0], t1) for t1 in sorted(REAL.glob("*_T1.nii.gz"))] + [("trio", TRIO)]


def build_real_head(src: Path, folder: Path, name: str):
    """The participant pipeline as a user runs it: `build_subject` (skin, own brain, skull, the
    ANTs warp of Colin 27 and the landmarks it finds on this skin: planning.subject.landmarks)."""
    from stimnav.planning.subject.build import build_subject

    return build_subject(src, folder, name=name).subject


# NI and TT on the jurcak2007 landmarks (issue 29: Iz and the ears lower) run 1-4 cm longer than before
PLAUSIBLE_MM = {"nasion_inion_mm": (330, 400), "tragus_tragus_mm": (330, 400), "circumference_mm": (530, 620)}


def implausible(m: dict) -> list[str]:
    """Head measurements outside the adult range (NI, TT ~ 33-40 cm, HC ~ 53-62 cm)."""
    return [f"{k} {m[k]:.0f}" for k, (lo, hi) in PLAUSIBLE_MM.items() if not lo <= m[k] <= hi]


def mni_round_trip(s, points_mni: np.ndarray) -> np.ndarray:
    """MNI -> this subject's image -> MNI through its warp: the error per point (mm)."""
    back = s.image_to_mni(s.mni_to_image(points_mni))
    return np.linalg.norm(back - points_mni, axis=1)


def colin_vs_table() -> None:
    s = load_subject("colin27")
    ref, fid = published_table()
    same = {"nasion": fid["Nz"], "inion": fid["Iz"], "lpa": fid["LPA"], "rpa": fid["RPA"]}
    per = {}
    for label, lm in (("same fiducials", same), ("stimnav landmarks", s.landmarks)):
        p = eeg_positions(s.skin, lm).positions
        per[label] = {k: float(np.linalg.norm(s.image_to_mni(p[k]) - v)) for k, v in ref.items()}
    print("Colin 27 10-10 vs SimNIBS's MNI152 UI table (Jurcak 2007), distance per position (mm):")
    print(f"  {'pos':>5} {'same fiducials':>15} {'stimnav lm':>11}")
    for k in ref:
        print(f"  {k:>5} {per['same fiducials'][k]:15.1f} {per['stimnav landmarks'][k]:11.1f}")
    for label, d in per.items():
        v = np.array(list(d.values()))
        print(f"  {label}: {len(v)} positions, median {np.median(v):.1f}, mean {v.mean():.1f}, "
              f"p90 {np.percentile(v, 90):.1f}, max {v.max():.1f} mm ({max(d, key=d.get)})")


def beam_row(s) -> dict:
    t = time.perf_counter()
    b = nt.beam_f3(s)
    dt = time.perf_counter() - t
    m = b.extra["measurements"]
    bad = implausible(m)
    print(f"  {s.name:>10}: NI {m['nasion_inion_mm']:.0f}, TT {m['tragus_tragus_mm']:.0f}, HC {m['circumference_mm']:.0f} mm"
          f" ({'adult range' if not bad else 'outside the adult range: ' + ', '.join(bad)})"
          f" -> X {m['x_mm']:.0f}, Y {m['y_mm']:.0f} mm; Beam F3 {np.round(b.entry_mm, 1).tolist()}, "
          f"10-10 F3 {np.round(b.extra['eeg_f3_mm'], 1).tolist()}: {b.extra['to_eeg_f3_mm']:.1f} mm apart ({dt:.1f} s)")
    return m


def hand_row(s) -> None:
    m = nt.m1_hand(s)
    print(f"  {s.name:>10}: cortex {np.round(m.cortex_mm, 1).tolist()} ({np.linalg.norm(m.cortex_mm - m.image_mm):.1f} mm from the MNI point), "
          f"scalp {np.round(m.entry_mm, 1).tolist()}, depth {m.depth_mm:.1f} mm nearest / "
          f"{'-' if m.axis_depth_mm is None else f'{m.axis_depth_mm:.1f}'} mm along the coil axis")


def taut_circumference_mm(e) -> float:
    """HC as a taut tape lies: the perimeter of the convex hull of the Fpz-T7-Oz-T8 loop in its
    best-fit plane (the plane section itself follows every dip of the skin mesh)."""
    from scipy.spatial import ConvexHull

    pts = np.vstack([e.arcs["Fpz-T7-Oz"].points, e.arcs["Fpz-T8-Oz"].points])
    c = pts.mean(0)
    _, _, vt = np.linalg.svd(pts - c, full_matrices=False)
    return float(ConvexHull((pts - c) @ vt[:2].T).area)  # in 2-D, "area" is the perimeter


def pitch_deg(s) -> float:
    """The registration's rotation of this head about the left-right axis (image -> MNI): the
    IXI heads lie ~20 deg nose-up; a build that finds much less has its landmarks off."""
    from scipy.linalg import polar

    u, _ = polar(s.mni_from_image[:3, :3])
    return float(np.degrees(np.arctan2(u[2, 1], u[2, 2])))


def landmark_row(s) -> None:
    lm = s.landmarks
    d = lambda a, b: np.linalg.norm(lm[a] - lm[b])
    e = nt.subject_eeg(s)
    print(f"  {s.name:>10}: chords nasion-inion {d('nasion', 'inion'):.0f}, lpa-rpa {d('lpa', 'rpa'):.0f} mm; "
          f"HC as a taut tape {taut_circumference_mm(e):.0f} mm; registration pitch {pitch_deg(s):.1f} deg; "
          f"Cz mismatch {e.cz_mismatch_mm:.2f} mm")


def main() -> None:
    colin_vs_table()
    print("Beam F3 (Beam 2009 formula, tape on the skin) vs the 10-10 F3 (Jurcak UI):")
    for name in ("colin27", "fsaverage"):
        beam_row(load_subject(name))
        landmark_row(load_subject(name))
    built = []
    with tempfile.TemporaryDirectory() as tmp:
        for name, src in real_heads():
            t = time.perf_counter()
            s = build_real_head(src, Path(tmp) / name, name)
            print(f"  ({name}: built by build_subject, landmarks by planning.subject.landmarks, in {time.perf_counter() - t:.0f} s)")
            beam_row(s)
            landmark_row(s)
            built.append(s)
        colin = load_subject("colin27")
        pts = np.asarray(colin.cortex.vertices)[::100]  # Colin 27 is in MNI space: cortex points in MNI mm
        print(f"MNI -> subject -> MNI through the warp ({len(pts)} points of Colin 27's cortex, in MNI mm):")
        for s in built:
            e = mni_round_trip(s, pts)
            print(f"  {s.name:>10}: median {np.median(e):.2f}, p95 {np.percentile(e, 95):.2f}, max {e.max():.2f} mm")
        print("M1 hand knob, MNI (-37, -21, 58) (Mayka 2006), projected to the cortex:")
        for s in [load_subject("colin27"), load_subject("fsaverage"), *built]:
            hand_row(s)
    s = load_subject("colin27")
    skin = s.skin
    t = time.perf_counter()
    for _ in range(3):
        eeg_positions(skin, s.landmarks)
    print(f"eeg_positions on colin27 ({len(skin.faces)} faces): {(time.perf_counter() - t) / 3 * 1e3:.0f} ms per call")
    nt.eeg_targets(s)  # builds the cortex look-ups once
    t = time.perf_counter()
    ts = nt.eeg_targets(s)
    print(f"eeg_targets (77 positions with cortex and both depths): {(time.perf_counter() - t) * 1e3:.0f} ms")
    d = np.array([x.depth_mm for x in ts])
    print(f"  scalp-to-cortex depth over the 10-10 positions: median {np.median(d):.1f} mm, range {d.min():.1f}-{d.max():.1f} mm")


if __name__ == "__main__":
    main()
