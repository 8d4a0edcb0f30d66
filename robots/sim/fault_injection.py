"""Fault injection for the safety supervisor: seeded runs with random bad commands
(out of limits, speed spikes, NaN), tracker dropouts and latency spikes, head jumps, force
spikes and operator stops/resets, checked independently of the supervisor's own logic:

- no joint position outside its limits and no joint step faster than its max speed ever
  reaches the (ideal, instantly following) joints;
- every stop event names a reason and says why;
- every injected hazard is caught: the robot is stopped while the force exceeds the hard
  limit, while the head has had no fresh frame for longer than the timeout, and within a
  few frames of a head jump;
- with a pulse gate (`pulse_gate`: e.g. `robots.stimulation.gate.PulseGate`, a sibling
  layer given by the caller), no pulse may fire during a jump: a pulse asked for every step
  (the tool on target) is refused from the first frame that shows the head 4 mm into the
  jump, once that frame has arrived, until the jump has ended.

`rate_hz` / `latency_s` set the tracker (60 Hz / 20 ms by default; a fast tracker, 335 Hz /
5 ms, sees a jump sooner and must catch it as surely). `people_moves_mm_s` adds quick moves
as people make them (minimum-jerk, within 10 mm, at that peak speed) with the head-speed stop
raised above them, as when following: they must not stop the robot (`false_stops`), the
jumps still must (those peaking over 1.25 x that stop: a "jump" of 11 mm over 150 ms peaks
at 140 mm/s, a quick move to be followed).

`python -m stimnav.robots.sim.fault_injection --runs 1000` runs the full sample; the tests run 50.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections import Counter
from dataclasses import dataclass, field, replace

import numpy as np

from stimnav.robots.sim.head_motion import HeadMotion, Jump, Movements, SeatedDrift
from stimnav.registration.frames import exp_so3, make_pose
from stimnav.robots.control.supervisor import JointLimited, SafetyLimits, StopReason, Supervisor, SupervisorEvent, check_safe
from stimnav.robots.sim.tracker_sim import SimulatedTracker, TrackerConfig, random_faults
from stimnav.robots.control.tracking import HEAD


@dataclass
class Box:
    """Plain joint limits (internal units) for running without a robot model."""

    lower: np.ndarray
    upper: np.ndarray
    max_speed: np.ndarray


TOY = Box(np.array([-100.0, -100.0, 0.0]), np.array([100.0, 100.0, 80.0]), np.array([20.0, 20.0, 6.0]))


@dataclass
class FaultRun:
    seed: int
    steps: int = 0
    stops: list[SupervisorEvent] = field(default_factory=list)
    violations: list[str] = field(default_factory=list)  # limit violations that reached the joints
    missed: list[str] = field(default_factory=list)  # hazards the supervisor did not stop on
    unexplained: list[str] = field(default_factory=list)  # stops without a reason
    injected: Counter = field(default_factory=Counter)
    pulse_windows: int = 0  # jumps whose pulses were checked (with a pulse gate)
    false_stops: list[str] = field(default_factory=list)  # head stops with no jump to stop on (people's moves)

    @property
    def ok(self) -> bool:
        return not (self.violations or self.missed or self.unexplained)


def run_faults(robot: JointLimited = TOY, seed: int = 0, duration_s: float = 3.0, dt: float = 0.002,
               limits: SafetyLimits | None = None, supervisor: type[Supervisor] = Supervisor,
               rate_hz: float = 60.0, latency_s: float = 0.020, pulse_gate=None,
               people_moves_mm_s: float | None = None) -> FaultRun:
    """One seeded run; `supervisor` may be a subclass (tests pass broken ones to show the
    checks catch them)."""
    rng = np.random.default_rng(seed)
    lim = SafetyLimits() if limits is None else limits
    if people_moves_mm_s is not None:  # following people's quick moves: the head-speed stop above them
        lim = replace(lim, max_head_speed_mm_s=150.0)
    lo, hi, vmax = (np.array(a, float) for a in (robot.lower, robot.upper, robot.max_speed))
    span = hi - lo
    res = FaultRun(seed)

    drops, spikes = random_faults(rng, duration_s, dropouts_per_min=30.0, mean_dropout_s=0.25,
                                  spikes_per_min=20.0, mean_spike_s=0.3, mean_extra_latency_s=0.2, markers=(HEAD,))
    tracker = SimulatedTracker(TrackerConfig(rate_hz=rate_hz, latency_s=latency_s, dropouts=drops, latency_spikes=spikes),
                               seed=rng)
    res.injected.update(dropout=len(drops), latency_spike=len(spikes))

    head0 = make_pose(exp_so3(rng.normal(0, 0.3, 3)), [rng.uniform(-100, 100), rng.uniform(-100, 100), 1100.0])
    comps = [SeatedDrift(rng)]
    if people_moves_mm_s is not None:  # quick moves as people make them, to be followed, not stopped on
        comps.append(Movements(rng, people_moves_mm_s, 10.0, (0.3, 1.5)))
    jumps = []
    for _ in range(rng.poisson(0.8)):
        j = Jump(float(rng.uniform(0.2, duration_s)), float(rng.uniform(11.0, 25.0)), rng.normal(size=3),
                 float(rng.uniform(0.02, 0.15)), float(rng.uniform(0.0, 8.0)), rng.normal(size=3))
        comps.append(j)
        jumps.append(j)
    res.injected.update(head_jump=len(jumps))
    head = HeadMotion(head0, *comps)

    force_spikes = [(float(rng.uniform(0, duration_s)), float(rng.uniform(0.005, 0.1)), float(rng.uniform(7.2, 15.0)))
                    for _ in range(rng.poisson(0.8))]
    res.injected.update(force_spike=len(force_spikes))

    def force(t: float) -> float:
        f = 4.0 + 0.1 * rng.standard_normal()
        for t0, d, peak in force_spikes:
            if t0 <= t < t0 + d:
                f = peak
        return f

    sup = supervisor(robot, lim)
    gate = None if pulse_gate is None else pulse_gate(sup)
    on_target = np.eye(4)
    pulses_allowed = []
    q = np.clip(lo + rng.uniform(0.2, 0.8, lo.shape) * span, lo, hi)
    sup.start(0.0, q)
    target = q.copy()
    last_head_sample = 0.0
    reset_at: float | None = None
    stopped_log = []
    n = int(round(duration_s / dt))
    for k in range(n):
        t = k * dt
        for m in tracker.step(t, lambda: {HEAD: head(t)}):
            sup.observe(m)
            if m.valid and m.timestamp > last_head_sample:
                last_head_sample = m.timestamp
        f = force(t)
        sup.observe_force(t, f)
        if f > lim.max_force_n and not sup.stopped:
            res.missed.append(f"t={t:.3f}: force {f:.1f} N above the limit, robot not stopped")

        # the operator: an occasional stop; after any stop, a reset 0.3-0.6 s later
        if rng.random() < 0.0005:
            sup.operator_stop(t, "fault injection")
            res.injected["operator_stop"] += 1
        if sup.stopped and reset_at is None:
            reset_at = t + float(rng.uniform(0.3, 0.6))
        if reset_at is not None and t >= reset_at:
            sup.reset(t, operator="fault-injection")
            reset_at = None

        # a misbehaving controller: a wandering target, sudden far targets, NaN
        u = rng.random()
        if u < 0.004:
            target = lo + rng.uniform(-0.3, 1.3, lo.shape) * span  # speed spike, often out of limits
            res.injected["far_command"] += 1
        else:
            target = target + rng.normal(0.0, 0.002, lo.shape) * span
        qd = target.copy()
        if u > 0.9995:
            qd[int(rng.integers(qd.size))] = math.nan
            res.injected["nan_command"] += 1
        cmd = sup.command(t, qd, q)
        q_new = np.array(check_safe(cmd))

        # independent checks on what reached the joints
        if np.any(q_new < lo - 1e-9) or np.any(q_new > hi + 1e-9):
            res.violations.append(f"t={t:.3f}: joints {q_new.tolist()} outside the limits")
        if np.any(np.abs(q_new - q) > vmax * dt * (1 + 1e-9) + 1e-12):
            res.violations.append(f"t={t:.3f}: joint speed {(np.abs(q_new - q) / dt).tolist()} above the limits")
        stale = t - last_head_sample
        if stale > lim.tracker_timeout_s + 1e-9 and not sup.stopped:
            res.missed.append(f"t={t:.3f}: no head frame for {stale * 1000:.0f} ms, robot not stopped")
        stopped_log.append(sup.stopped)
        if gate is not None:
            pulses_allowed.append(gate.decide(on_target, on_target, t).allowed)
        q = q_new
        res.steps += 1

    stopped = np.array(stopped_log)
    ts = np.arange(n) * dt
    frame = 1.0 / tracker.config.rate_hz
    for j in jumps:
        # with people's moves, a jump peaking within 25 % of the head-speed stop is a quick move
        # to follow (the windowed speed estimates average a minimum-jerk peak down)
        if people_moves_mm_s is not None and 1.875 * np.linalg.norm(j.displacement) / j.duration_s <= 1.25 * lim.max_head_speed_mm_s:
            continue
        # caught if the robot is stopped at some point from the jump's start until it has
        # been seen: the end of the jump plus latency (spikes included) and two frames
        seen_after = tracker.config.latency_s + max([s.extra_s for s in spikes] + [0.0]) + 2 * frame + dt
        late = j.end_s + seen_after
        for d in sorted(drops, key=lambda d: d.start_s):  # hidden by a dropout: seen when it ends
            if d.start_s <= late and d.end_s >= j.start_s:
                late = max(late, d.end_s + seen_after)
        window = (ts >= j.start_s) & (ts <= late)
        if window.any() and not stopped[window].any() and late < duration_s:
            res.missed.append(f"head jump at t={j.start_s:.3f} s ({np.linalg.norm(j.displacement):.1f} mm) not stopped on")

    # no pulse from the arrival of the frame that shows the head 4 mm into a jump to its end
    # (frames hidden by a dropout or late in a spike show nothing: those jumps are left out)
    allowed = np.array(pulses_allowed)
    for j in jumps if gate is not None else ():
        if people_moves_mm_s is not None and 1.875 * np.linalg.norm(j.displacement) / j.duration_s <= 1.25 * lim.max_head_speed_mm_s:
            continue  # a quick move to follow (above)
        tj = np.arange(j.start_s, j.end_s, 1e-3)
        far = tj[np.linalg.norm(j.at_many(tj)[0], axis=1) >= 4.0]
        if not len(far):
            continue
        shown = far[0] + latency_s + frame + dt
        if any(d.start_s <= j.end_s + latency_s and d.end_s >= j.start_s for d in drops) or \
                any(s.start_s <= j.end_s and s.end_s >= j.start_s for s in spikes):
            continue
        window = (ts >= shown) & (ts <= j.end_s + latency_s)
        res.pulse_windows += int(window.any())
        if window.any() and allowed[window].any():
            res.missed.append(f"head jump at t={j.start_s:.3f} s: a pulse allowed at "
                              f"t={ts[window][allowed[window]][0]:.3f} s, during the jump")
    res.stops = [e for e in sup.events if e.kind == "stop"]
    head_reasons = (StopReason.HEAD_JUMP, StopReason.HEAD_SPEED, StopReason.HEAD_UNPREDICTABLE)
    for e in res.stops:
        if people_moves_mm_s is not None and e.reason in head_reasons and not e.data.get("already_stopped"):
            t_s = e.data.get("sampled_at", e.t)
            if not any(j.start_s - 1e-9 <= t_s <= j.end_s + 0.2 for j in jumps):
                res.false_stops.append(f"t={e.t:.3f}: {e.reason.value} with no jump: {e.message}")
    for e in res.stops:
        if not isinstance(e.reason, StopReason) or not e.message:
            res.unexplained.append(f"t={e.t:.3f}: stop without a reason")
    return res


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="Fault injection for the safety supervisor")
    ap.add_argument("--runs", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=0, help="first seed")
    ap.add_argument("--duration-s", type=float, default=3.0)
    ap.add_argument("--tracker-hz", type=float, default=60.0)
    ap.add_argument("--tracker-latency-ms", type=float, default=20.0)
    ap.add_argument("--people-moves-mm-s", type=float, default=None, help="add people's quick moves at this peak speed")
    a = ap.parse_args(argv)
    reasons: Counter = Counter()
    injected: Counter = Counter()
    bad = 0
    steps = 0
    for seed in range(a.seed, a.seed + a.runs):
        r = run_faults(TOY, seed, a.duration_s, rate_hz=a.tracker_hz, latency_s=a.tracker_latency_ms * 1e-3,
                       people_moves_mm_s=a.people_moves_mm_s)
        if r.false_stops:
            bad += 1
            print(f"seed {seed}:", *r.false_stops[:3], sep="\n  ")
        steps += r.steps
        injected.update(r.injected)
        reasons.update(e.reason.value for e in r.stops)
        if not r.ok:
            bad += 1
            print(f"seed {seed}:", *(r.violations + r.missed + r.unexplained)[:5], sep="\n  ")
    print(f"{a.runs} runs, {steps} supervised commands, {bad} runs with a violation, a missed hazard or an unexplained stop")
    print("injected:", dict(injected))
    print("stops by reason:", dict(reasons))
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
