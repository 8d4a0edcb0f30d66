"""Speed of the simulated room (plain script, prints figures).

    python benchmarks/bench_simulation.py [--minutes 30]

1. A long session: zorn2012 holding a coil on the scalp for `--minutes` simulated minutes
   (default 30) with the head drifting (seated drift), compensation and the tracker
   correction running, the force loop on J4 in contact: 1 kHz servos, 60 Hz tracker,
   50 Hz control, supervisor on every command. Prints simulated seconds per wall second.
2. Tracker-to-command latency in that closed loop: from a frame's sample time to the first
   command computed after it arrived (simulated time: tracker latency + waiting for the
   control cycle), and the wall-clock cost of one control cycle and of one frame.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from stimnav.robots.control import controllers as C  # noqa: E402
from stimnav.robots.experiments import papers as X  # noqa: E402
from stimnav.robots.sim.head_motion import Delayed, SeatedDrift  # noqa: E402
from stimnav.robots.models.registry import get_robot  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--minutes", type=float, default=30.0)
    a = ap.parse_args()
    robot = get_robot("zorn2012")
    poses, skins = X.sphere_targets(1)
    robot.choose_j3([np.linalg.inv(robot.head_from_robot) @ poses[0]], apply=True)
    scene = X.Scene(robot, poses, skins, seed=0)
    room = scene.room()
    ctx = room.ctx
    fcfg = C.ForceConfig()
    res = room.run(C.open_loop(ctx, poses[0], C.MoveConfig(), approach_axis=3))
    room.skin = skins[0]
    room.contact_enabled = True
    room.run(C.approach(ctx, fcfg, res.q_goal[3], settle_s=2.0))
    room.run(C.closed_loop(ctx, poses[0], C.MoveConfig(), C.task_space(robot, contact=True), skip_open_loop=True))
    room.head.components.append(Delayed(SeatedDrift(3), room.t))  # the drift starts now
    room.invalidate_head()

    lat = []
    errs = []

    def observe(rm) -> None:
        if rm.ctx.frames:
            lat.append(rm.t - rm.ctx.frames[-1].t)
        if rm.cycles % 50 == 0:
            errs.append(X.pose_errors(robot, rm.true_image_from_tool(), poses[0])["tangential_error_mm"])

    duration = a.minutes * 60.0
    t_sim0, cycles0, frames0 = room.t, room.cycles, room.frames_delivered
    room.observers.append(observe)
    t0, c0 = time.perf_counter(), time.process_time()
    room.run(C.track(ctx, poses[0], duration, C.TrackConfig()))
    wall = time.perf_counter() - t0
    cpu = time.process_time() - c0  # the machine is shared: CPU time is the steadier figure
    sim = room.t - t_sim0
    cycles, frames = room.cycles - cycles0, room.frames_delivered - frames0
    stops = [e for e in room.supervisor.events if e.kind == "stop"]
    print(f"session: {sim:.0f} s simulated ({sim / 60:.1f} min) in {wall:.2f} s wall / {cpu:.2f} s CPU: "
          f"{sim / wall:.0f}x real time (wall), {sim / cpu:.0f}x (CPU)")
    print(f"  {cycles} control cycles ({cycles / sim:.0f} Hz), {frames} marker frames, {room.hw.tick} servo ticks "
          f"({room.hw.servos.saturated_ticks} stepped one by one under a binding limit)")
    print(f"  per simulated second: {wall / sim * 1e3:.2f} ms wall, {cpu / sim * 1e3:.2f} ms CPU")
    print(f"  tangential error while compensating the drift: mean {np.mean(errs):.3f} mm, max {np.max(errs):.3f} mm; "
          f"force {room.force_true_n:.2f} N at the end; stops: {[e.reason.value for e in stops]}")
    L = np.array(lat) * 1e3
    print(f"tracker-to-command latency (simulated): mean {L.mean():.1f} ms, p95 {np.percentile(L, 95):.1f} ms, "
          f"max {L.max():.1f} ms (tracker latency {room.tracker.config.latency_s * 1e3:.0f} ms + up to one "
          f"{room.control_period_s * 1e3:.0f} ms control cycle)")
    print(f"wall-clock cost of the loop: {wall / cycles * 1e6:.0f} us per control cycle ({cpu / cycles * 1e6:.0f} us "
          f"CPU; incl. its share of frames and servo ticks)")

    # where a simulated second goes: the pieces, per call, and their calls per simulated second
    from _timing import fmt, per_call

    truth = room._truth()
    q = room.hw.q_measured()
    ms = room.tracker.measure(room.t, truth)
    T = robot.fk(q)
    space = C.task_space(robot, contact=True)
    pieces = [
        ("tracker frame (robots.sim.tracker_sim measure)", lambda: room.tracker.measure(room.t, truth), frames / sim / 2),
        ("supervisor.observe (per marker)", lambda: room.supervisor.observe(ms[0]), frames / sim),
        # a command 20 ms after the last one, as in the loop (at one repeated time every step
        # would be over the speed limit: the slower speed-limited path)
        ("supervisor.command (no limit binding)", lambda: room.supervisor.command(next(clock), q, q), cycles / sim),
        # the loop prepares the true head poses it will need (control ticks, tracker samples)
        # 2 s at a time in one vectorised call: ~220 poses per block
        ("head motion, a block of 220 poses", lambda: room.head.tracker_from_head_many(room.t + np.arange(220) * 0.009),
         (frames / sim / 2 + cycles / sim) / 220),
        ("servos: 20 ticks (compiled loop)", lambda: room.hw.servos.advance(20), cycles / sim),
        ("true FK (Pinocchio)", lambda: room.hw.true.fk(q), frames / sim / 2 + cycles / sim),
        ("head filter (line fit over 0.5 s)", lambda: ctx.head_pose(0.5), cycles / sim),
        ("compensation Gauss-Newton step", lambda: C.joint_step(robot, q, space, T, T), cycles / sim),
    ]
    clock = iter(room.t + 0.02 * np.arange(1, 10_000_000))
    print("per simulated second (calls x cost):")
    total = 0.0
    for name, fn, rate in pieces:
        c = per_call(fn, 0.2, 3)
        total += c * rate
        print(f"  {name:45s} {fmt(c):>10s} x {rate:5.1f}/s = {c * rate * 1e3:6.2f} ms")
    print(f"  sum {total * 1e3:.2f} ms of the {cpu / sim * 1e3:.2f} ms CPU measured; a bare {1 / total:.0f}x bound "
          f"for these pieces")


if __name__ == "__main__":
    main()
