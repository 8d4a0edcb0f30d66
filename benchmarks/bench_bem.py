"""The boundary-element E-field (planning.dose.bem, bem_head): accuracy and cost (plain script).

    python benchmarks/bench_bem.py [--real-head DIR] [--skip-resolution]

1. `spheres` (four concentric shells, 94/88/82/80 mm; cortex read out at 75 mm): BEM vs the
   sphere's closed form for a fig8-70 pose, against mesh resolution (icosphere subdivisions of
   the scalp and of the three inner shells): error relative to the cortex peak, the largest
   relative magnitude error and direction error at every cortical point, and among the points
   above 10 % of the peak; precompute (assemble + invert) and per-pose time on the cortex.
2. Colin 27 (and a built real head with --real-head DIR: `stimnav subject build T1 --out DIR`):
   precompute (cold, then cached) and per-pose time on the full cortex, against the 60 s / 20 ms
   goals and the sphere's cost; sphere vs BEM at the hand knob, DLPFC (Beam F3) and 10-10
   positions: |E|, direction, best handle angle (normal objective), %MSO for 100 V/m.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import trimesh

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks._timing import fmt, per_call  # noqa: E402


def sphere_pose(radius_mm: float = 94.0):
    from stimnav.planning.placement.coil import CoilGeometry, DEFAULT_COIL_RADIUS_MM, place_coils
    from stimnav.planning.placement.scalp import surface_of

    skin = surface_of(trimesh.creation.icosphere(5, radius_mm))
    return place_coils(skin, np.array([[20.0, 10.0, 72.0]]), 30.0, CoilGeometry(radius_mm=DEFAULT_COIL_RADIUS_MM)).image_from_tool[0]


def spheres_errors(E: np.ndarray, ref: np.ndarray) -> dict:
    n_e, n_r = np.linalg.norm(E, axis=1), np.linalg.norm(ref, axis=1)
    pk = n_r.max()
    mag = np.abs(n_e - n_r) / n_r
    ang = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", E, ref) / (n_e * n_r), -1, 1)))
    big = n_r >= 0.1 * pk
    return {"vec_over_peak": float((np.linalg.norm(E - ref, axis=1) / pk).max()), "mag_max": float(mag.max()),
            "ang_max_deg": float(ang.max()), "mag_max_10pc": float(mag[big].max()), "ang_max_10pc_deg": float(ang[big].max())}


def resolution_table(subs=((3, 2), (3, 3), (4, 2), (4, 3))) -> None:
    from stimnav.planning.dose.bem_head import SIGMA_S_M, build_head
    from stimnav.planning.dose.coil_models import get_coil
    from stimnav.planning.dose.sphere import Sphere, efield_at
    from stimnav.planning.subject.spheres import RADII_MM

    coil = get_coil("fig8-70")
    T = sphere_pose()
    cortex = trimesh.creation.icosphere(4, RADII_MM["cortex"]).vertices
    ref = efield_at(cortex, T, coil, 1.0, Sphere(np.zeros(3), RADII_MM["inner_skull"]), exact=True)
    print("| scalp / inner faces | n | |E-E_ref| / peak | max magnitude err | max angle | (points >= 10 % of peak: mag, angle) | precompute | per pose |")
    print("|---|---|---|---|---|---|---|---|")
    for s_sub, i_sub in subs:
        layers = [("scalp", trimesh.creation.icosphere(s_sub, RADII_MM["scalp"]), SIGMA_S_M["scalp"]),
                  ("outer_skull", trimesh.creation.icosphere(i_sub, RADII_MM["outer_skull"]), SIGMA_S_M["skull"]),
                  ("inner_skull", trimesh.creation.icosphere(i_sub, RADII_MM["inner_skull"]), SIGMA_S_M["csf"]),
                  ("brain", trimesh.creation.icosphere(i_sub, RADII_MM["brain"]), SIGMA_S_M["brain"])]
        head = build_head(layers, {k: 10**9 for k in ("scalp", "outer_skull", "inner_skull", "brain")})
        E = head.efield(cortex, T, coil)
        e = spheres_errors(E, ref)
        pp = per_call(lambda: head.efield(cortex, T, coil), min_time_s=0.3, repeats=3)
        print(f"| {20 * 4**s_sub} / {20 * 4**i_sub} | {len(head.elements.areas_mm2)} | {100 * e['vec_over_peak']:.2f} % | "
              f"{100 * e['mag_max']:.2f} % | {e['ang_max_deg']:.2f} deg | {100 * e['mag_max_10pc']:.2f} %, {e['ang_max_10pc_deg']:.2f} deg | "
              f"{head.precompute_s:.1f} s | {fmt(pp)} ({len(cortex)} points) |", flush=True)


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--real-head", default=None)
    ap.add_argument("--skip-resolution", action="store_true")
    ap.add_argument("--only-resolution", action="store_true")
    a = ap.parse_args()
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores (shared machine)")
    if not a.skip_resolution:
        resolution_table()
