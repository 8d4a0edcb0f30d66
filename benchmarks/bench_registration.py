"""Per-call cost of landmark registration and surface refinement.

    python benchmarks/bench_registration.py

Arun with 10 landmarks (target: tens of microseconds) and ICP with 200 scalp points on the
built-in colin27 skin (target: <= 50 ms, skin index built once and cached).
"""

from __future__ import annotations

import sys
import time
import warnings
from pathlib import Path

import numpy as np
import trimesh

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks._timing import per_call  # noqa: E402
from stimnav.planning.subject.model import load_subject  # noqa: E402
from stimnav.registration import frames  # noqa: E402
from stimnav.registration.points import fit_points  # noqa: E402
from stimnav.registration.skin_index import SkinIndex, skin_index  # noqa: E402
from stimnav.registration.surface import refine_on_surface  # noqa: E402
from stimnav.registration.svd_fit import rigid_fit  # noqa: E402
from stimnav.registration.tre import predicted_tre  # noqa: E402


def main() -> None:
    rng = np.random.default_rng(0)
    truth = frames.make_pose(frames.axis_angle([1, 2, 3], 0.8), [10, -200, 700])
    img = rng.normal(size=(10, 3)) * 70
    trk = frames.apply(frames.invert(truth), img) + rng.normal(scale=1, size=img.shape)
    names = [f"L{i}" for i in range(10)]
    a, b = dict(zip(names, img)), dict(zip(names, trk))
    target = np.array([-37.0, -21.0, 58.0])

    print("landmark registration, 10 landmarks")
    print(f"  svd_fit.rigid_fit (Arun/Umeyama kernel)   {per_call(lambda: rigid_fit(img, trk)) * 1e6:8.1f} us")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        t_full = per_call(lambda: fit_points(a, b))
    print(f"  points.fit_points (names, checks, FRE)    {t_full * 1e6:8.1f} us")
    t_pro = per_call(lambda: trimesh.registration.procrustes(trk, img, reflection=False, scale=False))
    print(f"  trimesh.registration.procrustes           {t_pro * 1e6:8.1f} us")
    print(f"  tre.predicted_tre, 1 target               {per_call(lambda: predicted_tre(img, target)) * 1e6:8.1f} us")

    skin = load_subject("colin27").skin
    t = time.perf_counter()
    index = SkinIndex(skin)
    t_build = time.perf_counter() - t
    skin_index(skin)  # fill the cache
    print(f"\nskin index, colin27 skin ({len(skin.faces)} faces, {len(index.points)} samples)")
    print(f"  build (once per mesh)                     {t_build * 1e3:8.1f} ms")
    print(f"  cached lookup                             {per_call(lambda: skin_index(skin)) * 1e6:8.1f} us")

    up = skin.vertices[skin.vertices[:, 2] > -25]
    on = up[rng.choice(len(up), 200, replace=False)]
    pts = frames.apply(frames.invert(truth), on) + rng.normal(scale=1 / np.sqrt(3), size=on.shape)
    c = skin.vertices.mean(axis=0)
    rot = frames.axis_angle([0.3, 1, -0.2], np.radians(5))
    start = frames.make_pose(rot, c - rot @ c + [3, -4, 0]) @ truth  # 5 mm / 5 deg off
    res = refine_on_surface(start, pts, skin)
    t_icp = per_call(lambda: refine_on_surface(start, pts, skin), min_time_s=2.0)
    print(f"\nICP, 200 points, start 5 mm / 5 deg off ({res.iterations} iterations)")
    print(f"  surface.refine_on_surface (index cached)  {t_icp * 1e3:8.2f} ms")
    print(f"  per iteration                             {t_icp / res.iterations * 1e3:8.2f} ms")
    print(f"  kd-tree nearest (k=6 blend), 200 points   {per_call(lambda: index.nearest(pts)) * 1e3:8.3f} ms")
    t = time.perf_counter()
    trimesh.proximity.closest_point(skin, frames.apply(truth, pts))
    print(f"  (exact trimesh closest_point, 200 points  {(time.perf_counter() - t) * 1e3:8.1f} ms, for comparison)")
    err = np.degrees(frames.rotation_between(truth, res.refined))
    print(f"  result: {err:.2f} deg from truth, surface RMS {res.rms_before_mm:.2f} -> {res.rms_after_mm:.2f} mm")


if __name__ == "__main__":
    main()
