"""Per-call cost of the zorn2012 and najafi2009 kinematics.

    python benchmarks/bench_robots_zorn_najafi.py

Targets (issue 5): FK + Jacobian a few us; zorn2012 IK <= 200 us per call.
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from stimnav.robots.models.base import pose_from_point_axis  # noqa: E402
from stimnav.robots.models.najafi2009 import Najafi2009  # noqa: E402
from stimnav.robots.models.zorn2012 import Zorn2012  # noqa: E402


def per_call_us(fn, args, repeat: int = 3) -> float:
    """Best of `repeat` passes over `args`, in microseconds per call."""
    best = math.inf
    for _ in range(repeat):
        t = time.perf_counter()
        for a in args:
            fn(a)
        best = min(best, (time.perf_counter() - t) / len(args))
    return best * 1e6


def cap_poses(rng, n):
    out = []
    while len(out) < n:
        v = rng.normal(size=3)
        v /= np.linalg.norm(v)
        if v[2] < 0:
            continue
        T = pose_from_point_axis(rng.uniform(80, 105) * v, -v)
        a = rng.uniform(-math.pi, math.pi)
        c, s = math.cos(a), math.sin(a)
        T[:3, :3] = T[:3, :3] @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
        out.append(T)
    return out


def main() -> None:
    rng = np.random.default_rng(0)
    z = Zorn2012()
    qs = [rng.uniform(z.lower, z.upper) for _ in range(2000)]
    print(f"zorn2012   FK             {per_call_us(z.fk, qs):7.1f} us/call")
    print(f"zorn2012   FK + Jacobian  {per_call_us(lambda q: (z.fk(q), z.jacobian(q)), qs):7.1f} us/call")
    qf = [np.r_[q[:2], z.j3_fixed, q[3:]] for q in qs]
    poses = [z.fk(q) for q in qf]
    print(f"zorn2012   IK fixed J3    {per_call_us(z.ik, poses):7.1f} us/call  (closed form, all branches)")
    cap = cap_poses(rng, 300)
    ok = np.mean([z.ik(T).ok for T in cap])
    print(f"zorn2012   IK fixed J3    {per_call_us(z.ik, cap):7.1f} us/call  on the treatment cap ({ok:.0%} reachable at J3 = "
          f"{math.degrees(z.j3_fixed):.0f} deg)")
    near = [(z.fk(q), q) for q in qs[:300]]
    print(f"zorn2012   IK null space  {per_call_us(lambda a: z.ik(a[0], near=a[1], redundancy='null_space'), near, 1):7.1f} us/call"
          "  (seeded, J3 refined through the null space)")
    ok = np.mean([z.ik(T, redundancy='null_space').ok for T in cap[:100]])
    print(f"zorn2012   IK null space  {per_call_us(lambda T: z.ik(T, redundancy='null_space'), cap[:100], 1):7.1f} us/call"
          f"  (unseeded: J3 sweep + refinement; {ok:.0%} of the cap)")
    t = time.perf_counter()
    choice = z.choose_j3(cap[:100])
    print(f"zorn2012   choose_j3      {(time.perf_counter() - t) * 1e3:7.1f} ms for 100 poses (J3 = {math.degrees(choice.j3):.0f} deg, "
          f"{choice.fraction:.0%} reachable)")

    n = Najafi2009()
    qs = [rng.uniform(n.lower, n.upper) for _ in range(2000)]
    poses = [n.fk(q) for q in qs]
    print(f"najafi2009 FK             {per_call_us(n.fk, qs):7.1f} us/call")
    print(f"najafi2009 FK + Jacobian  {per_call_us(lambda q: (n.fk(q), n.jacobian(q)), qs):7.1f} us/call")
    print(f"najafi2009 IK             {per_call_us(n.ik, poses):7.1f} us/call  (closed form)")
    print(f"najafi2009 motors<-joints {per_call_us(n.motors_from_joints, qs):7.1f} us/call")
    ms = [n.motors_from_joints(q) for q in qs]
    print(f"najafi2009 joints<-motors {per_call_us(n.joints_from_motors, ms):7.1f} us/call")


if __name__ == "__main__":
    main()
