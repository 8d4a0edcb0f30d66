"""`stimnav simulate`: the simulated room — run a plan or one of the papers' experiments
(Kim & Lee 2016, Zorn et al. 2012, Najafi 2009).

Experiments: kim2016-fig9, zorn2012-table1, zorn2012-repeatability, zorn2012-compensation,
zorn2012-force, fault-injection, tms-motor (app/tms_motor.py: hotspot search, resting motor
threshold by ML-PEST and 5 of 10, motor map, on a simulated muscle; --record is a folder). Targets for the zorn2012 experiments are coil poses on the
built-in Colin27 scalp (planning's coil placement, tangent to a 25 mm patch) around the
left motor/somatosensory area; kim2016 uses its four design targets on the left
postcentral gyrus. Errors are true errors (the simulator knows where the tool really is).
"""

from __future__ import annotations

# deferred imports: every subcommand module is imported to build the parser (app.cli.build_parser),
# so each command loads its rooms (numpy, trimesh, Pinocchio, viser...) only when it runs.

import argparse

from stimnav.app.cli.arg_types import finite_float, nonneg_int, positive_int
import math
from pathlib import Path

from stimnav.app.cli import CliError, print_json
from stimnav.app.cli.named_target import add_target_options, check_one, given, named_site

EXPERIMENTS = ("kim2016-fig9", "zorn2012-table1", "zorn2012-repeatability", "zorn2012-compensation",
               "zorn2012-force", "fault-injection")
EXPERIMENTS += ("kim2016-manual-vs-robot",)  # robots/experiments/manual_vs_robot.py (manual vs robot, Fig. 9)
EXPERIMENTS += ("tms-motor",)  # app/tms_motor.py: hotspot, motor threshold, motor map (issue 18)
HEAD_MOTIONS = ("none", "drift", "shift", "jump", "oscillation")
# following a moving head (robots/experiments/moving_head.py, issue 25): a plan's targets are
# reached under a still head, then followed for --duration s while the head moves like this
FOLLOW_MOTIONS = ("still", "free", "fast", "sneeze")


def _head_motion(value: str) -> str:
    if value in HEAD_MOTIONS or value in FOLLOW_MOTIONS or (value.startswith("file:") and len(value) > 5):
        return value
    raise argparse.ArgumentTypeError(f"invalid choice {value!r}: choose one of "
                                     f"{', '.join(HEAD_MOTIONS + FOLLOW_MOTIONS)} or file:PATH (a CSV "
                                     "t_s,x_mm,y_mm,z_mm,qw,qx,qy,qz)")


