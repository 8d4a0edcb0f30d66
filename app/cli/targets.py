"""`stimnav targets`: named targets on a subject (MNI, 10-20/10-10 positions, presets)."""

from __future__ import annotations

# deferred imports: every subcommand module is imported to build the parser (app.cli.build_parser),
# so each command loads its rooms only when it runs.

import argparse

from stimnav.app.cli.arg_types import finite_float
import sys

from stimnav.app.cli import CliError, print_json
from stimnav.app.cli.landmark_option import add_landmark_convention, apply_landmark_convention
from stimnav.app.cli.named_target import sites


def add_parser(sub) -> None:
    p = sub.add_parser("targets", help="named targets: MNI points, 10-20/10-10 positions, Beam F3, the hand knob")
    p.add_argument("--subject", required=True, help="built-in subject name (e.g. colin27) or subject folder")
    g = p.add_argument_group("what (one of)")
    g.add_argument("--eeg", choices=["10-20", "10-10"], help="every position of the system on the subject's skin")
    g.add_argument("--position", action="append", default=[], metavar="NAME",
                   help="one 10-10 position, e.g. F3 (repeatable; T3/T4/T5/T6 accepted)")
    g.add_argument("--mni", action="append", default=[], metavar="X,Y,Z",
                   help="an MNI152 point in mm, written --mni=-38,44,26 (repeatable, or several separated by ';')")
    g.add_argument("--mni-csv", metavar="FILE", help="MNI points from a CSV name,x,y,z (mm)")
    g.add_argument("--preset", choices=["beam-f3", "m1-hand"], help="F3 by Beam et al. 2009, or the M1 hand knob")
    p.add_argument("--anterior-cm", type=finite_float, metavar="N",
                   help="move each target N cm anterior along the scalp (the 5 cm rule)")
    add_landmark_convention(p)
    p.add_argument("--out", help="write name,x,y,z,entry_x,entry_y,entry_z (cortex and scalp, image mm) for `stimnav plan --targets`")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p.set_defaults(func=cmd_targets)


def cmd_targets(args: argparse.Namespace) -> int:
    chosen = [n for n, v in (("--eeg", args.eeg and not args.position), ("--position", args.position),
                             ("--mni", args.mni), ("--mni-csv", args.mni_csv), ("--preset", args.preset)) if v]
    if len(chosen) != 1:
        raise CliError("give one of --eeg 10-20|10-10, --position NAME, --mni X,Y,Z, --mni-csv FILE or --preset beam-f3|m1-hand"
                       + (f" (got {' and '.join(chosen)})" if chosen else ""))
    if args.eeg and args.anterior_cm is not None:
        raise CliError("--anterior-cm moves single targets; use it with --position, --mni or --preset")

    from stimnav.planning.targets import named as nt
    from stimnav.planning.subject.model import load_subject

    subject = apply_landmark_convention(load_subject(args.subject), args)
    if args.eeg:
        targets = nt.eeg_targets(subject, args.eeg)
    else:  # the code every command's --position/--mni/--preset goes through (app/cli/named_target.py)
        points = []
        if args.mni_csv:
            from stimnav.planning.targets.target import read_targets_csv

            points = [(t.name, list(t.point_mm)) for t in read_targets_csv(args.mni_csv)]
        targets = sites(subject, positions=args.position, mni=args.mni, mni_points=points, preset=args.preset,
                        anterior_cm=args.anterior_cm)
    if args.out:
        nt.write_targets_csv(targets, args.out)
    if args.json:
        print_json(_json(subject, args, targets))
        return 0
    _print_table(subject, targets)
    if args.out:
        print(f"wrote {args.out}")
    return 0


def _json(subject, args, targets) -> dict:
    from stimnav.planning.targets.named import in_mni

    out = {"subject": subject.name}
    mni = in_mni(subject, targets)  # every point also in MNI152 mm, through the subject's warp
    if args.eeg:
        e = subject.derived["eeg"]  # computed by the 10-10 targets above
        out.update(
            system=args.eeg,
            positions={t.name: t.entry_mm.tolist() for t in targets},
            cortex={t.name: None if t.cortex_mm is None else t.cortex_mm.tolist() for t in targets},
            depth_mm={t.name: t.depth_mm for t in targets},
            axis_depth_mm={t.name: t.axis_depth_mm for t in targets},
            mni={t.name: m for t, m in zip(targets, mni)},
            landmarks={k: v.tolist() for k, v in e.landmarks.items()},
            cz_iterations=e.cz_iterations,
            cz_mismatch_mm=e.cz_mismatch_mm,
        )
        return out
    if len(targets) == 1:
        out.update(targets[0].to_json(), mni=mni[0])
    else:
        out["targets"] = [{**t.to_json(), "mni": m} for t, m in zip(targets, mni)]
    return out


def _print_table(subject, targets) -> None:
    print(f"{len(targets)} targets on {subject.name} (image mm; depth: scalp to cortex, nearest and along the coil axis)")
    head = ("name", "scalp x, y, z", "cortex x, y, z", "depth_mm", "axis_mm")
    print(f"{head[0]:>10}  {head[1]:>22}  {head[2]:>22}  {head[3]:>8}  {head[4]:>8}")
    fmt3 = lambda p: "-" if p is None else ", ".join(f"{v:.1f}" for v in p)
    fmt1 = lambda v: "-" if v is None else f"{v:.1f}"
    for t in targets:
        print(f"{t.name:>10}  {fmt3(t.entry_mm):>22}  {fmt3(t.cortex_mm):>22}  {fmt1(t.depth_mm):>8}  {fmt1(t.axis_depth_mm):>8}")
        m = t.extra.get("measurements")
        if m:
            print(f"{'':>10}  Beam 2009: NI {m['nasion_inion_mm']:.0f} mm, TT {m['tragus_tragus_mm']:.0f} mm, HC {m['circumference_mm']:.0f} mm"
                  f" -> X {m['x_mm']:.0f} mm, Y {m['y_mm']:.0f} mm; {t.extra['to_eeg_f3_mm']:.1f} mm from the 10-10 F3")
    sys.stdout.flush()
