"""`stimnav robot ...`: the robot models -- list, describe, forward and inverse kinematics.

Generic over `robots.models.registry`: a robot added there works here with no change. Joint values
are in user units (deg for revolute joints, mm for prismatic), in the robot's joint order;
poses are 4x4 `robot_from_tool` in the robot base frame, mm.
"""

from __future__ import annotations

# deferred imports: every subcommand module is imported to build the parser (app.cli.build_parser),
# so each command loads its rooms (numpy, trimesh, Pinocchio, viser...) only when it runs.

import argparse
import json
import math
from pathlib import Path

from stimnav.app.cli import CliError, print_json

_NEG_HINT = "a leading minus sign is fine: --joints -10,20,..."


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("robot", help="robot models: list, info, forward/inverse kinematics",
                              description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="robot_command", metavar="ACTION")
    sub.required = True

    ls = sub.add_parser("list", help="the robots stimnav knows")
    ls.add_argument("--json", action="store_true", help="one JSON object on stdout")
    ls.set_defaults(func=_list)

    info = sub.add_parser("info", help="joints, limits, geometric parameters, base placement")
    info.add_argument("name")
    info.add_argument("--json", action="store_true", help="one JSON object on stdout")
    info.set_defaults(func=_info)

    fk = sub.add_parser("fk", help="forward kinematics: joints -> robot_from_tool")
    fk.add_argument("name")
    fk.add_argument("--joints", required=True, metavar="V1,V2,...",
                    help=f"actuated joints in order, deg/mm ({_NEG_HINT})")
    fk.add_argument("--json", action="store_true", help="one JSON object on stdout")
    fk.set_defaults(func=_fk)

    ik = sub.add_parser("ik", help="inverse kinematics: pose (or focus + beam) -> joints; exit 1 if not reached")
    ik.add_argument("name")
    ik.add_argument("--pose-json", type=Path, metavar="FILE",
                    help='JSON with "robot_from_tool" (4x4), or "focus_mm" and "beam_direction" '
                         "(the output of `robot fk --json` works)")
    ik.add_argument("--focus", metavar="X,Y,Z", help="focus in the robot frame, mm (transducer robots)")
    ik.add_argument("--direction", metavar="DX,DY,DZ",
                    help="beam direction, from the transducer toward the focus (transducer robots)")
    ik.add_argument("--near", metavar="V1,...", help=f"seed joints, deg/mm: the nearest solution wins ({_NEG_HINT})")
    ik.add_argument("--json", action="store_true", help="one JSON object on stdout")
    ik.set_defaults(func=_ik)


def _numbers(text: str, what: str, count: int | None = None) -> list[float]:
    try:
        vals = [float(v) for v in text.split(",") if v.strip() != ""]
    except ValueError:
        raise CliError(f"{what} must be comma-separated numbers, got {text!r}") from None
    if count is not None and len(vals) != count:
        raise CliError(f"{what} needs {count} comma-separated numbers, got {len(vals)}")
    if not all(math.isfinite(v) for v in vals):
        raise CliError(f"{what} must be finite numbers (got NaN or inf): {text!r}")
    return vals


def _robot(name: str):
    from stimnav.robots.models.registry import get_robot

    return get_robot(name)


def _list(args: argparse.Namespace) -> int:
    from stimnav.robots.models.registry import ROBOTS

    rows = [dict(name=n, title=c.title, task=c.task, tool=c.tool) for n, c in ROBOTS.items()]
    if args.json:
        print_json({"robots": rows})
    else:
        for r in rows:
            print(f"{r['name']:12s} {r['task']:10s} {r['tool']:10s} {r['title']}")
    return 0


def _joint_rows(robot) -> list[dict]:
    return [dict(name=j.name, kind=j.kind, unit=j.unit, lower=j.lower, upper=j.upper,
                 max_speed=j.max_speed, speed_unit=f"{j.unit}/s") for j in robot.joints]


def _info(args: argparse.Namespace) -> int:
    robot = _robot(args.name)
    out = dict(name=robot.name, title=robot.title, task=robot.task, tool=robot.tool, dof=robot.dof,
               joints=_joint_rows(robot), params=robot.params, head_from_robot=robot.head_from_robot)
    if args.json:
        print_json(out)
        return 0
    print(f"{robot.name}: {robot.title}")
    print(f"task: {robot.task}, tool: {robot.tool}, {robot.dof} actuated joints")
    for j in out["joints"]:
        print(f"  {j['name']:8s} {j['kind']:9s} {j['lower']:9.3f} .. {j['upper']:9.3f} {j['unit']:3s} "
              f"max {j['max_speed']:g} {j['speed_unit']}")
    print("params:")
    for k, v in robot.params.items():
        print(f"  {k} = {v:.6g}")
    print("head_from_robot:")
    _print_matrix(robot.head_from_robot)
    return 0


