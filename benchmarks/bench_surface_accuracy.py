"""Accuracy of surface refinement on the built-in head, per trial (issue 3).

    python benchmarks/bench_surface_accuracy.py [TRIALS [POINTS]]   (default 100 trials, 40 points)

Seeded trials on the colin27 skin, 40 scalp points (or POINTS), for two point distributions (the even
upper-cap sweep the first tests used, and `digitisation.protocol_points`, the regions
navigators have operators trace) and two readings of "1 mm noise" (3-D RMS 1 mm, i.e.
per-axis SD 0.577 mm; and per-axis SD 1 mm, i.e. 3-D RMS 1.73 mm).  Scenarios:

  A  the issue's: start 5 mm / 5 deg off the truth (about the head centre), scalp points only;
     "landmark-only" is that start.
  B  clinical: nasion/LPA/RPA touched with FLE 2 mm (3-D RMS), Arun fit = landmark-only;
     then scalp points only, and the joint fit (landmarks + points, 1/variance weights).
  C  the joint fit of B started 5 mm / 5 deg off the truth instead of at the landmark fit.

Per trial: rotation error (deg), translation error at the head centre (mm), and the TRE at
the left-M1 target (cortex vertex nearest MNI (-37, -21, 58)).  Printed: max, 95th
percentile and RMS over the trials, and how many trials are within 1 mm and 1 deg.
"""

from __future__ import annotations

import sys
import warnings
from pathlib import Path

import numpy as np
import trimesh

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from stimnav.planning.subject.model import load_subject  # noqa: E402
from stimnav.registration import frames  # noqa: E402
from stimnav.registration.digitisation import protocol_points  # noqa: E402
from stimnav.registration.points import fit_points  # noqa: E402
from stimnav.registration.surface import refine_on_surface  # noqa: E402

M1_MNI = np.array([-37.0, -21.0, 58.0])
LANDMARKS = ("nasion", "lpa", "rpa")
FLE_MM = 2.0


def upper_cap_points(skin, landmarks, n, rng):
    """The first tests' sampler: n points spread evenly >10 mm above the nasion (farthest-point)."""
    pts, _ = trimesh.sample.sample_surface(skin, 20000, seed=int(rng.integers(1 << 31)))
    pts = pts[pts[:, 2] > landmarks["nasion"][2] + 10.0]
    chosen = [int(rng.integers(len(pts)))]
    dist = np.linalg.norm(pts - pts[chosen[0]], axis=1)
    for _ in range(n - 1):
        chosen.append(int(np.argmax(dist)))
        dist = np.minimum(dist, np.linalg.norm(pts - pts[chosen[-1]], axis=1))
    return pts[chosen]


def perturb(truth, centre, rng, mm=5.0, deg=5.0):
    rot = frames.axis_angle(rng.normal(size=3), np.radians(deg))
    shift = rng.normal(size=3)
    shift *= mm / np.linalg.norm(shift)
    return frames.make_pose(rot, centre - rot @ centre + shift) @ truth


def err(truth, est, centre, m1):
    t_inv = frames.invert(truth)
    return (np.degrees(frames.rotation_between(truth, est)),
            float(frames.displacement_at(truth, est, frames.apply(t_inv, centre))),
            float(frames.displacement_at(truth, est, frames.apply(t_inv, m1))))


def run(sampler, per_axis_sd, trials, subject, m1, n_points=40):
    skin, lm = subject.skin, subject.landmarks
    centre = skin.vertices.mean(axis=0)
    img_lm = np.array([lm[k] for k in LANDMARKS])
    noise_3d = per_axis_sd * np.sqrt(3)
    out = {k: [] for k in ("A start", "A surface", "B landmarks", "B surface", "B joint", "C joint")}
    gap = []
    for seed in range(trials):
        rng = np.random.default_rng(1000 + seed)
        truth = frames.make_pose(frames.axis_angle(rng.normal(size=3), rng.uniform(0, np.pi)),
                            rng.normal(scale=500, size=3))
        t_inv = frames.invert(truth)
        pts = frames.apply(t_inv, sampler(skin, lm, n_points, rng))
        pts += rng.normal(scale=per_axis_sd, size=pts.shape)
        trk_lm = frames.apply(t_inv, img_lm) + rng.normal(scale=FLE_MM / np.sqrt(3), size=img_lm.shape)
        start = perturb(truth, centre, rng)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            fit = fit_points((LANDMARKS, img_lm), (LANDMARKS, trk_lm)).a_from_b
            a = refine_on_surface(start, pts, skin).refined
            b_s = refine_on_surface(fit, pts, skin).refined
            kw = dict(landmarks=(img_lm, trk_lm), fle_mm=FLE_MM, point_noise_mm=noise_3d)
            b_j = refine_on_surface(fit, pts, skin, **kw).refined
            c_j = refine_on_surface(start, pts, skin, **kw).refined
        for k, est in zip(out, (start, a, fit, b_s, b_j, c_j)):
            out[k].append(err(truth, est, centre, m1))
        gap.append(np.degrees(frames.rotation_between(b_j, c_j)))
    return {k: np.array(v) for k, v in out.items()}, np.array(gap)


def summary(label, e):
    def stats(v):
        return f"max {v.max():5.2f}  p95 {np.percentile(v, 95):5.2f}  RMS {np.sqrt(np.mean(v**2)):5.2f}"
    ok = np.mean((e[:, 0] < 1.0) & (e[:, 1] < 1.0)) * 100
    print(f"  {label:<12} rot deg: {stats(e[:, 0])} | centre mm: {stats(e[:, 1])} | "
          f"M1 mm: {stats(e[:, 2])} | within 1 mm & 1 deg {ok:5.1f} %")


def main():
    trials = int(sys.argv[1]) if len(sys.argv) > 1 else 100
    n_points = int(sys.argv[2]) if len(sys.argv) > 2 else 40
    subject = load_subject("colin27")
    cortex = subject.cortex.vertices
    m1 = cortex[np.argmin(np.linalg.norm(cortex - M1_MNI, axis=1))]
    print(f"{trials} trials, {n_points} points, colin27; left-M1 target {np.round(m1, 1)} mm")
    for name, sampler in (("upper cap", upper_cap_points), ("protocol", protocol_points)):
        for sd, noise_label in ((1 / np.sqrt(3), "3-D RMS 1 mm (per-axis 0.577)"),
                                (1.0, "per-axis SD 1 mm (3-D RMS 1.73)")):
            res, gap = run(sampler, sd, trials, subject, m1, n_points)
            print(f"\n{name} points, noise {noise_label}")
            for k, e in res.items():
                summary(k, e)
            beat = np.mean(res["B joint"][:, 2] < res["B landmarks"][:, 2]) * 100
            print(f"  joint beats landmark-only at M1 in {beat:.0f} % of trials; "
                  f"joint from 5/5 start vs from landmark fit: max {gap.max():.3f} deg apart")


if __name__ == "__main__":
    main()
