"""`stimnav teleop`: run the tele-operated RCM wrist headless with a scripted hand-controller."""

from __future__ import annotations

from stimnav.app.cli.arg_types import finite_float, nonneg_int

# deferred imports: every subcommand module is imported to build the parser (app.cli.build_parser),
# so each command loads its rooms (numpy, trimesh, Pinocchio, viser...) only when it runs.

import math

from stimnav.app.cli import CliError, print_json

MASTER_SCRIPTS = ("kidney-scan", "step", "sinusoid", "press")


def add_parser(sub) -> None:
    p = sub.add_parser(
        "teleop",
        help="tele-operate the najafi2009 wrist from a scripted hand-controller (Najafi 2009, Ch. 4)",
        description="Runs the bilateral loop (hand-controller -> link -> wrist PD servos at 1 kHz -> scalp "
        "contact -> reflected force) and reports tracking error per DOF, the maximum contact force, and "
        "whether the loop stayed stable. Delays are round trips, split evenly between the directions.",
    )
    p.add_argument("--master", required=True, metavar="SCRIPT", help=f"scripted operator: {', '.join(MASTER_SCRIPTS)}")
    p.add_argument("--delay-ms", type=finite_float, default=0.0, metavar="D", help="round-trip delay in ms (default 0)")
    p.add_argument("--jitter-ms", type=finite_float, default=0.0, metavar="J", help="round-trip jitter in ms (uniform)")
    p.add_argument("--loss", type=finite_float, default=0.0, metavar="P", help="packet-loss probability per datagram, 0 <= P < 1")
    p.add_argument("--force-scale", type=finite_float, default=1.0, metavar="N", help="reflected force scale n (thesis: 1)")
    p.add_argument("--reflection", choices=("model", "direct"), default="model",
                   help="model: model-mediated force reflection (delay-robust, default); direct: the measured force (thesis)")
    p.add_argument("--virtual-surface", action="store_true", help="render Sec. 3.7's 5 N/mm, 0.06 Ns/mm surface at the scalp")
    p.add_argument("--passivity", action="store_true", help="enable the two-port passivity controllers")
    p.add_argument("--link", choices=("sim", "udp"), default="sim",
                   help="sim: simulated clock, faster than real time; udp: two processes over UDP on 127.0.0.1, real time")
    p.add_argument("--speed", type=finite_float, default=1.0, help="play the script this many times faster (default 1)")
    p.add_argument("--seed", type=nonneg_int, default=0, help="seed of the link's loss/jitter and the sensor noise")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p.set_defaults(func=cmd_teleop)


def cmd_teleop(args) -> int:
    if args.master not in MASTER_SCRIPTS:
        raise CliError(f"unknown --master {args.master!r}: use one of {', '.join(MASTER_SCRIPTS)}")
    for name in ("delay_ms", "jitter_ms", "loss", "force_scale", "speed"):
        if not math.isfinite(getattr(args, name)):
            raise CliError(f"--{name.replace('_', '-')} must be a finite number")
    if not 0 <= args.loss < 1:
        raise CliError(f"--loss {args.loss:g}: give a probability in [0, 1), e.g. 0.05 for 5 %")
    if not 0 < args.speed <= 20:
        raise CliError(f"--speed {args.speed:g}: give a factor in (0, 20]")

    from stimnav.robots.teleop.loop import TeleopConfig, run_simulated

    cfg = TeleopConfig(delay_ms=args.delay_ms, jitter_ms=args.jitter_ms, loss=args.loss, force_scale=args.force_scale,
                       virtual_surface=args.virtual_surface, passivity=args.passivity, seed=args.seed,
                       reflection=args.reflection)
    if args.link == "udp":
        from stimnav.robots.teleop.udp import run_udp

        run = run_udp(args.master, cfg, speed=args.speed)
    else:
        run = run_simulated(args.master, cfg, speed=args.speed)
    m = run.metrics()
    m["link"]["transport"] = args.link
    m["stable_rule"] = ("finite signals, no supervisor stop, and in the second half of the final still hold the "
                        "wrist's palpation, the slide and the displayed force each vary < 0.3 mm / 0.3 N peak to peak")
    if args.json:
        print_json(m)
        return 0
    print(f"teleop {m['script']}: {m['duration_s']:.1f} s, round trip {cfg.delay_ms:g} ms, jitter {cfg.jitter_ms:g} ms, "
          f"loss {cfg.loss * 100:g} %, n = {cfg.force_scale:g}, {cfg.reflection} reflection, link {args.link}")
    print(f"{'DOF':<10} {'RMS':>8} {'max':>8} {'steady':>8}")
    for dof, e in m["tracking_error"].items():
        unit = "deg" if dof != "palpation" else "mm"
        print(f"{dof:<10} {e[f'rms_{unit}']:>8.3f} {e[f'max_{unit}']:>8.3f} {e[f'steady_state_{unit}']:>8.3f}  {unit}")
    print(f"max contact force {m['max_force_n']:.2f} N (limit {m['force_limit_n']:g} N), "
          f"max reflected {m['max_reflected_force_n']:.2f} N")
    st = m["stability"]
    ptp = st["final_hold_peak_to_peak"]
    print(f"stable: {'yes' if m['stable'] else 'NO'} (final hold peak-to-peak: palpation {ptp['palpation_mm']:.2f} mm, "
          f"slide {ptp['slide_mm']:.2f} mm, force {ptp['force_n']:.2f} N; supervisor stop: {st['supervisor_stop'] or 'none'}; "
          f"channel energy excess {st['max_channel_excess_mj']:.2f} mJ)")
    print(f"RCM: probe axis within {m['max_rcm_miss_mm']:.1e} mm of the entry point")
    return 0
