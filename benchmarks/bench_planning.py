"""Planning speed on the built-in head: `python benchmarks/bench_planning.py`.

Targets (issue 4): pick <= 2 ms, 50-point grid <= 50 ms, 1000-target plan <= 1 s.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from stimnav.planning.placement.coil import place_coils  # noqa: E402
from stimnav.planning.targets.grids import make_grid  # noqa: E402
from stimnav.planning.placement.paths import plan_path  # noqa: E402
from stimnav.planning.plan.planner import build_plan  # noqa: E402
from stimnav.planning.placement.scalp import Surface, forget_surface, surface_of  # noqa: E402
from stimnav.planning.subject.model import load_subject  # noqa: E402
from stimnav.planning.targets.target import Target, pick  # noqa: E402
from stimnav.planning.placement.transducer import place_transducer  # noqa: E402


def timeit(fn, repeat: int) -> float:
    """Median seconds per call."""
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts))


def main() -> None:
    import os

    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores (figures scale with it)")
    s = load_subject("colin27")
    skin_mesh, cortex = s.skin, s.cortex
    print(f"skin {len(skin_mesh.faces)} faces, cortex {len(cortex.faces)} faces")

    t0 = time.perf_counter()
    Surface(skin_mesh)
    print(f"surface preparation (once per subject): {1e3 * (time.perf_counter() - t0):.1f} ms")
    skin = surface_of(skin_mesh)

    rng = np.random.default_rng(0)
    dirs = rng.normal(size=(500, 3))
    dirs[:, 2] = np.abs(dirs[:, 2])
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    origins = 300 * dirs
    pick(skin_mesh, origins[0], -dirs[0])
    t0 = time.perf_counter()
    for o, d in zip(origins, dirs):
        pick(skin_mesh, o, -d)
    print(f"pick (ray hit on the skin): {1e3 * (time.perf_counter() - t0) / len(origins):.3f} ms per click")

    cv = np.asarray(cortex.vertices)
    depth, _ = skin.vertex_tree.query(cv)
    pool = cv[(cv[:, 2] > 20) & (depth < 30)]  # cortex under the upper scalp
    t1000 = pool[rng.choice(len(pool), 1000, replace=False)]

    place_coils(skin, t1000[:1])
    per = timeit(lambda: place_coils(skin, t1000[rng.integers(1000)][None], -45.0), 30)
    print(f"coil placement, one target per call: {1e3 * per:.2f} ms")
    per = timeit(lambda: place_transducer(skin, t1000[rng.integers(1000)]), 20)
    print(f"transducer placement (normal incidence), one target per call: {1e3 * per:.2f} ms")

    seed = np.array([-38.0, -20.0, 58.0])
    g = timeit(lambda: make_grid(skin, "M1", seed, 5, 10, 5.0, angle_deg=-45.0), 20)
    print(f"50-point grid (5x10, 5 mm): {1e3 * g:.1f} ms")

    five = np.array([[-40, -20, 60], [-30, -5, 65], [-15, 10, 68], [0, 15, 70], [20, 5, 66.0]])
    pth = timeit(lambda: plan_path(skin, list("abcde"), five, 0.0, spacing_mm=2.0, frequency_hz=5.0,
                                   pulses_per_point=10), 10)
    print(f"path through 5 targets (2 mm samples): {1e3 * pth:.1f} ms")

    targets = [Target(f"t{i}", p, angle_deg=-45.0) for i, p in enumerate(t1000)]
    warm = timeit(lambda: build_plan(s, targets, "coil"), 3)
    print(f"1000-target coil plan (prepared surface, with validation and the plan model): {warm:.3f} s")
    forget_surface(skin_mesh)
    t0 = time.perf_counter()
    build_plan(s, targets, "coil")
    print(f"1000-target coil plan, cold (surface preparation included): {time.perf_counter() - t0:.3f} s")
    v = timeit(lambda: place_coils(surface_of(skin_mesh), t1000, -45.0), 3)
    print(f"1000 coil placements, vectorised, no plan model: {v:.3f} s")


def accuracy() -> None:
    """The figures behind the tests, as distributions (100 convexity targets)."""
    import trimesh

    s = load_subject("colin27")
    skin = surface_of(s.skin)
    cv = np.asarray(s.cortex.vertices)
    cn = np.asarray(s.cortex.vertex_normals)
    radial = (cv - cv.mean(0)) / np.linalg.norm(cv - cv.mean(0), axis=1, keepdims=True)
    d, _ = skin.vertex_tree.query(cv)
    pool = cv[(cv[:, 2] > 20) & (np.einsum("ij,ij->i", cn, radial) > 0.3) & (d < 25)]
    t = pool[np.random.default_rng(0).choice(len(pool), 100, replace=False)]
    pl = place_coils(skin, t, -45.0)
    fc, fa, fn = s.skin.triangles_center, s.skin.area_faces, s.skin.face_normals

    def raw_patch(p, r=35.0):
        d2 = np.sum((fc - p) ** 2, axis=1)
        w = np.where(d2 < r * r, (1 - d2 / r**2) ** 2, 0.0) * fa
        v = (fn * w[:, None]).sum(0)
        return v / np.linalg.norm(v)

    def ang(a, b):
        return np.degrees(np.arccos(np.clip(np.sum(a * b, axis=1), -1, 1)))

    raw = ang(pl.normal, np.array([raw_patch(p) for p in pl.contact_mm]))
    fit = ang(pl.normal, np.array([skin.plane_fit_normal(p, 35.0) for p in pl.contact_mm]))
    _, dist, _ = trimesh.proximity.closest_point(s.skin, pl.image_from_tool[:, :3, 3])
    rows = {
        "coil normal vs patch normal (deg)": pl.residuals["normal_angle_deg"],
        "coil normal vs raw-face patch normal (deg)": raw,
        "coil normal vs plane fit to vertices within 35 mm (deg)": fit,
        "coil normal vs facet-scale vertex normal (deg)": pl.residuals["local_normal_angle_deg"],
        "target to coil axis (mm)": pl.residuals["axis_to_target_mm"],
        "coil centre to scalp, trimesh closest point (mm)": dist,
        "coil face clearance over 35 mm (mm, <0: scalp rises through)": pl.residuals["clearance_mm"],
        "coil centre to target depth (mm)": pl.residuals["depth_mm"],
    }
    print("\naccuracy over 100 convexity targets: median / p95 / max")
    for k, v in rows.items():
        print(f"  {k}: {np.median(v):.4g} / {np.percentile(v, 95):.4g} / {np.max(v):.4g}")
    inc = [place_transducer(skin, x).residuals["incidence_skin_deg"] for x in t[:30]]
    print(f"  transducer scalp incidence, no entry, 30 targets (deg): {np.median(inc):.3g} / "
          f"{np.percentile(inc, 95):.3g} / {np.max(inc):.3g}")


if __name__ == "__main__":
    main()
    accuracy()
