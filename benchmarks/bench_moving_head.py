"""Following a moving head (issue 25), measured in the simulated room (plain script):

    python -m benchmarks.bench_moving_head [--follow-s 20] [--minutes 30] [--quick]

1. Latency from a head frame's sample time to the command computed from it, with its parts
   (tracker: latency and jitter to arrival; wait: arrival to the control cycle; compute:
   the wall-clock time of the controller step and the supervisor on this machine), for
   today's loop (60 Hz tracker, 20 ms, 50 Hz periodic control) and the event-driven loop
   at 250 Hz / 8 ms and 335 Hz / 5 ms (500 Hz interface).
2. Tracking error under `fast` head motion at peaks of 50 and 86 mm/s, prediction on and
   off, on zorn2012 (floor), kim2016 (worn) and, to see what binds once a floor robot's
   joint speeds no longer do, zorn2012 with every joint 20x faster, then also with 20 Hz
   servos instead of the room's 4.5 Hz (both hypothetical), there also predicting further
   ahead by the servos' lag ("lead"); which limit bound, and what the pulse gate did (pulses
   asked for at 5 Hz).
3. A 15 mm jump (the `sneeze` scenario) on zorn2012: when the robot stopped, how far the
   head had gone, the pulses.
4. Cost: the real-time factor of a `--minutes` session at 500 Hz control (event-driven, 335 Hz
   tracker, prediction on, compensation and correction running, the head moving `free`).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import time

import numpy as np

from stimnav.robots.control import controllers as C
from stimnav.robots.experiments import papers as X
from stimnav.robots.experiments.moving_head import FollowConfig, follow_limits, follow_target, summarise_follow
from stimnav.robots.models.base import ServoGains
from stimnav.robots.models.registry import get_robot
from stimnav.robots.sim.head_motion import Delayed, HeadMotion, standard_motion
from stimnav.robots.sim.tracker_sim import TrackerConfig


def zorn(speed_x: float = 1.0, servo_hz: float | None = None):
    """zorn2012 on a sphere-phantom target; hypothetically with `speed_x` times its joint
    speeds and critically damped `servo_hz` servos (default: the room's 4.5 Hz)."""
    robot = get_robot("zorn2012")
    if speed_x != 1.0:
        robot.joints = [dataclasses.replace(j, max_speed=j.max_speed * speed_x) for j in robot.joints]
    if servo_hz is not None:
        wn, n = 2.0 * math.pi * servo_hz, robot.dof
        a_max = np.array([200.0 if j.kind == "revolute" else 20000.0 for j in robot.joints])  # rad/s^2, mm/s^2
        gains = ServoGains(np.full(n, wn * wn), np.full(n, 2.0 * wn), a_max, 1.5 * robot.max_speed)
        robot.servo_gains = lambda: gains
    poses, _ = X.sphere_targets(1)
    robot.choose_j3([np.linalg.inv(robot.head_from_robot) @ poses[0]], apply=True)
    return robot, poses[0]


def kim():
    robot = get_robot("kim2016")
    return robot, X.kim_targets(robot)[0]


def latency_table(follow_s: float) -> None:
    print("1. frame-to-command latency (ms), kim2016 following `fast` (86 mm/s)")
    print(f"   {'loop':44s} {'mean':>6s} {'p95':>6s} {'max':>6s} | {'tracker':>7s} {'wait':>6s} {'compute':>8s}")
    for label, hz, lat, chz, ev in (("60 Hz / 20 ms tracker, 50 Hz periodic (today)", 60.0, 20.0, 50.0, False),
                                    ("250 Hz / 8 ms, event-driven, 500 Hz", 250.0, 8.0, 500.0, True),
                                    ("335 Hz / 5 ms, event-driven, 500 Hz", 335.0, 5.0, 500.0, True),
                                    ("335 Hz / 5 ms, 1 ms jitter, 2 % lost, event-driven", 335.0, 5.0, 500.0, True)):
        jit, drop = (1.0, 0.02) if "jitter" in label else (0.0, 0.0)
        cfg = FollowConfig(head_motion="fast", peak_mm_s=86.0, duration_s=follow_s, tracker_hz=hz, tracker_latency_ms=lat,
                           tracker_jitter_ms=jit, tracker_drop=drop, control_hz=chz, event_driven=ev)
        robot, T = kim()
        s = summarise_follow([follow_target(robot, T, cfg)], cfg)
        L, b = s["latency_ms"], s["latency_breakdown_ms"]
        print(f"   {label:44s} {L['mean']:6.2f} {L['p95']:6.2f} {L['max']:6.2f} | {b['tracker']['mean']:7.2f} "
              f"{b['wait']['mean']:6.2f} {b['compute']['mean']:8.3f}")


def error_table(follow_s: float) -> None:
    print(f"\n2. tracking error under `fast`, 335 Hz / 5 ms tracker, event-driven 500 Hz, {follow_s:g} s after the closed loop")
    print("   (tangential error 25 mm below the coil for zorn2012, focus error for kim2016; mm)")
    print(f"   {'robot':34s} {'peak':>5s} {'pred':>4s} {'RMS':>7s} {'max':>7s} {'moving max':>10s}  "
          f"{'limited by':11s} {'pulses fired':>12s} {'fired: true max':>15s}")
    for name, make in (("zorn2012", lambda: zorn()), ("zorn2012, joints 20x", lambda: zorn(20.0)),
                       ("zorn2012, joints 20x, 20 Hz servos", lambda: zorn(20.0, 20.0)), ("kim2016", kim)):
        # "lead": predicted further ahead by the servos' ramp lag (kd / kp) as well
        modes = [("on", True, False), ("off", False, False)] + ([("lead", True, True)] if "20x" in name else [])
        for peak in (50.0, 86.0):
            for label, pred, lead in modes:
                robot, T = make()
                cfg = FollowConfig(head_motion="fast", peak_mm_s=peak, duration_s=follow_s, predict=pred, servo_lead=lead)
                s = summarise_follow([follow_target(robot, T, cfg)], cfg)
                e, p = s["tracking_error_mm"], s["pulses"]
                fm = p["fired_true_position_max_mm"]
                print(f"   {name:34s} {peak:5.0f} {label:>4s} {e['rms']:7.3f} {e['max']:7.3f} "
                      f"{e['max_while_moving']:10.3f}  {s['limited_by']:11s} {p['fired']:5d} / {p['requested']:<4d}"
                      f"  {'-' if fm is None else f'{fm:.2f} mm':>13s}")


def jump_table(seeds: int = 5) -> None:
    print("\n3. a 15 mm jump in 60 ms (`sneeze`, 10 s into a free motion), zorn2012, pulses asked for every 5 ms")
    for hz, lat in ((335.0, 5.0), (60.0, 20.0)):
        fired_max = []
        for seed in range(seeds):
            robot, T = zorn()
            cfg = FollowConfig(head_motion="sneeze", duration_s=11.0, tracker_hz=hz, tracker_latency_ms=lat, pulse_hz=200.0,
                               control_hz=500.0 if hz > 60 else 50.0, event_driven=hz > 60)
            run = follow_target(robot, T, cfg, seed=seed)
            j = run.jump
            fired = [p["true_position_mm"] for p in run.pulses if p["fired"]]
            fired_max += fired
            print(f"   {hz:3.0f} Hz / {lat:2.0f} ms, seed {seed}: stopped ({j.get('stop_reason')}) "
                  f"{j['stop_after_start_s'] * 1e3:.0f} ms after the onset, by the frame sampled "
                  f"{j['sampled_frames_after_start']} frames in ({j['head_moved_at_stop_sample_mm']:.1f} of 15 mm), the hold "
                  f"at the joints {j['stop_after_its_frame_sampled_s'] * 1e3:.1f} ms after that frame's sample; pulses held "
                  f"from {j['first_hold_after_start_s'] * 1e3:.0f} ms; fired after it showed: {j['pulses_fired_after_it_showed']}"
                  f"; before it showed: {j['pulses_fired_before_it_showed']} (true max "
                  f"{j['pulses_fired_before_it_showed_true_max_mm'] or 0:.2f} mm); all fired: {len(fired)} / {len(run.pulses)}"
                  f" (true max {max(fired, default=0.0):.2f} mm)")
        print(f"   {hz:3.0f} Hz / {lat:2.0f} ms over {seeds} seeds: {len(fired_max)} pulses fired, true error max "
              f"{max(fired_max, default=0.0):.2f} mm against the {cfg.tolerance.position_mm:g} mm tolerance")


def session_cost(minutes: float) -> None:
    robot, T = zorn()
    scene = X.Scene(robot, [T], None, seed=0, tracker=TrackerConfig(rate_hz=335.0, latency_s=0.005),
                    limits=follow_limits(), control_period_s=0.002, event_driven=True)
    room = scene.room()
    room.run(C.closed_loop(room.ctx, T, C.MoveConfig()))
    tfh0 = room.true_tracker_from_head()
    motion = standard_motion("free", tfh0, 0, start_s=0.0)
    room.head = HeadMotion(tfh0, *[Delayed(c, room.t) for c in motion.components])
    room.invalidate_head()
    sim0, cyc0, fr0 = room.t, room.cycles, room.frames_delivered
    t0, c0 = time.perf_counter(), time.process_time()
    room.run(C.track(room.ctx, T, minutes * 60.0, C.TrackConfig(head_filter="kalman", correct_below_mm_s=5.0,
                                                                correction_window_s=0.5)))
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    sim = room.t - sim0
    stops = [e.reason.value for e in room.supervisor.events if e.kind == "stop"]
    print(f"\n4. cost: {sim / 60:.1f} simulated min (zorn2012 following `free`, 335 Hz tracker, event-driven 500 Hz) in "
          f"{wall:.1f} s wall / {cpu:.1f} s CPU: {sim / wall:.1f}x real time (wall), {sim / cpu:.1f}x (CPU); "
          f"{(room.cycles - cyc0) / sim:.0f} commands/s, {(room.frames_delivered - fr0) / sim / 2:.0f} frames/s; "
          f"{wall / (room.cycles - cyc0) * 1e6:.0f} us wall per command; stops: {stops or 'none'}")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--follow-s", type=float, default=20.0)
    ap.add_argument("--minutes", type=float, default=30.0)
    ap.add_argument("--quick", action="store_true", help="5 s of following, a 1-minute session")
    ap.add_argument("--sections", default="1234", help="which of the four to run (e.g. 24)")
    a = ap.parse_args()
    follow_s, minutes = (5.0, 1.0) if a.quick else (a.follow_s, a.minutes)
    t = time.perf_counter()
    for k, run in (("1", lambda: latency_table(follow_s)), ("2", lambda: error_table(follow_s)), ("3", jump_table),
                   ("4", lambda: session_cost(minutes))):
        if k in a.sections:
            run()
    print(f"\n(benchmark ran {time.perf_counter() - t:.0f} s)")


if __name__ == "__main__":
    main()