def _on_off(value: str) -> bool:
    if value in ("on", "off"):
        return value == "on"
    raise argparse.ArgumentTypeError(f"invalid choice {value!r}: use on or off")


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("simulate", help="run a plan or a paper's experiment in the simulated room",
                              description=__doc__.splitlines()[0])
    p.add_argument("--robot", help="robot name (kim2016, zorn2012, najafi2009); default: the experiment's "
                   "robot, or for a plan the robot that suits its tool (coil: zorn2012, transducer: kim2016)")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--plan", type=Path, help="plan file (JSON) whose poses to visit, the robot mounted for the "
                     "plan's subject as the app mounts it (planning.placement.mounting.mount_for_plan)")
    src.add_argument("--experiment", choices=EXPERIMENTS)
    p.add_argument("--strategy", choices=("open-loop", "closed-loop", "corrected"),
                   help="for --plan and repeatability (default closed-loop for a plan); experiments compare their own")
    p.add_argument("--head-motion", type=_head_motion, default=None, metavar="MOTION",
                   help="head motion: none, drift, shift, jump, oscillation (compensation: default oscillation, "
                   "the vertical motion of Fig. 18); with --plan also still, free, fast, sneeze or file:PATH "
                   "(a recorded CSV t_s,x_mm,y_mm,z_mm,qw,qx,qy,qz): each target reached, then followed for "
                   "--duration s while the head moves so")
    p.add_argument("--head-peak-mm-s", type=finite_float, default=None,
                   help="peak head speed of the still/free/fast/sneeze moves (default 35, 90, 86, 90 mm/s)")
    p.add_argument("--tracker-hz", type=finite_float, default=None, help="tracker frame rate (default 60 Hz)")
    p.add_argument("--tracker-latency-ms", type=finite_float, default=None, help="tracker latency (default 20 ms)")
    p.add_argument("--tracker-jitter-ms", type=finite_float, default=None, help="sd of the extra delay per frame (default 0)")
    p.add_argument("--tracker-drop", type=finite_float, default=None, help="fraction of frames lost (default 0)")
    p.add_argument("--control-hz", type=finite_float, default=None,
                   help="control rate: 1000 / a whole number of ms (default 50 Hz; following a head: 500 Hz, "
                   "a command also on every head frame)")
    p.add_argument("--predict", type=_on_off, default=None, metavar="on|off",
                   help="following a head: predict its pose over the latency (on, default) or use the newest frame")
    p.add_argument("--seed", type=nonneg_int, default=0, help="seeds the robot's errors, the tracker and the head")
    p.add_argument("--targets", type=positive_int, default=None, help="number of targets (table1: 75, repeatability: 50)")
    p.add_argument("--repetitions", type=positive_int, default=None, help="kim2016-fig9: 25; repeatability: 10 rounds; fault-injection: runs")
    p.add_argument("--duration", type=finite_float, default=None, help="compensation: seconds of head motion (default 45); "
                   "following a head: seconds per target (default 20)")
    p.add_argument("--record", type=Path, help="session record (JSON lines) to write; must not exist "
                   "(tms-motor: a new or empty folder for the record, the samples table and the exports)")
    p.add_argument("--subject", default=None, help="tms-motor: built-in subject name or subject folder (default colin27)")
    add_target_options(p, title="tms-motor: where the hotspot search starts (default the M1 hand knob, --preset m1-hand)")
    p.add_argument("--model", choices=["sphere", "bem"], default=None,
                   help="tms-motor: the head model of the MEP model's field (default sphere; bem: the subject's surfaces)")
    p.add_argument("--hotspot-search", default=None, choices=("bayes", "grid"),
                   help="tms-motor: the hotspot search (default bayes: a Gaussian process within 60 pulses; grid: the "
                        "5 x 5 grid and its refinements)")
    p.add_argument("--interval-s", type=finite_float, default=None, metavar="S",
                   help="tms-motor: seconds between pulses, the session's clock (default 5; the stimulation time of "
                        "each phase is its pulses times this)")
    p.add_argument("--devices", type=Path, default=None, metavar="LAB.toml",
                   help="tms-motor: the lab's device file; the stimulator and EMG it names replace the simulated ones "
                        "(stimnav devices check LAB.toml first)")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p.set_defaults(func=_simulate)


def zorn_targets(n: int, robot=None):
    """n coil poses on the Colin27 scalp around the left central sulcus (image mm), each with
    the scalp's tangent plane under it; for zorn2012 the self-rotation at mid-range J7."""
    import numpy as np

    from stimnav.planning.placement.coil import CoilGeometry, place_coils
    from stimnav.planning.placement.scalp import surface_of
    from stimnav.planning.subject.model import load_subject
    from stimnav.robots.experiments.papers import self_rotation_mid_range, sphere_targets
    from stimnav.robots.sim.hardware import PlaneSkin

    skin = load_subject("colin27").skin
    surface = surface_of(skin)
    dirs, _ = sphere_targets(n, radius_mm=1.0)
    centre = np.array([0.0, -18.0, 18.0])
    cortex = np.array([centre + 65.0 * (T[:3, 3] - centre) / np.linalg.norm(T[:3, 3] - centre) for T in dirs])
    pl = place_coils(surface, cortex, 0.0, CoilGeometry(radius_mm=25.0))
    poses = [np.array(T) for T in pl.image_from_tool]
    if robot is not None and robot.self_rotation_joint is not None:
        poses = self_rotation_mid_range(robot, poses, joint=robot.self_rotation_joint)
    skins = [PlaneSkin(c, nrm) for c, nrm in zip(pl.contact_mm, pl.normal)]
    return poses, skins


