"""`stimnav plan`: tool poses for targets from a CSV (plus optional grid and path)."""

from __future__ import annotations

# deferred imports: every subcommand module is imported to build the parser (app.cli.build_parser),
# so each command loads its rooms (numpy, trimesh, Pinocchio, viser...) only when it runs.

import argparse

from stimnav.app.cli.arg_types import finite_float, positive_int
import sys

from stimnav.app.cli import CliError, print_json
from stimnav.app.cli.named_target import add_target_options, check_one, named_site


def add_parser(sub) -> None:
    p = sub.add_parser("plan", help="plan coil/transducer poses for targets (grids, paths)")
    p.add_argument("--subject", required=True, help="built-in subject name (e.g. colin27) or subject folder")
    add_target_options(p, title="targets (one of)")
    p.add_argument("--targets", help="CSV: name,x,y,z[,entry_x,entry_y,entry_z][,angle_deg] (image mm); "
                   "or one named target: --position, --mni or --preset")
    p.add_argument("--tool", required=True, choices=["coil", "transducer"])
    p.add_argument("--coil-radius-mm", type=finite_float, default=None, help="scalp patch radius under the coil (default 35)")
    p.add_argument("--gap-mm", type=finite_float, default=0.0, help="coil-to-scalp gap: hair, spacer (default 0)")
    p.add_argument("--focus", choices=["centroid", "near_edge", "far_edge"], default="centroid",
                   help="transducer: which part of the focal zone sits on the target")
    p.add_argument("--focal-distance-mm", type=finite_float, default=None, help="transducer focal distance (default 60)")
    p.add_argument("--skull", action="store_true", help="transducer: also seek normal incidence on the outer skull")
    p.add_argument("--skull-entry", action="store_true",
                   help="transducer: for targets without an entry, the entry keeping both skull incidences lowest (accessibility map)")
    p.add_argument("--skull-map", metavar="CSV",
                   help="transducer: write the skull accessibility map (every skin entry within reach) per target")
    p.add_argument("--grid", metavar="ROWSxCOLS", help="a grid of targets around the first (or --grid-seed) target")
    p.add_argument("--grid-seed", help="target the grid is centred on (default: the first)")
    p.add_argument("--grid-orientation-deg", type=finite_float, default=0.0, help="grid columns vs the handle direction")
    p.add_argument("--grid-on", choices=["depth", "cortex"], default="depth",
                   help="grid node targets at the seed's depth below the scalp, or on the cortex")
    p.add_argument("--spacing-mm", type=finite_float, help="grid spacing, and path spacing between stimulation points")
    p.add_argument("--path", action="store_true", help="a continuous path through the targets, in file order")
    p.add_argument("--frequency-hz", type=finite_float, help="path: stimulation frequency")
    p.add_argument("--pulses", type=positive_int, help="path: pulses per stimulation point")
    p.add_argument("--robot", help="mark each pose reachable or not by this robot (see `stimnav robot list`)")
    p.add_argument("--out", help="write the plan file (JSON) here")
    p.add_argument("--json", action="store_true", help="print the plan as one JSON object on stdout")
    p.set_defaults(func=cmd_plan)


