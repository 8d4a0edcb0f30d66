"""Head-shape registration on real heads with hair (issue 19): TRE at brain points.

    python benchmarks/bench_registration_hair.py [TRIALS]    (default 20 seeded trials per cell)

Heads: colin27 and the two IXI heads (benchmarks/_real_heads.py says how their skins,
landmarks and brain points are made).  Each trial: a random image_from_tracker; the
digitisation model (registration.digitisation_model): 60 protocol points, 1 mm pointer
noise (3-D RMS), compression U(0, 1) mm, hair lift hair_mm * U(0.7, 1.3) over the vault
with the hairline drawn in 50-70 mm above the nasion, landmark definition errors nasion 2 mm,
ears 5 mm (3-D RMS); nasion/LPA/RPA Arun fit = "landmarks".  Methods, all from that fit:

  landmarks   the landmark fit alone
  plain ICP   registration.surface.refine_on_surface as before (Tukey, no lift), bound clipped
  open3d      Open3D's point-to-plane ICP (registration_icp, TransformationEstimationPointToPlane,
              max correspondence 10 mm), onto the skin's vertices with their normals
  open3d+T    the same with Open3D's TukeyLoss robust kernel (k = 3 mm)
  stimnav     registration.headshape.register_head_shape, default options

Per cell: TRE RMS and max over all trials x brain points (mm), the worst trial's RMS, and for
stimnav the hair-lift estimate against the simulated mean lift of the points in hair
(|error| mean and max), in how many trials stimnav's RMS was worse than the landmarks', and
in how many the diagnosis named a landmark (a false alarm: no landmark was mis-touched).  Then the
20 mm case: the right-ear landmark touched 20 mm off; how often the diagnosis names it, and
the TRE of the nasion-only alternative (--use-landmarks nasion).

Measured here (20 trials per row, Open3D 0.20 open3d-cpu): at 3 mm of hair, TRE RMS / max
landmarks 4.40-4.77 / 10.1-10.7 mm, plain ICP 2.66-3.75 / 6.2-7.3, Open3D 2.59-3.84 / 5.3-7.6,
Open3D+Tukey 3.23-3.70 / 8.0-9.7, stimnav 0.94-0.96 / 2.07-2.38; at 5 mm stimnav 1.04-1.07 /
2.46-2.99; stimnav worse than the landmarks in 0 of 240 trials over all hair levels (before
the joint fit weighted the points by their measured scatter and the landmarks by their
disagreement with the shape: 1 of 240, colin27 at 5 mm, max 3.24 mm); lift error mean
0.2-0.3 mm with hair (0.5 mm at 0 mm: the compression, lift >= 0), max 0.75 mm; no false
diagnosis in 240 trials.  Ear 20 mm off: named in 60/60, nasion-only alternative
1.10-1.18 mm RMS (max 2.8-3.8 mm).  ~0.2-0.7 s per registration.  On the next 20 seeds
(1020-1039) colin27 at 5 mm had one trial 1.04 x the landmarks' RMS (landmarks 1.58 mm,
lucky; the shape alone 1.97 mm): "never worse" holds on these trials, not as a guarantee.

Again after issue 29 (colin27's landmarks by the jurcak2007 convention; Open3D not installed):
landmarks 4.61-4.83 / 10.1-11.1 mm; at 3 mm plain ICP 2.50-4.32 / 5.3-8.6, stimnav 0.92-0.99 /
1.93-2.14; at 5 mm stimnav 1.05-1.18 / 2.74-3.11; worse than the landmarks 0 of 240; no false
diagnosis; ear 20 mm off named 60/60, nasion-only 1.00-1.03 mm RMS (max 2.4-2.7 mm).
"""

from __future__ import annotations

import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks._real_heads import LANDMARKS, colin27, ixi, trial, tre  # noqa: E402
from stimnav.registration.digitisation_model import DigitisationModel  # noqa: E402
from stimnav.registration.headshape import register_head_shape  # noqa: E402
from stimnav.registration.points import fit_points  # noqa: E402
from stimnav.registration.surface import refine_on_surface  # noqa: E402

IXI = Path(__file__).resolve().parents[2] / "shared" / "reference" / "real_heads" / "ixi"
HAIR_MM = (0.0, 1.5, 3.0, 5.0)


def open3d_icp(start, pts, skin, robust: bool):
    import open3d as o3d

    reg = o3d.pipelines.registration
    src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.array(pts, dtype=float)))
    dst = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.array(skin.vertices, dtype=float)))
    dst.normals = o3d.utility.Vector3dVector(np.array(skin.vertex_normals, dtype=float))
    est = reg.TransformationEstimationPointToPlane(reg.TukeyLoss(k=3.0)) if robust else reg.TransformationEstimationPointToPlane()
    res = reg.registration_icp(src, dst, 10.0, start, est, reg.ICPConvergenceCriteria(max_iteration=60))
    return np.asarray(res.transformation)


