"""Kim & Lee 2016, Sec. IV-B / Fig. 9: manual positioning (the operator model of
`robots.sim.manual`) against the kim2016 robot in open and closed loop on the same targets."""

from __future__ import annotations

import dataclasses
from typing import Mapping

import numpy as np

from stimnav.robots.experiments import papers as X
from stimnav.robots.models.kim2016 import Kim2016
from stimnav.robots.sim.manual import ASSUMPTIONS, OperatorModel, mean_errors, run_manual

# --- the comparison of Kim & Lee 2016, Fig. 9 ---------------------------------------------------
PAPER_FIG9 = {  # Kim & Lee 2016 Sec. IV-B: mean position (mm) and orientation (deg) errors
    "manual-60s": {"position_error_mm": 7.1, "orientation_error_deg": 6.0},
    "manual-no-limit": {"position_error_mm": 4.3, "orientation_error_deg": 5.5},
    "open-loop": {"position_error_mm": 6.3, "orientation_error_deg": 6.9},
    "closed-loop": {"position_error_mm": 0.1, "orientation_error_deg": 0.1},
}
LABELS = {"manual-60s": "manual, ~1 min", "manual-no-limit": "manual, no limit", "open-loop": "robot open loop",
          "closed-loop": "robot closed loop"}


def kim2016_manual_vs_robot(robot=None, repetitions: int = 5, operators: int = 5, seed: int = 0,
                            time_limit_s: float = 60.0, model: OperatorModel | None = None) -> dict:
    """Manual positioning (the operator model above, with a time limit and without) against
    the kim2016 robot in open loop and closed loop (`robots.experiments.papers.kim2016_fig9`, the
    control room's runs) on the same four targets. Errors are true errors: position = 3-D
    distance of the focus, orientation = angle of the beam axis (a 5-DOF transducer)."""
    robot = Kim2016() if robot is None else robot
    if not isinstance(robot, Kim2016):
        raise ValueError(f"kim2016-manual-vs-robot is Kim & Lee 2016's experiment: use --robot {Kim2016.name} "
                         f"(got {robot.name})")
    for name, v in (("repetitions", repetitions), ("operators", operators)):
        if not (isinstance(v, int) and v >= 1):
            raise ValueError(f"{name} must be a whole number >= 1 (got {v!r})")
    targets = {f"target {i}": T for i, T in enumerate(X.kim_targets(robot))}
    manual = {
        "manual-60s": run_manual(targets, time_limit_s, model, seed=seed, operators=operators),
        "manual-no-limit": run_manual(targets, None, model, seed=seed, operators=operators),
    }
    robot_out = X.kim2016_fig9(robot, repetitions=repetitions, seed=seed)
    summary, conditions = {}, []
    for key, trials in manual.items():
        rows = [{"position_error_mm": t.position_mm, "orientation_error_deg": t.angle_deg} for t in trials]
        s = X.summarise(rows, [])
        s.pop("events")
        tt = [t.time_to_tolerance_s for t in trials if t.time_to_tolerance_s is not None]
        s.update(reached_tolerance_fraction=float(np.mean([t.reached for t in trials])),
                 time_to_tolerance_s=X.stats(tt), duration_s=X.stats([t.duration_s for t in trials]),
                 moves=X.stats([t.moves for t in trials]))
        summary[key] = s
    for key in ("open-loop", "closed-loop"):
        summary[key] = robot_out["summary"][key]
    for key, s in summary.items():
        conditions.append({"condition": key, "label": LABELS[key],
                           "position_mm": s["position_error_mm"]["mean"], "position_sd_mm": s["position_error_mm"]["sd"],
                           "angle_deg": s["orientation_error_deg"]["mean"], "angle_sd_deg": s["orientation_error_deg"]["sd"],
                           "n": s["position_error_mm"]["n"],
                           "paper_position_mm": PAPER_FIG9[key]["position_error_mm"],
                           "paper_angle_deg": PAPER_FIG9[key]["orientation_error_deg"]})
    return {
        "experiment": "kim2016-manual-vs-robot", "robot": robot.name, "seed": seed, "repetitions": repetitions,
        "operators": operators, "time_limit_s": time_limit_s,
        "assumptions": ASSUMPTIONS + (" Robot runs: robots.experiments.papers.kim2016_fig9 (simulated kim2016 with the "
                                      "default hardware error model; open loop = joint feedback only, closed loop = "
                                      "tracker feedback, Eq. 30), the same four targets, "
                                      f"{repetitions} visits each per strategy; manual: {operators} simulated operators "
                                      "x 4 targets per condition."),
        "paper": PAPER_FIG9, "conditions": conditions, "summary": summary,
        "manual_trials": {k: [t.summary() for t in v] for k, v in manual.items()},
        "robot_targets": robot_out["targets"],
        "sensitivity": manual_sensitivity(targets, model, seed, operators, time_limit_s),
        "note": _note(summary, time_limit_s),
    }


def _note(summary: dict, time_limit_s: float) -> str:
    m = summary["manual-60s"]
    tt = m["time_to_tolerance_s"]
    reach = f"{m['reached_tolerance_fraction']:.0%} of the trials"
    when = "" if tt["mean"] is None else f" (mean time to tolerance {tt['mean']:.0f} s)"
    return (f"The modelled operator reached the navigator's tolerance within {time_limit_s:g} s in {reach}{when}; "
            f"Kim & Lee's operators ended at 7.1 mm / 6.0 deg (~1 min) and 4.3 mm / 5.5 deg (no limit). "
            "'sensitivity' shows the manual errors as the fixing arm's shift on tightening and the time per "
            "adjustment grow: those two, not the tremor or the tracker, decide how far manual positioning falls "
            "behind the closed-loop robot.")


def manual_sensitivity(targets: Mapping[str, np.ndarray], model: OperatorModel | None = None, seed: int = 0,
                       operators: int = 5, time_limit_s: float = 60.0,
                       lock_shifts=(0.0, 1.5, 3.0, 4.5), arm_cycles_s=(2.0, 6.0)) -> list[dict]:
    """The manual result as the two least-known assumptions vary: the fixing arm's shift on
    tightening (mm and deg alike) and the time each adjustment costs. Shows which operator
    would give the paper's numbers instead of asserting one."""
    base = OperatorModel() if model is None else model
    out = []
    for lock in lock_shifts:
        for arm in arm_cycles_s:
            m = dataclasses.replace(base, lock_shift_mm=lock, lock_shift_deg=lock, arm_cycle_s=arm)
            row = {"lock_shift_mm_deg": lock, "arm_cycle_s": arm}
            for key, limit in (("limit", time_limit_s), ("no_limit", None)):
                s = mean_errors(run_manual(targets, limit, m, seed=seed, operators=operators))
                row[f"{key}_position_mm"] = s["position_mm"]
                row[f"{key}_angle_deg"] = s["angle_deg"]
                row[f"{key}_reached_fraction"] = s["reached_fraction"]
            out.append(row)
    return out
