"""Per-call costs of the safety supervisor's per-event calls (plain script, prints figures).

    python benchmarks/bench_supervisor.py

On the zorn2012 robot (7 joints), as a simulated session calls them: `command` 50/s (the
usual case: running, no limit binding; and the speed-limited, clamped and stopped cases),
`observe` of the head marker and of the tool marker 60/s each (head frames 1/60 s apart
with 0.25 mm noise), `observe_force` 50/s, and building a tracking `Measurement` (120/s).
Each figure is the best of several batches of CPU time (the machine is shared: the minimum is the cost).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from stimnav.robots.models.registry import get_robot  # noqa: E402
from stimnav.robots.control.supervisor import Supervisor, check_safe  # noqa: E402
from stimnav.robots.control.tracking import HEAD, TOOL, Measurement  # noqa: E402

N = 3000  # calls per batch
REPEATS = 7


def best_per_call(make_run, repeats: int = REPEATS) -> float:
    """`make_run()` builds fresh state and returns a function running N calls."""
    best = float("inf")
    for _ in range(repeats):
        run = make_run()
        t0 = time.process_time()
        run()
        best = min(best, (time.process_time() - t0) / N)
    return best


def main() -> None:
    robot = get_robot("zorn2012")
    lower, upper = np.asarray(robot.lower, float), np.asarray(robot.upper, float)
    vmax = np.asarray(robot.max_speed, float)
    q0 = 0.5 * (lower + upper)
    dt = 0.02
    k = np.arange(N + 1)[:, None]
    # a slow coordinated motion: every joint at a tenth of its speed limit
    qs = list(q0 + 0.1 * vmax * dt * 10 * np.sin(0.1 * k + np.arange(len(q0))))
    fast = list(q0 + 5 * vmax * dt * np.sin(k + np.arange(len(q0))))  # steps over the limit
    out = [upper + 0.1] * (N + 1)  # held at the upper limits, every command clamped
    ts = [1.0 + i * dt for i in range(N + 1)]
    sink_seen = []

    def room_like_sink(cmd):  # robots.sim.room's: the joints and the context each copy q
        np.array(check_safe(cmd), float)
        np.array(cmd.q)

    def supervisor(sink=None, q_start=qs[0]) -> Supervisor:
        sup = Supervisor(robot, sink=sink)
        sup.start(ts[0], q_start)
        sup.observe(Measurement(ts[-1] + 1.0, HEAD, np.eye(4), True))  # fresh throughout
        return sup

    def command_run(qd_list, sink=None, stop=False, q_start=qs[0]):
        def make():
            sup = supervisor(sink, q_start)
            if stop:
                sup.operator_stop(ts[0])
            cmd = sup.command

            def run():
                for i in range(1, N + 1):
                    q = qd_list[i]
                    cmd(ts[i], q, q)
            return run
        return make

    rng = np.random.default_rng(0)
    head_poses = []
    for i in range(N + 1):
        P = np.eye(4)
        P[:3, 3] = [10.0, 20.0, 300.0] + rng.normal(0, 0.25 / np.sqrt(3), 3)
        head_poses.append(P)
    heads = [Measurement(1.0 + i / 60, HEAD, head_poses[i], True, 1.0 + i / 60 + 0.005) for i in range(N + 1)]
    tools = [Measurement(1.0 + i / 60, TOOL, head_poses[i], True, 1.0 + i / 60 + 0.005) for i in range(N + 1)]

    def observe_run(ms):
        def make():
            sup = Supervisor(robot)
            obs = sup.observe

            def run():
                for m in ms[1:]:
                    obs(m)
            return run
        return make

    def force_make():
        sup = Supervisor(robot)
        f = sup.observe_force

        def run():
            for t in ts[1:]:
                f(t, 3.0)
        return run

    pose = head_poses[0]

    def measurement_make():
        def run():
            for t in ts[1:]:
                Measurement(t, HEAD, pose, True, t)
        return run

    def empty_make():  # the loop itself, subtracted from every figure
        def run():
            for i in range(1, N + 1):
                qs[i]
        return run

    loop = best_per_call(empty_make)
    rows = [
        ("command, usual case (no sink)", command_run(qs)),
        ("command, usual case (list sink)", command_run(qs, sink_seen.append)),
        ("command, usual + room-like sink", command_run(qs, room_like_sink)),
        ("command, speed-limited", command_run(fast)),
        ("command, clamped", command_run(out, q_start=upper)),
        ("command, stopped (hold)", command_run(qs, stop=True)),
        ("observe, head marker", observe_run(heads)),
        ("observe, tool marker", observe_run(tools)),
        ("observe_force", force_make),
        ("Measurement(...)", measurement_make),
    ]
    for name, make in rows:
        t = best_per_call(make) - loop
        sink_seen.clear()
        print(f"{name:34s} {t * 1e6:7.2f} us")


if __name__ == "__main__":
    main()
