"""`stimnav export`: a plan (or a session's plan) for other navigators and tools: Localite
InstrumentMarkers or TriggerMarkers, Brainsight, NaviNIBS, 3D Slicer markups, CSV."""

from __future__ import annotations

# deferred imports: every subcommand module is imported to build the parser (app.cli.build_parser),
# so each command loads its rooms (numpy, trimesh, Pinocchio, viser...) only when it runs.

import argparse
import json
from pathlib import Path

from stimnav.app.cli import CliError, print_json
from stimnav.planning.files.bounded_read import read_text

FORMATS = ["localite", "localite-triggers", "brainsight", "navinibs", "slicer", "csv"]


def add_parser(sub) -> None:
    p = sub.add_parser("export", help="export a plan: Localite, Brainsight, NaviNIBS, Slicer markups or CSV")
    p.add_argument("plan", help="plan file (JSON) from `stimnav plan --out`, or a session folder / session.json")
    p.add_argument("--format", required=True, choices=FORMATS)
    p.add_argument("--out", required=True, help="file to write (.xml, .txt, .navinibs, .mrk.json, .csv)")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p.set_defaults(func=cmd_export)


def load_plan_or_session(path: str):
    from stimnav.planning.plan.schema import load_plan, plan_from_dict

    p = Path(path)
    if p.is_dir():
        p = p / "session.json"
        if not p.is_file():
            raise CliError(f"{path} is a folder without session.json; give a plan file or a stimnav session folder")
    if p.is_file() and p.suffix == ".json":
        try:
            raw = json.loads(read_text(p))
        except (json.JSONDecodeError, UnicodeDecodeError):
            raw = None
        if isinstance(raw, dict) and raw.get("format") == "stimnav-session":
            if not raw.get("plan"):
                raise CliError(f"{p}: the session has no plan yet; plan tool poses first")
            return plan_from_dict(raw["plan"], f"{p} (plan)")
    return load_plan(p)


def cmd_export(args: argparse.Namespace) -> int:
    from stimnav.planning.plan.formats import export_plan

    plan = load_plan_or_session(args.plan)
    out = export_plan(plan, args.format, args.out)
    if args.json:
        print_json({"out": str(out), "format": args.format, "poses": len(plan.poses)})
    else:
        print(f"wrote {out} ({args.format}, {len(plan.poses)} poses)")
    return 0