def _plan_poses(path: Path, robot):
    """The plan's poses and skin contacts, with `robot` mounted for the plan's subject as the
    app mounts it (planning.placement.mounting.mount_for_plan: the subject named in the plan,
    the inputs its rule needs from the plan); its Mount."""
    import numpy as np

    from stimnav.planning.placement.mounting import mount_for_plan
    from stimnav.planning.plan.schema import load_plan

    plan = load_plan(path)
    poses = [np.array(p.image_from_tool, float) for p in plan.poses]
    contacts = [(np.array(p.contact_mm, float), -np.array(p.image_from_tool, float)[:3, 2]) for p in plan.poses]
    if not poses:
        raise CliError(f"plan {path} has no poses: plan some targets first (stimnav plan)")
    try:
        mount = mount_for_plan(robot, plan)
    except ValueError as e:
        raise CliError(f"plan {path}: {e}") from None
    # the simulated room reads the base in the image frame from head_from_robot (robots.experiments.papers.Scene)
    robot.head_from_robot = mount.image_from_robot
    return poses, contacts, mount


def _print_table(out: dict) -> None:
    exp = out.get("experiment")
    summ = out.get("summary", {})
    if exp == "zorn2012-table1":
        print(f"TABLE I  MEAN POSITIONING ERRORS (simulated, {out['robot']}, seed {out['seed']}, "
              f"point {out['depth_mm']:g} mm below the coil; paper in brackets)")
        print(f"{'Control strategy':48s} {'normal (mm)':>16s} {'tangential (mm)':>18s}")
        names = {"open-loop": "Open loop", "closed-loop": "Closed loop", "corrected": "Open loop with correction",
                 "corrected-after-shift": "Open loop with correction after head movement"}
        for k, v in summ.items():
            p = out["paper"].get(k, {})
            print(f"{names.get(k, k):48s} {v['normal_error_mm']['mean']:8.2f} [{p.get('normal_error_mm', '')}]"
                  f"   {v['tangential_error_mm']['mean']:8.2f} [{p.get('tangential_error_mm', '')}]")
        return
    if exp == "zorn2012-force":
        print(f"force control (reference {out['reference_n']:g} N, hard limit {out['hard_limit_n']:g} N)")
        for ph, (a, b) in out["phases_s"].items():
            print(f"  phase {ph:3s} {a:6.1f} - {b:6.1f} s")
        print(f"  within 0.5 N of the reference {out['settle_within_0p5n_s']} s after contact")
        for ph, s in out["force_n"].items():
            print(f"  phase {ph}: force {s['mean']:.2f} +- {s['sd']:.2f} N (max |error| "
                  f"{out['max_abs_error_n'].get(ph, float('nan')):.2f} N)" if ph in out['max_abs_error_n'] else
                  f"  phase {ph}: force {s['mean']:.2f} +- {s['sd']:.2f} N")
        print(f"  max force {out['max_force_n']:.2f} N; J4 moved back {out['j4_travel_in_IV_mm']:.2f} mm in phase IV")
        return
    if exp == "fault-injection":
        print(f"{out['runs']} runs, {out['commands']} commands to the joints, {out['violations']} limit violations, "
              f"{out['unexplained_stops']} stops without a reason, {out['missed_hazards']} force readings above "
              "the limit with the robot not stopped")
        print("injected:", out["injected"])
        print("stops by reason:", out["stops_by_reason"])
        return
    for k, v in summ.items():
        parts = []
        for key in ("position_error_mm", "orientation_error_deg", "tangential_error_mm", "normal_error_mm",
                    "repeatability_sd_mm"):
            s = v.get(key)
            if s and s.get("mean") is not None:
                parts.append(f"{key} {s['mean']:.3f} +- {s['sd']:.3f} (max {s['max']:.3f})")
        failed = f"; {v['failed']} target(s) not reached" if v.get("failed") else ""
        print(f"{k}: " + "; ".join(parts) + failed)
        stops = [e for e in v.get("events", []) if e["kind"] == "stop"]
        for e in stops[:5]:
            print(f"  stop at {e['t']:.3f} s: {e['reason']}: {e['message']}")
    if "stop" in out:
        print(f"stop: {out['stop']}")
    if "latency_ms" in out:
        L, b, e, h, pu = out["latency_ms"], out["latency_breakdown_ms"], out["tracking_error_mm"], out["head_speed_mm_s"], out["pulses"]
        print(f"following the head ({out['head_motion']}, {out['follow_s']:g} s per target, tracker {out['tracker_hz']:g} Hz / "
              f"{out['tracker_latency_ms']:g} ms, control {out['control_hz']:g} Hz, prediction {out['prediction']}):")
        print(f"  latency frame -> command: mean {L['mean']:.2f} ms, p95 {L['p95']:.2f}, max {L['max']:.2f} "
              f"(tracker {b['tracker']['mean']:.2f} + wait {b['wait']['mean']:.2f} + compute {b['compute']['mean']:.3f} ms)")
        print(f"  head speed at the target: peak {h['peak']:.1f} mm/s, p95 {h['p95']:.1f} mm/s")
        f = lambda v: "-" if v is None else f"{v:.3f}"  # noqa: E731
        print(f"  tracking error: RMS {f(e['rms'])} mm, max {f(e['max'])} mm, max while moving {f(e['max_while_moving'])} mm; "
              f"limited by {out['limited_by']}")
        print(f"  pulses: {pu['fired']} of {pu['requested']} fired (held: {pu['held'] or 'none'}); "
              f"max true error of a fired pulse {f(pu['fired_true_error_max_mm'])} mm")
        for st in out["stops"][:3]:
            print(f"  stop at {st['t']:.3f} s into the following: {st['reason']}: {st['message']}")