def _print_matrix(M) -> None:
    for row in M:
        print("  " + " ".join(f"{v:12.6f}" for v in row))


def _pose_out(robot, T) -> dict:
    out = {"robot_from_tool": T}
    if robot.tool == "transducer":
        out["focus_mm"] = T[:3, 3]
        out["beam_direction"] = T[:3, 2]
    return out


def _fk(args: argparse.Namespace) -> int:
    robot = _robot(args.name)
    q_user = _numbers(args.joints, "--joints")
    q = robot.to_internal(q_user)
    if not robot.within_limits(q):
        raise CliError(f"--joints outside {robot.name}'s limits: " + "; ".join(
            f"{j.name}={v:g} {j.unit} not in {j.lower:g}..{j.upper:g}"
            for j, v in zip(robot.joints, q_user) if not j.lower - 1e-9 <= v <= j.upper + 1e-9))
    T = robot.fk(q)
    out = dict(robot=robot.name, joints=q_user, **_pose_out(robot, T))
    if args.json:
        print_json(out)
        return 0
    print("robot_from_tool:")
    _print_matrix(T)
    if "focus_mm" in out:
        print("focus_mm: " + " ".join(f"{v:.6f}" for v in out["focus_mm"]))
        print("beam_direction: " + " ".join(f"{v:.9f}" for v in out["beam_direction"]))
    return 0


def _read_pose(path: Path):
    import numpy as np

    from stimnav.planning.files.bounded_read import read_text

    try:
        data = json.loads(read_text(path, what=f"--pose-json {path}"))
    except json.JSONDecodeError as e:
        raise CliError(f"--pose-json {path} is not valid JSON ({e.msg} at line {e.lineno})") from None
    if not isinstance(data, dict):
        raise CliError(f"--pose-json {path} must hold a JSON object")
    if "robot_from_tool" in data:
        T = np.asarray(data["robot_from_tool"], dtype=float)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise CliError(f"--pose-json {path}: robot_from_tool must be a finite 4x4 matrix")
        if not np.allclose(T[:3, :3].T @ T[:3, :3], np.eye(3), atol=1e-6) or not np.allclose(T[3], [0, 0, 0, 1]):
            raise CliError(f"--pose-json {path}: robot_from_tool is not a rigid transform")
        return T, None
    if "focus_mm" in data and "beam_direction" in data:
        f = np.asarray(data["focus_mm"], dtype=float)
        d = np.asarray(data["beam_direction"], dtype=float)
        if f.shape != (3,) or d.shape != (3,):
            raise CliError(f"--pose-json {path}: focus_mm and beam_direction must be 3 numbers each")
        return f, d
    raise CliError(f'--pose-json {path} needs "robot_from_tool", or "focus_mm" and "beam_direction"')


def _ik(args: argparse.Namespace) -> int:
    import numpy as np

    robot = _robot(args.name)
    if (args.pose_json is None) == (args.focus is None and args.direction is None):
        raise CliError("give either --pose-json FILE or --focus X,Y,Z --direction DX,DY,DZ")
    near = None if args.near is None else robot.to_internal(_numbers(args.near, "--near"))
    if args.pose_json is not None:
        a, b = _read_pose(args.pose_json)
    else:
        if args.focus is None or args.direction is None:
            raise CliError("--focus and --direction go together")
        a = np.array(_numbers(args.focus, "--focus", 3))
        b = np.array(_numbers(args.direction, "--direction", 3))
    if b is None:
        res = robot.ik(a, near)
    else:
        if robot.task != "focus_beam":
            raise CliError(f"{robot.name} needs a full pose (--pose-json with robot_from_tool), not a focus and beam")
        if not np.linalg.norm(b) > 1e-12:
            raise CliError("--direction must be a non-zero vector")
        res = robot.ik_focus(a, b, near)
    joints = None if res.q is None else robot.to_user(res.q)
    out = dict(robot=robot.name, status=res.status.value, joints=joints, message=res.message,
               solutions=[robot.to_user(s) for s in res.solutions])
    if res.q is not None:
        out.update(_pose_out(robot, robot.fk(res.q)))
    if args.json:
        print_json(out)
    else:
        print(f"status: {out['status']}")
        if joints is not None:
            print("joints: " + ",".join(f"{v:.9g}" for v in joints) + "  ("
                  + ", ".join(f"{j.name} {j.unit}" for j in robot.joints) + ")")
        if res.message:
            print(f"message: {res.message}")
    return 0 if res.ok else 1
