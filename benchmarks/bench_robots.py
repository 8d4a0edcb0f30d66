"""Per-call cost of the robot models: FK + Jacobian, and IK (analytic or numeric).

Run: `python benchmarks/bench_robots.py [--robots kim2016,...] [--n 2000]`. Prints us/call
for every registered robot: `fk`, `jacobian`, `fk+jacobian` (one call where the model offers
`fk_jacobian`, else both), `ik` (the model's own: analytic for kim2016), each the median of
5 repeats over `n` random reachable configurations. IK targets are FK of random joints
inside the limits, seeded near a perturbed copy, so every call has an answer.

Adding a robot needs no change here: it is picked up from the registry. A robot whose IK
wants a different workload can register one in `IK_CASES`.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from stimnav.robots.models.registry import get_robot, list_robots  # noqa: E402


def random_configs(robot, n: int, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        q = rng.uniform(robot.lower, robot.upper)
        try:
            robot.fk(q)
        except ValueError:  # e.g. a closed chain that does not assemble there
            continue
        out.append(q)
    return out


def per_call_us(fn, args_list, repeats: int = 5) -> float:
    """Median over repeats of CPU time per call (process time: on a shared, loaded machine
    wall time mostly measures the other processes)."""
    times = []
    for _ in range(repeats):
        t0 = time.process_time()
        for a in args_list:
            fn(*a)
        times.append((time.process_time() - t0) / len(args_list) * 1e6)
    return statistics.median(times)


def default_ik_case(robot, qs, rng):
    """(callable, list of argument tuples) for the robot's IK."""
    cases = []
    for q in qs:
        T = robot.fk(q)
        near = np.clip(q + rng.normal(0, 0.02, q.size), robot.lower, robot.upper)
        cases.append((T, near))
    return robot.ik, cases


def zorn2012_fixed_j3(robot, qs, rng):
    """zorn2012's default IK holds J3 at `j3_fixed` (the 7th DOF is redundant), so its
    targets come from joints with J3 there; benchmarks/bench_robots_zorn_najafi.py has the
    null-space option and the treatment-cap workload."""
    fixed = [np.r_[q[:2], robot.j3_fixed, q[3:]] for q in qs]
    return default_ik_case(robot, fixed, rng)


# name -> function(robot, qs, rng) returning (callable, args); add special workloads here.
IK_CASES: dict = {"zorn2012": zorn2012_fixed_j3}


def bench(name: str, n: int) -> dict[str, float]:
    robot = get_robot(name)
    qs = random_configs(robot, n)
    args = [(q,) for q in qs]
    out = {"fk": per_call_us(robot.fk, args), "jacobian": per_call_us(robot.jacobian, args)}
    if hasattr(robot, "fk_jacobian"):
        out["fk+jacobian"] = per_call_us(robot.fk_jacobian, args)
    else:
        out["fk+jacobian"] = per_call_us(lambda q: (robot.fk(q), robot.jacobian(q)), args)
    fn, cases = IK_CASES.get(name, default_ik_case)(robot, qs, np.random.default_rng(1))
    ok = sum(fn(*c).ok for c in cases)
    out["ik"] = per_call_us(fn, cases)
    out["ik_ok_fraction"] = ok / len(cases)
    if hasattr(robot, "ik_all"):  # a robot with a bare analytic solution set, without branch selection
        out["ik_all (every branch)"] = per_call_us(robot.ik_all, [(T[:3, 3], T[:3, 2]) for T, _ in cases])
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", default=",".join(list_robots()))
    ap.add_argument("--n", type=int, default=2000)
    a = ap.parse_args()
    for name in a.robots.split(","):
        res = bench(name, a.n)
        print(f"{name}:")
        for k, v in res.items():
            print(f"  {k:22s} {v:8.2f}" + ("" if k.endswith("fraction") else " us/call"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
