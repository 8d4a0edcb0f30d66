"""Per-call costs of the aiming view and the manual operator model (plain script).

    python benchmarks/bench_aiming.py

aiming_errors (one live frame), the bullseye image, one MRI reslice along the tool axis
(0.5 mm, 100 x 100 mm, Colin27), one simulated manual trial (60 s limit), and the whole
kim2016-manual-vs-robot experiment.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks._timing import fmt, per_call  # noqa: E402


def main() -> None:
    from stimnav.app.aiming_draw import bullseye, reslice_along_axis
    from stimnav.app.slices import default_window
    from stimnav.planning.placement.aiming import AimingTolerance, aiming_errors
    from stimnav.planning.subject.model import load_subject
    from stimnav.robots.experiments.manual_vs_robot import kim2016_manual_vs_robot
    from stimnav.robots.sim.manual import Operator
    from stimnav.registration.frames import exp_so3, make_pose

    P = make_pose(exp_so3(np.array([2.6, 0.3, 0.2])), np.array([-40.0, -20.0, 60.0]))
    L = P @ make_pose(exp_so3(np.array([0.05, -0.03, 0.1])), np.array([3.0, -2.0, 1.0]))
    tol = AimingTolerance()
    e = aiming_errors(P, L, tolerance=tol)
    print(f"aiming_errors:              {fmt(per_call(lambda: aiming_errors(P, L, tolerance=tol)))} per frame")
    print(f"bullseye image (310x260):   {fmt(per_call(lambda: bullseye(P, L, e, tol, P[:3, 3])))} per frame")
    vol = load_subject("colin27").volume
    win = default_window(vol)
    print(f"reslice along axis (0.5 mm, 201x201): "
          f"{fmt(per_call(lambda: reslice_along_axis(vol, L, win, 0, spacing_mm=0.5, target_mm=P[:3, 3], planned=P)))} per plane")
    op = Operator(seed=0)
    print(f"one manual trial (60 s):    {fmt(per_call(lambda: op.run(P, time_limit_s=60.0)))}")
    t = time.perf_counter()
    out = kim2016_manual_vs_robot(repetitions=5, operators=5)
    print(f"kim2016-manual-vs-robot (5 robot visits/target/strategy, 5 operators): {time.perf_counter() - t:.1f} s")
    for c in out["conditions"]:
        print(f"  {c['label']:20s} {c['position_mm']:6.2f} mm {c['angle_deg']:6.2f} deg   "
              f"(paper {c['paper_position_mm']} mm / {c['paper_angle_deg']} deg, n = {c['n']})")


if __name__ == "__main__":
    main()
