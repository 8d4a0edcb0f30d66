"""`stimnav import`: read another navigator's file (Localite, Brainsight, NaviNIBS, Slicer,
stimnav CSV), print its poses in stimnav's convention, optionally write a plan."""

from __future__ import annotations

# deferred imports: every subcommand module is imported to build the parser (app.cli.build_parser),
# so each command loads its rooms only when it runs.

import argparse

from stimnav.app.cli.arg_types import finite_float

from stimnav.app.cli import CliError, print_json


def add_parser(sub) -> None:
    p = sub.add_parser("import", help="import coil poses from Localite, Brainsight, NaviNIBS or Slicer files")
    p.add_argument("file", help="Localite XML, Brainsight .txt, NaviNIBS .navinibs/folder/JSON, Slicer .mrk.json or stimnav CSV")
    p.add_argument("--subject", help="built-in subject name or subject folder: maps NIfTI coordinates, checks poses against the skin")
    p.add_argument("--out", help="write a plan (JSON) whose targets are the imported poses (needs --subject)")
    p.add_argument("--samples", choices=["auto", "yes", "no"], default="auto",
                   help="plan targets from recorded samples too (auto: only when the file has no targets)")
    p.add_argument("--depth-mm", type=finite_float, default=20.0, help="target depth below the skin when the file gives no target point")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p.set_defaults(func=cmd_import)


def cmd_import(args: argparse.Namespace) -> int:
    from stimnav.planning.plan.formats import plan_from_import, read_file, result_json
    from stimnav.planning.plan.schema import save_plan

    if not (0.0 < args.depth_mm <= 100.0):
        raise CliError(f"--depth-mm {args.depth_mm:g}: give the target depth below the skin, 0-100 mm")
    if args.out and not args.subject:
        raise CliError("--out needs --subject S: the imported poses are checked against that subject's skin")
    subject = None
    if args.subject:
        from stimnav.planning.subject.model import load_subject

        subject = load_subject(args.subject)
    result = read_file(args.file, subject)
    out = result_json(result, subject)
    if args.out:
        include = {"auto": None, "yes": True, "no": False}[args.samples]
        plan = plan_from_import(result, subject, source=args.file, include_samples=include, depth_mm=args.depth_mm)
        save_plan(plan, args.out)
        out["plan"] = {"out": args.out, "targets": len(plan.targets),
                       "flagged": sum(1 for p in plan.poses if p.warnings)}
    if args.json:
        print_json(out)
        return 0
    print(f"{args.file}: {result.kind} ({result.coordinate_system}), {len(result.poses)} targets, "
          f"{len(result.samples)} samples ({len(result.tracked_samples())} with a pose)")
    for p in out["poses"][:20]:
        t = p["image_from_tool"]
        line = f"  {p['role']:>6} {p['name']}: at ({t[0][3]:.1f}, {t[1][3]:.1f}, {t[2][3]:.1f}) mm"
        if p.get("warnings"):
            line += "  ! " + "; ".join(p["warnings"])
        print(line)
    if len(out["poses"]) > 20:
        print(f"  ... {len(out['poses']) - 20} more")
    for s in result.skipped:
        print(f"  skipped {s.get('count', 1)} x {s['name']}: {s['reason']}")
    for n in result.notes:
        print(f"  note: {n}")
    if args.out:
        print(f"wrote {args.out} ({out['plan']['targets']} targets, {out['plan']['flagged']} flagged)")
    return 0