def _tms_motor(args: argparse.Namespace, robot) -> int:
    from stimnav.app import tms_motor
    from stimnav.planning.subject.model import SubjectError, load_subject

    from stimnav.robots.models.registry import robot_for_tool

    if robot.tool != "coil":
        raise CliError(f"experiment tms-motor holds a coil: use --robot {robot_for_tool('coil')} (got {robot.name}, which carries a {robot.tool})")
    try:
        subject = load_subject(args.subject or "colin27")
    except (SubjectError, FileNotFoundError, ValueError) as e:
        raise CliError(f"--subject {args.subject}: {e}") from None
    if not subject.has_mesh("cortex"):
        raise CliError(f"subject {subject.name} has no cortex mesh: tms-motor needs one (stimnav subject build)")
    if args.record is not None and args.record.exists() and (not args.record.is_dir() or any(args.record.iterdir())):
        raise CliError(f"--record {args.record} exists and is not an empty folder: give a new folder")
    start = named_site(args, subject)
    devices = None
    if args.devices is not None:
        from stimnav.robots.devices import device_file

        devices = device_file.load(args.devices)
    try:
        out = tms_motor.run(robot=robot, seed=args.seed, record_dir=args.record, devices=devices,
                            site=tms_motor.MotorSite(subject, start=start, model=args.model or "sphere"),
                            hotspot_search=args.hotspot_search or tms_motor.HOTSPOT_SEARCHES[0],
                            inter_pulse_s=tms_motor.INTER_PULSE_S if args.interval_s is None else args.interval_s)
    except tms_motor.PulseRefused as e:  # a device fault or a stop: the record says where it ended
        raise CliError(f"the session stopped: {e}") from None
    out["field_model"] = args.model or "sphere"  # the head model of the MEP model's field
    if args.json:
        print_json(out)
    else:
        h, r, m = out["hotspot"], out["rmt"], out["map"]
        print(f"hotspot ({h['method']}): error {h['error_mm']:.1f} mm after {h['pulses']} pulses, "
              f"{h['session_s'] / 60:.1f} min at {out['inter_pulse_s']:g} s a pulse (coil angle {h['angle_deg']:+.0f} deg), "
              f"search from {h['search_start']['name']}")
        print(f"RMT: ML-PEST {r['pest']['estimate_pct']:.1f} % MSO ({r['pest']['pulses']} pulses), "
              f"5-of-10 {r['relative_frequency']['estimate_pct']:.0f} % ({r['relative_frequency']['pulses']} pulses), "
              f"model {r['true_pct']:.1f} %")
        print(f"map at {m['intensity_pct']:.0f} %: CoG error {m['cog_error_mm']:.1f} mm, area {m['area_mm2']:.0f} mm2")
        print(f"{out['pulses']} pulses in all: {out['stimulation_s'] / 60:.1f} min of stimulation at "
              f"{out['inter_pulse_s']:g} s a pulse")
        print(f"record: {out['record']}")
    return 0


