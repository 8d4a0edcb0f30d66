"""Per-call costs of the dose figures (plain script).

    python benchmarks/bench_dose.py

The fig8-70 E-field on the full Colin 27 cortex (20484 vertices) for one coil pose (the
live colour map's work per frame), the same with every point on the full dipole grid, the
36-angle orientation sweep at the hand knob (sphere fitted once), the sphere fit, Deng's
d1/2 / S1/2 (once per coil, cached after), and the skull figures along one beam and over a
PlanTUS-like accessibility map. Targets from the issue: cortex map <= 30 ms, sweep <= 0.5 s.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks._timing import fmt, per_call  # noqa: E402


def main() -> None:
    from stimnav.planning.placement.coil import place_coils
    from stimnav.planning.dose.coil_models import get_coil
    from stimnav.planning.dose.sphere import efield_at, fit_head_sphere
    from stimnav.planning.dose.efield import depth_focality, sweep_orientation
    from stimnav.planning.placement.scalp import surface_of
    from stimnav.planning.dose.skull_beam import accessibility_map, skull_crossings
    from stimnav.planning.subject.model import load_subject
    from stimnav.planning.placement.transducer import TransducerGeometry

    s = load_subject("colin27")
    cortex = np.asarray(s.cortex.vertices)
    target = np.array([-37.0, -21.0, 58.0])
    T = place_coils(surface_of(s.skin), target[None], -45.0).image_from_tool[0]
    iskull = s.mesh("inner_skull").vertices
    sph = fit_head_sphere(iskull, T)
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores (numba single-threaded)")
    for name in ("fig8-70", "round-90"):
        c = get_coil(name)
        k = len(c.dipoles()[0])
        print(f"{name} ({k} dipoles) E on the full cortex ({len(cortex)} points): "
              f"{fmt(per_call(lambda: efield_at(cortex, T, c, 1.0, sph)))} per pose "
              f"(exact grid everywhere: {fmt(per_call(lambda: efield_at(cortex, T, c, 1.0, sph, exact=True)))})")
    c = get_coil("fig8-70")
    print(f"sphere fit under the coil:  {fmt(per_call(lambda: fit_head_sphere(iskull, T)))}")
    print(f"36-angle sweep at the hand knob: {fmt(per_call(lambda: sweep_orientation(T, target, c, sph, 36)))}")
    for name in ("fig8-70", "round-90"):
        t = time.perf_counter()
        df = depth_focality(get_coil(name))
        print(f"{name} d1/2 / S1/2 (Deng sphere, first call): {time.perf_counter() - t:.2f} s -> "
              f"d1/2 {df.d_half_cm:.2f} cm, S1/2 {df.s_half_cm2:.1f} cm2, V1/2 {df.v_half_cm3:.1f} cm3, "
              f"E_max {df.e_max_v_m:.3f} V/m per A/us")
    outer, inner = surface_of(s.mesh("outer_skull")), surface_of(s.mesh("inner_skull"))
    d = -T[None, :3, 2] * -1.0
    print(f"skull along one beam:       {fmt(per_call(lambda: skull_crossings(outer, inner, target, d)))}")
    skin = surface_of(s.skin)
    reach = TransducerGeometry().reach_mm("centroid")
    t = time.perf_counter()
    amap = accessibility_map(skin, outer, inner, target, reach)
    print(f"accessibility map ({len(amap.cost)} candidate entries): {time.perf_counter() - t:.2f} s")


if __name__ == "__main__":
    main()
