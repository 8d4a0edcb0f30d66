"""Per-call cost of the controllers' per-cycle work (plain script, prints figures).

    python benchmarks/bench_controllers.py

The compensation (`controllers.track`, Zorn 2012 Fig. 15) runs every 20 ms control cycle:
the target placed through the head pose, the nominal FK and Jacobian, one Eq. 30 step
(Kim & Lee 2016) in a compiled kernel, the clamp to the limits. Prints the pieces and one
whole cycle in the real session of bench_simulation (zorn2012 in contact, the force loop on
J4), with the head filter held (`ctx.head_pose` is the room's, timed separately).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _timing import fmt, per_call  # noqa: E402

from stimnav.robots.control import controllers as C  # noqa: E402
from stimnav.robots.experiments import papers as X  # noqa: E402
from stimnav.robots.models.registry import get_robot  # noqa: E402
from stimnav.registration.frames import exp_so3, make_pose  # noqa: E402


def row(name: str, fn) -> None:
    print(f"  {name:58s} {fmt(per_call(fn, 0.3, 5)):>10s}")


def main() -> None:
    print("Eq. 30 step per robot (joint_step: Jacobian + kernel; kernel alone):")
    for name in ("zorn2012", "kim2016", "najafi2009"):
        r = get_robot(name)
        q = r.home()
        T = r.fk(q)
        target = T @ make_pose(exp_so3([0.01, -0.02, 0.005]), [1.0, -0.5, 0.3])
        T_m, J = r.fk_jacobian(q)
        row(f"{name} fk + jacobian (two calls)", lambda: (r.fk(q), r.jacobian(q)))
        row(f"{name} fk_jacobian (one pass)", lambda: r.fk_jacobian(q))
        for contact in (False, True) if r.force_axis is not None else (False,):  # contact: force-controlled robots
            space = C.task_space(r, contact=contact)
            mask, code = C._column_mask(space.columns, r.dof), C._kind_code(space.kind)
            row(f"{name} joint_step ({space.kind})", lambda: C.joint_step(r, q, space, target, T))
            row(f"{name} kernel ({space.kind})", lambda: C._step_kernel(J, target, T_m, mask, 1e-3, code))

        def reference():
            e, M = C.task_error(space.kind, target, T)
            return C.damped_pinv(M @ r.jacobian(q)) @ e

        row(f"{name} reference damped_pinv(M J) @ task_error (all joints)", reference)

    print("one compensation cycle in the bench_simulation session (zorn2012, in contact):")
    robot = get_robot("zorn2012")
    poses, skins = X.sphere_targets(1)
    robot.choose_j3([np.linalg.inv(robot.head_from_robot) @ poses[0]], apply=True)
    room = X.Scene(robot, poses, skins, seed=0).room()
    ctx = room.ctx
    res = room.run(C.open_loop(ctx, poses[0], C.MoveConfig(), approach_axis=3))
    room.skin, room.contact_enabled = skins[0], True
    room.run(C.approach(ctx, C.ForceConfig(), res.q_goal[3], settle_s=2.0))
    room.run(C.track(ctx, poses[0], 1.0, C.TrackConfig()))
    T_head = ctx.head_pose(0.5)
    row("ctx.head_pose (the room's filter, not in the cycle below)", lambda: ctx.head_pose(0.5))
    target_at = ctx.robot_from_target_fn(poses[0])
    row("ctx.robot_from_target_fn(...)(T_head)", lambda: target_at(T_head))
    ctx.head_pose = lambda window_s=0.5: T_head  # held: the cycle without the filter
    gen = C.track(ctx, poses[0], 1e9, C.TrackConfig())
    next(gen)
    row("track: one cycle (next(gen), correction update not due)", lambda: next(gen))
    row("ForceLoop.update", lambda: ctx.force_loop.update(ctx, float(ctx.q_cmd[3])))


if __name__ == "__main__":
    main()
