"""Issue 29, point 5, measured: plans on the real heads run headless, the robot mounted for
the plan's subject (after) or left on its built-in Colin 27 mount (before).

For each real head of ../shared/reference/real_heads (IXI012, IXI015, the Trio DICOM folder;
built by `build_subject` as a user builds them, ~30-50 s each, or read from FOLDER/<name> when
already built there) and each robot (zorn2012 with a coil plan, kim2016 with a transducer
plan) the hand knob (`--preset m1-hand`) is planned with `stimnav plan`, then run over N seeds:

- after: `stimnav simulate --plan P --seed S --json` as a user runs it (the robot mounted by
  planning.placement.mounting.mount_for_plan: the plan's subject, the inputs its rule needs);
- before: the same plan and seed through the code the command ran before issue 29 (the plan's
  poses sent to the robot on its default mount: Colin 27's head centre / design pose).

A run reaches the target when every planned pose is reached (`ok`, no stop). Colin 27 is run
too, as the control. Run: python -m benchmarks.bench_real_head_plans [N] [FOLDER] [out.json]
"""

from __future__ import annotations

import contextlib
import io
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
REAL = ROOT.parent / "shared" / "reference" / "real_heads"
ROBOTS = (("zorn2012", "coil"), ("kim2016", "transducer"))


def heads() -> list[tuple[str, Path]]:
    return [(t1.name.split("_")[0], t1) for t1 in sorted((REAL / "ixi").glob("*_T1.nii.gz"))] + [
        ("trio", REAL / "trio_mprage_dicom")]


def cli(*args) -> dict:
    """`stimnav ARGS --json` in this process; its JSON."""
    from stimnav.app.cli import main

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main([str(a) for a in args] + ["--json"])
    if rc != 0:
        raise RuntimeError(f"stimnav {' '.join(map(str, args))} exited {rc}")
    return json.loads(buf.getvalue())


def subject_folder(name: str, src: Path, folder: Path) -> tuple[Path, float]:
    out = folder / name
    if (out / "subject.json").is_file():
        return out, 0.0
    t = time.perf_counter()
    cli("subject", "build", src, "--out", out, "--name", name)
    return out, time.perf_counter() - t


def run_before(plan_path: Path, robot_name: str, seed: int) -> list[dict]:
    """The plan run as `stimnav simulate --plan` ran it before issue 29: no mounting for the
    plan's subject (the robot's default, Colin 27's, base pose)."""
    from stimnav.planning.plan.schema import load_plan
    from stimnav.robots.experiments import papers as X
    from stimnav.robots.models.registry import get_robot
    from stimnav.robots.sim.hardware import PlaneSkin

    robot = get_robot(robot_name)
    plan = load_plan(plan_path)
    poses = [np.array(p.image_from_tool, float) for p in plan.poses]
    contacts = [(np.array(p.contact_mm, float), -np.array(p.image_from_tool, float)[:3, 2]) for p in plan.poses]
    strategy = "open-loop" if robot.closed_loop_unavailable else "closed-loop"
    poses = robot.aim_at_plan(poses, contacts)
    robot.prepare_for([np.linalg.inv(robot.head_from_robot) @ T for T in poses])
    skins = [PlaneSkin(c, n) for c, n in contacts] if robot.force_axis is not None else None
    rows, _ = X.run_targets(X.Scene(robot, poses, skins, seed=seed), strategy)
    return rows


def reached(rows: list[dict]) -> bool:
    return all(r["ok"] for r in rows)


def main(n: int = 20, folder: Path | None = None) -> dict:
    import tempfile

    folder = Path(folder) if folder else Path(tempfile.mkdtemp(prefix="bench-real-head-plans-"))
    folder.mkdir(parents=True, exist_ok=True)
    subjects = [("colin27", "colin27", 0.0)]
    for name, src in heads():
        path, s = subject_folder(name, src, folder)
        subjects.append((name, path, s))
    out = {"seeds": n, "heads": {}}
    for name, subject, build_s in subjects:
        per = out["heads"][name] = {"build_s": round(build_s, 1)}
        for robot, tool in ROBOTS:
            plan = folder / f"{name}-{robot}.json"
            cli("plan", "--subject", subject, "--preset", "m1-hand", "--tool", tool, "--out", plan)
            before, after, messages = 0, 0, {}
            t = time.perf_counter()
            for seed in range(n):
                rows = run_before(plan, robot, seed)
                before += reached(rows)
                for r in rows:
                    if not r["ok"]:
                        messages[r.get("message", "not reached")] = messages.get(r.get("message", "not reached"), 0) + 1
                d = cli("simulate", "--plan", plan, "--robot", robot, "--seed", seed)
                after += reached(d["targets"])
            per[robot] = {"before_reached": before, "after_reached": after, "runs": n,
                          "before_failures": messages, "mount_rule": d["mount"]["rule"],
                          "seconds": round(time.perf_counter() - t, 1)}
            print(f"{name:>16} {robot:>9}: reached the target before {before}/{n}, after {after}/{n} "
                  f"({d['mount']['rule']}){'; before: ' + str(messages) if messages else ''}", flush=True)
    real = [h for h in out["heads"] if h != "colin27"]
    out["real_heads_total"] = {
        "runs": n * len(real) * len(ROBOTS),
        "before_reached": sum(out["heads"][h][r]["before_reached"] for h in real for r, _ in ROBOTS),
        "after_reached": sum(out["heads"][h][r]["after_reached"] for h in real for r, _ in ROBOTS),
    }
    print(f"real heads: {out['real_heads_total']}")
    return out


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 20
    res = main(n, Path(sys.argv[2]) if len(sys.argv) > 2 else None)
    if len(sys.argv) > 3:
        Path(sys.argv[3]).write_text(json.dumps(res, indent=1))