def _timing(args: argparse.Namespace, robot, follow: bool):
    """The tracker's configuration and the control rate asked for, checked (CliError)."""
    from stimnav.robots.sim.tracker_sim import TrackerConfig

    def number(name: str, ok, want: str):
        v = getattr(args, name)
        if v is not None and not (math.isfinite(v) and ok(v)):
            raise CliError(f"--{name.replace('_', '-')} {v:g} is out of range: give {want}")
        return v

    hz = number("tracker_hz", lambda v: 0 < v <= 1000, "a rate in (0, 1000] Hz (e.g. 60, 250, 335)")
    lat = number("tracker_latency_ms", lambda v: 0 <= v < 1000, "a latency in [0, 1000) ms (e.g. 2-20)")
    jit = number("tracker_jitter_ms", lambda v: 0 <= v < 100, "a jitter in [0, 100) ms")
    drop = number("tracker_drop", lambda v: 0 <= v < 1, "a fraction in [0, 1) (e.g. 0.01)")
    number("head_peak_mm_s", lambda v: 0 < v <= 1000, "a speed in (0, 1000] mm/s (e.g. 50 or 86)")
    chz = number("control_hz", lambda v: 0 < v <= 1000, "a rate in (0, 1000] Hz")
    if chz is None:
        chz = min(500.0, robot.command_rate_hz) if follow else 50.0
    ms = 1000.0 / chz
    if abs(ms - round(ms)) > 1e-9:
        raise CliError(f"--control-hz {chz:g} is not 1000 / a whole number of ms (the servos tick at 1 kHz): "
                       "use e.g. 50, 100, 250 or 500")
    if chz > robot.command_rate_hz:
        raise CliError(f"--control-hz {chz:g}: {robot.name} takes joint commands at up to {robot.command_rate_hz:g} Hz; "
                       "give at most that")
    d = TrackerConfig()
    cfg = None
    if any(v is not None for v in (hz, lat, jit, drop)):
        cfg = TrackerConfig(rate_hz=hz or d.rate_hz, latency_s=d.latency_s if lat is None else lat * 1e-3,
                            jitter_s=(jit or 0.0) * 1e-3, drop_fraction=drop or 0.0)
    return cfg, chz


def _follow(args: argparse.Namespace, robot, poses, strategy: str, tracker_cfg, control_hz: float, record) -> dict:
    """Each plan pose reached under a still head, then followed while the head moves."""
    from stimnav.robots.experiments import papers as X
    from stimnav.robots.experiments.moving_head import FollowConfig, follow_target, summarise_follow
    from stimnav.robots.sim.tracker_sim import TrackerConfig

    if args.head_motion.startswith("file:"):
        from stimnav.robots.sim.head_motion_file import read_head_motion_csv
        read_head_motion_csv(args.head_motion[5:])  # a bad file: one line, before any simulation
    tc = tracker_cfg or TrackerConfig()
    cfg = FollowConfig(head_motion=args.head_motion, peak_mm_s=args.head_peak_mm_s, duration_s=args.duration or 20.0,
                       tracker_hz=tc.rate_hz, tracker_latency_ms=tc.latency_s * 1e3, tracker_jitter_ms=tc.jitter_s * 1e3,
                       tracker_drop=tc.drop_fraction, control_hz=control_hz,
                       predict=True if args.predict is None else args.predict, closed=strategy == "closed-loop")
    runs = [follow_target(robot, T, cfg, seed=args.seed + i, record=record) for i, T in enumerate(poses)]
    rows = [{"target": i, "strategy": strategy, "ok": r.reach_ok, **({"message": r.message} if r.message else {}),
             **r.reached} for i, r in enumerate(runs)]
    events = [{"t": e["t"], "kind": "stop", "reason": e["reason"], "message": e["message"]} for r in runs for e in r.stops]
    return {"experiment": None, "plan": str(args.plan), "robot": robot.name, "seed": args.seed, "contact": False,
            "targets": rows, "summary": {strategy: X.summarise(rows, events)}, **summarise_follow(runs, cfg)}