def have_open3d() -> bool:
    try:
        import open3d  # noqa: F401
    except ImportError:
        return False
    return True


def heads():
    return [colin27()] + [ixi(str(p)) for p in sorted(IXI.glob("*_T1.nii.gz"))]


def run_cell(head, hair, trials, o3d_ok):
    errs = {k: [] for k in ("landmarks", "plain ICP", "open3d", "open3d+T", "stimnav")}
    lift_err, named, secs = [], 0, []
    for seed in range(trials):
        truth, d, fit, touched = trial(head, DigitisationModel(hair_mm=hair), 1000 + seed)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            plain = refine_on_surface(fit, d.points_tracker, head.skin, on_exceed="clip").refined
            t0 = time.perf_counter()
            r = register_head_shape(fit, d.points_tracker, head.skin, head.landmarks, touched)
            secs.append(time.perf_counter() - t0)
        out = {"landmarks": fit, "plain ICP": plain, "stimnav": r.refinement.refined}
        if o3d_ok:
            out["open3d"] = open3d_icp(fit, d.points_tracker, head.skin, False)
            out["open3d+T"] = open3d_icp(fit, d.points_tracker, head.skin, True)
        for k, m in out.items():
            errs[k].append(tre(truth, m, head.brain))
        if d.on_hair.any():
            lift_err.append(abs(r.lift_mm - d.lift_mm[d.on_hair].mean()))
        named += bool(r.diagnosis)
    return errs, lift_err, named, secs


def twenty_mm(head, trials):
    named, alt, lm_only = 0, [], []
    for seed in range(trials):
        truth, d, _, touched = trial(head, DigitisationModel(hair_mm=3.0), 2000 + seed)
        bad = dict(touched)
        bad["rpa"] = bad["rpa"] + _unit(np.random.default_rng(seed)) * 20.0
        fit = fit_points({k: head.landmarks[k] for k in LANDMARKS}, bad).a_from_b
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            r = register_head_shape(fit, d.points_tracker, head.skin, head.landmarks, bad)
            a = register_head_shape(fit, d.points_tracker, head.skin, head.landmarks, bad, use_landmarks="nasion")
        named += bool(r.diagnosis) and r.diagnosis[0].name == "rpa"
        alt.append(tre(truth, a.refinement.refined, head.brain))
        lm_only.append(tre(truth, fit, head.brain))
    return named, np.array(alt), np.array(lm_only)


def _unit(rng):
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def _rms(a) -> float:
    return float(np.sqrt(np.mean(np.square(a))))


def main(trials: int = 20) -> None:
    o3d_ok = have_open3d()
    if not o3d_ok:
        print("open3d is not installed (pip install 'stimnav[bench]'): its columns are left out")
    methods = ["landmarks", "plain ICP"] + (["open3d", "open3d+T"] if o3d_ok else []) + ["stimnav"]
    print(f"TRE at brain points (mm), {trials} seeded trials per row: RMS / max (worst trial's RMS)")
    print("| head | hair mm | " + " | ".join(methods) + " | stimnav worse than landmarks | lift err mean/max mm | diagnosed | s/registration |")
    print("|---" * (len(methods) + 6) + "|")
    for head in heads():
        for hair in HAIR_MM:
            errs, lift_err, named, secs = run_cell(head, hair, trials, o3d_ok)
            cells = []
            for k in methods:
                e = np.array(errs[k])
                cells.append(f"{_rms(e):.2f} / {e.max():.2f} ({max(_rms(t) for t in e):.2f})")
            lift = f"{np.mean(lift_err):.2f} / {np.max(lift_err):.2f}" if lift_err else "—"
            worse = sum(_rms(s) > _rms(lm) for s, lm in zip(errs["stimnav"], errs["landmarks"]))
            print(f"| {head.name} | {hair:g} | " + " | ".join(cells)
                  + f" | {worse}/{trials} | {lift} | {named}/{trials} | {np.mean(secs):.2f} |")
    print(f"\nright-ear landmark touched 20 mm off, hair 3 mm, {trials} trials per head:")
    print("| head | diagnosis names rpa | landmarks RMS / max | nasion-only alternative RMS / max (worst trial's RMS) |")
    print("|---|---|---|---|")
    for head in heads():
        named, alt, lm = twenty_mm(head, trials)
        print(f"| {head.name} | {named}/{trials} | {_rms(lm):.2f} / {lm.max():.2f} | "
              f"{_rms(alt):.2f} / {alt.max():.2f} ({max(_rms(t) for t in alt):.2f}) |")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 20)