def cmd_plan(args: argparse.Namespace) -> int:
    check_one(args, others=("targets",))
    if (args.skull_entry or args.skull_map) and args.tool != "transducer":
        raise CliError("--skull-entry and --skull-map apply to --tool transducer")
    if args.grid and args.spacing_mm is None:
        raise CliError("--grid needs --spacing-mm S (distance between grid nodes)")
    if args.path:
        missing = [n for n, v in (("--frequency-hz", args.frequency_hz), ("--pulses", args.pulses),
                                  ("--spacing-mm", args.spacing_mm)) if v is None]
        if missing:
            raise CliError(f"--path needs {', '.join(missing)}")
    elif args.frequency_hz is not None or args.pulses is not None:
        raise CliError("--frequency-hz and --pulses apply to --path; add --path")

    from stimnav.planning.placement.coil import DEFAULT_COIL_RADIUS_MM, CoilGeometry
    from stimnav.planning.targets.grids import parse_grid_shape
    from stimnav.planning.plan.schema import save_plan
    from stimnav.planning.plan.planner import GridRequest, PathRequest, build_plan
    from stimnav.planning.subject.model import load_subject
    from stimnav.planning.targets.target import read_targets_csv
    from stimnav.planning.placement.transducer import TransducerGeometry

    subject = load_subject(args.subject)
    site = named_site(args, subject)
    # a named site is its cortex point with the scalp point above it as the entry, as
    # `stimnav targets --out` writes it for --targets
    targets = [site.target(tool=args.tool)] if site is not None else read_targets_csv(args.targets, tool=args.tool)
    coil = CoilGeometry(radius_mm=args.coil_radius_mm or DEFAULT_COIL_RADIUS_MM, gap_mm=args.gap_mm)
    tx = TransducerGeometry() if args.focal_distance_mm is None else TransducerGeometry(focal_distance_mm=args.focal_distance_mm)
    grid = None
    if args.grid:
        rows, cols = parse_grid_shape(args.grid)
        grid = GridRequest(rows, cols, args.spacing_mm, args.grid_orientation_deg, args.grid_seed, args.grid_on)
    path = PathRequest(args.spacing_mm, args.frequency_hz, args.pulses) if args.path else None
    plan = build_plan(subject, targets, args.tool, coil=coil, transducer=tx, focus_mode=args.focus,
                      use_skull=args.skull, skull_entry=args.skull_entry, grid=grid, path=path)
    if args.skull_map:
        from stimnav.planning.plan.planner import skull_maps
        from stimnav.planning.dose.skull_beam import write_accessibility_csv

        write_accessibility_csv(skull_maps(subject, targets, tx, args.focus), args.skull_map)
    if args.robot:
        from stimnav.planning.plan.planner import add_reachability
        from stimnav.robots.models.registry import get_robot

        plan = add_reachability(plan, get_robot(args.robot))
    if args.out:
        save_plan(plan, args.out)
    if args.json:
        print_json(plan.model_dump(mode="json"))
        return 0
    _print_table(plan)
    if args.out:
        print(f"wrote {args.out}")
    return 0


def _print_table(plan) -> None:
    coil = plan.tool.type == "coil"
    head = ("target", "source", "tilt_deg", "axis_mm", "gap_mm", "depth_mm") if coil else (
        "target", "source", "incid_deg", "focus_mm", "skin_tgt_mm", "standoff_mm")
    print(f"plan for {plan.subject.name}, {plan.tool.type}, {len(plan.poses)} poses")
    print("  ".join(f"{h:>12}" for h in head))
    for p in plan.poses:
        r = p.residuals
        vals = (r.normal_angle_deg, r.axis_to_target_mm, r.scalp_gap_mm, r.depth_mm) if coil else (
            r.incidence_skin_deg, r.focus_to_target_mm, r.skin_to_target_mm, r.standoff_mm)
        cells = [f"{p.target:>12}", f"{p.source:>12}"] + [f"{v:12.3f}" if v is not None else f"{'-':>12}" for v in vals]
        if p.reach is not None:
            cells.append(f"{p.reach.robot}: {'reachable' if p.reach.reachable else p.reach.status}")
        print("  ".join(cells) + ("  ! " + "; ".join(p.warnings) if p.warnings else ""))
    if plan.path:
        pa = plan.path
        print(f"path: {pa.length_mm:.1f} mm at {pa.speed_mm_s:.3f} mm/s "
              f"({pa.pulses_per_point} pulses at {pa.frequency_hz:g} Hz per {pa.spacing_mm:g} mm), {pa.duration_s:.1f} s")
    sys.stdout.flush()