def _default_robot(args: argparse.Namespace) -> str:
    from stimnav.planning.plan.schema import load_plan
    from stimnav.robots.experiments.papers import EXPERIMENT_ROBOTS
    from stimnav.robots.models.registry import robot_for_tool

    if args.experiment == "tms-motor":
        return "zorn2012"
    if args.experiment is not None:
        return EXPERIMENT_ROBOTS[args.experiment].name
    return robot_for_tool(load_plan(args.plan).tool.type)


def _simulate(args: argparse.Namespace) -> int:
    import numpy as np

    from stimnav.robots.experiments import papers as X
    from stimnav.robots.sim.hardware import PlaneSkin
    from stimnav.robots.io.record import SessionRecord
    from stimnav.robots.models.registry import get_robot

    for name in ("targets", "repetitions"):
        v = getattr(args, name)
        if v is not None and v < 1:
            raise CliError(f"--{name} must be at least 1 (got {v})")
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise CliError(f"--duration must be a positive number of seconds (got {args.duration})")
    exp = args.experiment
    follow = args.head_motion is not None and (args.head_motion in FOLLOW_MOTIONS or args.head_motion.startswith("file:"))
    timing_given = [f"--{k.replace('_', '-')}" for k in ("tracker_hz", "tracker_latency_ms", "tracker_jitter_ms",
                                                         "tracker_drop", "control_hz", "predict", "head_peak_mm_s")
                    if getattr(args, k) is not None]
    if exp is not None and (follow or timing_given):
        what = f"--head-motion {args.head_motion}" if follow else ", ".join(timing_given)
        raise CliError(f"{what} applies to --plan runs (following a head): give --plan instead of --experiment")
    if not follow and (args.predict is not None or args.head_peak_mm_s is not None):
        raise CliError("--predict and --head-peak-mm-s apply to following a head: give --head-motion still, free, "
                       "fast, sneeze or file:PATH")
    if exp != "tms-motor" and (args.hotspot_search is not None or args.interval_s is not None):
        raise CliError("--hotspot-search and --interval-s set the tms-motor session: give --experiment tms-motor")
    if args.interval_s is not None and args.interval_s <= 0:
        raise CliError(f"--interval-s {args.interval_s:g}: give a positive number of seconds (5: one pulse every 5 s)")
    if exp != "tms-motor" and args.devices is not None:
        raise CliError("--devices drives a real stimulator in the tms-motor session: give --experiment tms-motor")
    if exp != "tms-motor" and args.model is not None:
        raise CliError("--model chooses the tms-motor field's head model: give --experiment tms-motor")
    if exp != "tms-motor" and (given(args) or args.anterior_cm is not None):
        raise CliError(f"{' '.join(given(args)) or '--anterior-cm'} sets where the tms-motor hotspot search starts: "
                       "give --experiment tms-motor, or plan the target first (stimnav plan ... --out P; simulate --plan P)")
    check_one(args, required=False)
    # the robot's model (Pinocchio, ~1 s) once the options that need none are checked: a typo is refused at once
    robot = get_robot(args.robot or _default_robot(args))
    tracker_cfg, control_hz = _timing(args, robot, follow)
    if exp == "tms-motor":
        return _tms_motor(args, robot)
    if args.subject is not None:
        raise CliError("--subject is used by --experiment tms-motor only (the other experiments use Colin27)")
    need = X.EXPERIMENT_ROBOTS.get(exp)
    if need is not None and not isinstance(robot, need):
        raise CliError(f"experiment {exp} runs on {need.name}: use --robot {need.name}")
    record = None
    if args.record is not None:
        record = SessionRecord(args.record, meta={"command": "simulate", "robot": robot.name,
                                                  "experiment": exp, "plan": str(args.plan) if args.plan else None,
                                                  "seed": args.seed, "strategy": args.strategy,
                                                  "head_motion": args.head_motion})
    try:
        if args.plan is not None:
            poses, contacts, mount = _plan_poses(args.plan, robot)
            placed = {"mount": {"rule": mount.rule, "image_from_robot": mount.image_from_robot}}
            strategy = args.strategy or ("open-loop" if robot.closed_loop_unavailable else "closed-loop")
            if strategy == "corrected":
                raise CliError("--strategy corrected needs identified corrections: run zorn2012-table1, or use "
                               "open-loop / closed-loop with a plan")
            if robot.closed_loop_unavailable and strategy == "closed-loop":
                raise CliError(f"{robot.name} is {robot.closed_loop_unavailable}; use --strategy open-loop")
            poses = robot.aim_at_plan(poses, contacts)
            robot.prepare_for([np.linalg.inv(robot.head_from_robot) @ T for T in poses])
            if follow:
                out = {**_follow(args, robot, poses, strategy, tracker_cfg, control_hz, record), **placed}
            else:
                skins = [PlaneSkin(c, n) for c, n in contacts] if robot.force_axis is not None else None
                scene = X.Scene(robot, poses, skins, seed=args.seed, head_motion=args.head_motion or "none",
                                record=record, tracker=tracker_cfg, control_period_s=1.0 / control_hz)
                rows, room = X.run_targets(scene, strategy)
                out = {"experiment": None, "plan": str(args.plan), "robot": robot.name, "seed": args.seed,
                       "targets": rows, "summary": {strategy: X.summarise(rows, X.event_dicts(room))}, **placed}
        elif exp == "kim2016-manual-vs-robot":  # robots/experiments/manual_vs_robot.py
            from stimnav.robots.experiments.manual_vs_robot import kim2016_manual_vs_robot
            out = kim2016_manual_vs_robot(robot, repetitions=args.repetitions or 5, seed=args.seed)
        elif exp == "kim2016-fig9":
            out = X.kim2016_fig9(robot, repetitions=args.repetitions or 25, seed=args.seed, record=record,
                                 head_motion=args.head_motion or "none")
        elif exp == "zorn2012-table1":
            poses, skins = zorn_targets(args.targets or 75, robot)
            out = X.zorn2012_table1(robot, poses, skins, seed=args.seed, record=record)
        elif exp == "zorn2012-repeatability":
            poses, _ = zorn_targets(args.targets or 50, robot)
            out = X.zorn2012_repeatability(robot, poses, rounds=args.repetitions or 10, seed=args.seed,
                                           strategy=args.strategy or "open-loop", record=record)
        elif exp == "zorn2012-compensation":
            poses, _ = zorn_targets(1, robot)
            out = X.zorn2012_compensation(robot, poses[0], head_motion=args.head_motion or "oscillation",
                                          duration_s=args.duration or 45.0, seed=args.seed, record=record)
        elif exp == "zorn2012-force":
            poses, skins = zorn_targets(1, robot)
            out = X.zorn2012_force(robot, poses[0], skins[0], seed=args.seed, record=record)
        else:  # fault-injection
            poses, skins = zorn_targets(1, robot)
            out = X.fault_injection(robot, poses[0], skins[0], runs=args.repetitions or 20, seed=args.seed)
    except BaseException as e:
        if record is not None:
            record.stopped(f"{type(e).__name__}: {e}")
        raise
    if record is not None:
        record.close(None)
    if args.json:
        print_json(out)
    else:
        _print_table(out)
    return 0
