"""A scripted human operator who positions a hand-held tool by looking at the navigator's
errors, for the manual-versus-robot comparison of Kim & Lee 2016 (Sec. IV-B,
Fig. 9: operators with navigation reached 7.1 mm / 6.0 deg in about a minute and 4.3 mm /
5.5 deg without a time limit; "all errors should be adjusted altogether").

The operator model (every number is a parameter of `OperatorModel`; these are its
assumptions, and `ASSUMPTIONS` states them in words for the experiment's output):

- The operator looks at the errors the navigator shows, i.e. the *tracker-measured* pose
  (simulated Polaris noise on the tool and head markers, `robots.sim.tracker_sim`) against the
  plan, split as in `planning.placement.aiming`: scalp offset, depth, tilt, self-rotation.
- Each step: a reaction time (log-normal, median 0.5 s: reading four numbers and choosing
  what to do), then one corrective move on the error that is furthest beyond its tolerance
  (as a multiple of the tolerance) - "the largest error first". The move's duration follows
  Fitts' law, 0.25 s + 0.15 s/bit * log2(2 A / W) (A the amplitude, W the tolerance).
- Motor noise proportional to the move: the amplitude is off by 20 % (SD), the direction by
  10 deg (SD); plus a floor of 0.5 mm / 0.5 deg per move (the stick-slip of a fixing arm's
  joints at the end of a move).
- Moves are coupled the way a hand holds a tool: tilting turns the tool about the grip,
  60 mm behind the tool origin along its axis (so a tilt correction slides the focus), and
  sliding the tool over the scalp tips it by 0.15 deg per mm moved (SD).
- Physiological tremor of the held tool, 0.3 mm / 0.2 deg RMS, is on every pose the
  tracker sees and on the final pose.
- The tool sits in a fixing arm (as in Kim & Lee's experiment): each move also costs 2 s
  to loosen and tighten the arm, and tightening shifts the tool by 1.5 mm / 1.5 deg RMS.
- The operator stops when the display has read "on target" on two successive looks, or at
  the time limit (60 s by default); without a time limit, when 15 moves in a row have not
  improved on the best pose so far (giving up), or at 10 min.
- The start pose is a rough placement: 15-30 mm from the target along the scalp, 10-20 deg
  of tilt, +-5 mm of depth.
- The registration is taken as exact and the head as still (the same for the robot runs),
  so the comparison isolates positioning.

What it gives (seed 0, 5 operators x 4 targets; `python benchmarks/bench_aiming.py`): with
these defaults the operator reaches the tolerance in every trial, in 24 s on average, so
the 60 s limit does not bind: 1.6 mm / 1.7 deg, far better than the paper's people, and
between the open-loop (6.9 mm / 5.4 deg) and closed-loop (0.07 mm / 0.04 deg) robot. The
paper's pattern (worse with a time limit than without, both several mm and deg) appears
when the fixing arm shifts the tool by ~4.5 mm / 4.5 deg on tightening and an adjustment
takes ~6 s (8.5 mm / 5.0 deg at 60 s, 4.3 mm / 3.1 deg without a limit): the experiment
prints that sweep (`sensitivity`) instead of tuning the defaults to the paper.

Pure numpy (robots/ does not import planning/): the error split below mirrors
`planning.placement.aiming.aiming_errors` and is tested against it.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Mapping

import numpy as np

from stimnav.registration.frames import exp_so3, invert, make_pose
from stimnav.robots.sim.tracker_sim import SimulatedTracker, TrackerConfig
from stimnav.robots.control.tracking import HEAD, TOOL

ASSUMPTIONS = (
    "Manual operator model (robots/sim/manual.py): reads the tracker-measured errors (0.25 mm RMS "
    "Polaris-like noise on tool and head markers) split as scalp offset, depth, tilt, self-rotation; "
    "after a reaction time (log-normal, median 0.5 s) corrects the error furthest beyond its tolerance "
    "(2 mm scalp, 2 mm depth, 3 deg tilt; self-rotation ignored for the axially symmetric transducer) "
    "with one move lasting 0.25 s + 0.15 s/bit (Fitts' law); motor noise 20 % of the amplitude and "
    "10 deg of direction (SD) plus a 0.5 mm / 0.5 deg floor per move; tilts turn the tool about the grip "
    "60 mm behind the focus and slides tip it 0.15 deg/mm; tremor 0.3 mm / 0.2 deg RMS; a fixing arm "
    "costs 2 s per move to loosen and tighten and shifts the tool by 1.5 mm / 1.5 deg RMS when tightened; stops after two "
    "successive on-target readings, at the time limit, or (no limit) after 15 moves without a new best "
    "or 10 min; starts 15-30 mm / 10-20 deg / +-5 mm depth off; registration exact, head still. "
    "Kim & Lee 2016 (Fig. 9) measured people, not this model: 7.1 mm / 6.0 deg in ~1 min, "
    "4.3 mm / 5.5 deg without a time limit."
)


@dataclass(frozen=True)
class OperatorModel:
    reaction_median_s: float = 0.5
    reaction_log_sd: float = 0.3
    fitts_a_s: float = 0.25
    fitts_b_s_per_bit: float = 0.15
    gain_sd: float = 0.20
    direction_sd_deg: float = 10.0
    floor_mm: float = 0.5
    floor_deg: float = 0.5
    pivot_mm: float = 60.0
    slide_tilt_deg_per_mm: float = 0.15
    tremor_mm: float = 0.3
    tremor_deg: float = 0.2
    arm_cycle_s: float = 2.0  # loosen the fixing arm, move, tighten: added to every move
    lock_shift_mm: float = 1.5  # RMS 3-D shift of the tool when the arm is tightened
    lock_shift_deg: float = 1.5
    scalp_tol_mm: float = 2.0
    depth_tol_mm: float = 2.0
    tilt_tol_deg: float = 3.0
    twist_tol_deg: float | None = None  # None: self-rotation not corrected (transducer)
    dwell_reads: int = 2
    give_up_moves: int = 15
    max_time_s: float = 600.0
    start_scalp_mm: tuple[float, float] = (15.0, 30.0)
    start_tilt_deg: tuple[float, float] = (10.0, 20.0)
    start_depth_mm: float = 5.0

    def __post_init__(self) -> None:
        for name, v in asdict(self).items():
            vals = v if isinstance(v, tuple) else (v,)
            for x in vals:
                if x is None and name == "twist_tol_deg":
                    continue
                if not (isinstance(x, (int, float)) and math.isfinite(x) and x >= 0):
                    raise ValueError(f"operator model {name} = {v!r} must be a non-negative number")
        for name in ("scalp_tol_mm", "depth_tol_mm", "tilt_tol_deg", "reaction_median_s", "max_time_s"):
            if getattr(self, name) <= 0:
                raise ValueError(f"operator model {name} must be positive")


def split_errors(planned_from_live: np.ndarray) -> dict[str, float | np.ndarray]:
    """The errors a navigator shows, from the live tool pose in the planned tool frame:
    scalp offset (x, y), depth (z), tilt (angle of the live axis), its axis (unit, planned
    frame, the rotation that would bring the axis back), twist (swing-twist about z)."""
    D = planned_from_live
    d = D[:3, 3]
    z = D[:3, 2]
    tilt = math.atan2(math.hypot(z[0], z[1]), z[2])
    ax = np.cross(z, [0.0, 0.0, 1.0])
    n = float(np.linalg.norm(ax))
    ax = ax / n if n > 1e-12 else np.array([1.0, 0.0, 0.0])
    R = D[:3, :3]
    w = math.sqrt(max(0.0, 1.0 + R[0, 0] + R[1, 1] + R[2, 2])) / 2.0
    qz = math.sqrt(max(0.0, 1.0 - R[0, 0] - R[1, 1] + R[2, 2])) / 2.0
    if w > 1e-9:
        qz = math.copysign(qz, R[1, 0] - R[0, 1])
    twist = 2.0 * math.atan2(qz, w)
    if twist > math.pi:
        twist -= 2.0 * math.pi
    return {"x": float(d[0]), "y": float(d[1]), "scalp": float(math.hypot(d[0], d[1])), "depth": float(d[2]),
            "tilt": tilt, "tilt_axis": ax, "twist": twist}


@dataclass
class ManualTrial:
    target: str
    time_limit_s: float | None
    reached: bool  # the display read on target (and the operator stopped there)
    time_to_tolerance_s: float | None  # first on-target reading
    duration_s: float
    moves: int
    position_mm: float  # true final pose vs plan: 3-D distance of the tool origin
    angle_deg: float  # true final tool-axis angle (the transducer's beam direction)
    scalp_mm: float
    depth_mm: float
    twist_deg: float
    measured_position_mm: float  # what the display showed last
    measured_angle_deg: float
    trace: list = field(default_factory=list, repr=False)  # (t, scalp, depth, tilt_deg) per look

    def summary(self) -> dict:
        d = asdict(self)
        d.pop("trace")
        return d


class Operator:
    """One operator running one trial: `run(planned, start)` moves the tool until done."""

    def __init__(self, model: OperatorModel | None = None, tracker: SimulatedTracker | None = None,
                 seed: int | np.random.Generator = 0) -> None:
        self.model = OperatorModel() if model is None else model
        self.rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
        # The camera is taken to see both markers (the operator keeps the line of sight).
        self.tracker = tracker if tracker is not None else SimulatedTracker(TrackerConfig(occlusion={}), seed=self.rng)
        # Head marker 1.3 m in front of the camera, facing it; image frame = head frame
        # (exact registration): measured image_from_tool = inv(M_head) @ M_tool.
        self.tracker_from_image = make_pose(exp_so3(np.array([math.pi, 0.0, 0.0])), np.array([0.0, 0.0, 1300.0]))

    # --- what the hand does ---------------------------------------------------------------
    def start_pose(self, planned: np.ndarray) -> np.ndarray:
        m, rng = self.model, self.rng
        a = rng.uniform(0, 2 * math.pi)
        r = rng.uniform(*m.start_scalp_mm)
        b = rng.uniform(0, 2 * math.pi)
        tilt = math.radians(rng.uniform(*m.start_tilt_deg))
        D = make_pose(exp_so3(tilt * np.array([math.cos(b), math.sin(b), 0.0])),
                      np.array([r * math.cos(a), r * math.sin(a), rng.uniform(-1, 1) * m.start_depth_mm]))
        return planned @ D

    def _tremor(self) -> np.ndarray:
        m, rng = self.model, self.rng
        return make_pose(exp_so3(rng.standard_normal(3) * math.radians(m.tremor_deg) / math.sqrt(3)),
                         rng.standard_normal(3) * m.tremor_mm / math.sqrt(3))

    def _look(self, t: float, planned: np.ndarray, held: np.ndarray) -> dict:
        """What the display shows at time t: the tracked pose (with tremor) against the plan."""
        T_true = held @ self._tremor()
        truth = {HEAD: self.tracker_from_image, TOOL: self.tracker_from_image @ T_true}
        frame = {mm.name: mm for mm in self.tracker.measure(t, truth)}
        live = invert(frame[HEAD].pose) @ frame[TOOL].pose
        e = split_errors(invert(planned) @ live)
        e["live"] = live
        return e

    def _ratios(self, e: dict) -> dict[str, float]:
        m = self.model
        r = {"scalp": e["scalp"] / m.scalp_tol_mm, "depth": abs(e["depth"]) / m.depth_tol_mm,
             "tilt": math.degrees(e["tilt"]) / m.tilt_tol_deg}
        if m.twist_tol_deg is not None:
            r["twist"] = abs(math.degrees(e["twist"])) / m.twist_tol_deg
        return r

    def _settle_noise(self) -> tuple[np.ndarray, np.ndarray]:
        """The end of any placement: the per-move floor and the fixing arm's shift on
        tightening, random and independent (rotation, translation in the planned frame)."""
        m, rng = self.model, self.rng
        sr = math.sqrt(math.radians(m.floor_deg) ** 2 + math.radians(m.lock_shift_deg) ** 2) / math.sqrt(3.0)
        sp = math.sqrt(m.floor_mm**2 + m.lock_shift_mm**2) / math.sqrt(3.0)
        return exp_so3(rng.standard_normal(3) * sr), rng.standard_normal(3) * sp

    def _move(self, which: str, e: dict, D: np.ndarray) -> tuple[np.ndarray, float, float]:
        """Execute one correction on the pose D (planned_from_held); returns the new D, the
        intended amplitude (mm or deg) and its tolerance (for Fitts' law)."""
        m, rng = self.model, self.rng
        g = 1.0 + m.gain_sd * rng.standard_normal()
        dirn = math.radians(m.direction_sd_deg) * rng.standard_normal()
        noise_R, noise_p = self._settle_noise()
        D = D.copy()
        if which in ("scalp", "depth"):
            if which == "scalp":
                c, s = math.cos(dirn), math.sin(dirn)
                v = -np.array([c * e["x"] - s * e["y"], s * e["x"] + c * e["y"], 0.0])
                amp, tol = e["scalp"], m.scalp_tol_mm
            else:
                v = np.array([0.0, 0.0, -e["depth"]])
                amp, tol = abs(e["depth"]), m.depth_tol_mm
            # a slide tips the tool a little, about a random tangential axis
            phi = rng.uniform(0, 2 * math.pi)
            tip = math.radians(m.slide_tilt_deg_per_mm * amp) * rng.standard_normal()
            R_tip = exp_so3(tip * np.array([math.cos(phi), math.sin(phi), 0.0]))
            D[:3, 3] = D[:3, 3] + g * v + noise_p
            D[:3, :3] = noise_R @ R_tip @ D[:3, :3]
            return D, amp, tol
        if which == "tilt":
            ax = e["tilt_axis"]
            c, s = math.cos(dirn), math.sin(dirn)
            ax = np.array([c * ax[0] - s * ax[1], s * ax[0] + c * ax[1], 0.0])
            R = noise_R @ exp_so3(g * e["tilt"] * ax)
            amp, tol = math.degrees(e["tilt"]), m.tilt_tol_deg
        else:  # twist: about the live axis
            R = noise_R @ exp_so3(-g * e["twist"] * D[:3, 2])
            amp, tol = abs(math.degrees(e["twist"])), m.twist_tol_deg or 1.0
        # The hand turns the tool about its grip, `pivot_mm` behind the origin along -z.
        pivot = D[:3, 3] - m.pivot_mm * D[:3, 2]
        D[:3, :3] = R @ D[:3, :3]
        D[:3, 3] = R @ (D[:3, 3] - pivot) + pivot + noise_p
        return D, amp, tol

    def run(self, planned: np.ndarray, start: np.ndarray | None = None, time_limit_s: float | None = 60.0,
            target: str = "target") -> ManualTrial:
        m, rng = self.model, self.rng
        if time_limit_s is not None and not (math.isfinite(time_limit_s) and time_limit_s > 0):
            raise ValueError(f"time limit {time_limit_s!r} s must be positive (or None for no limit)")
        planned = np.asarray(planned, float)
        held = self.start_pose(planned) if start is None else np.asarray(start, float)
        limit = m.max_time_s if time_limit_s is None else min(time_limit_s, m.max_time_s)
        t, moves, on_reads, reached_at = 0.0, 0, 0, None
        best, since_best, best_pose = math.inf, 0, held
        trace = []
        e = self._look(t, planned, held)
        while True:
            t_look = t + m.reaction_median_s * math.exp(m.reaction_log_sd * rng.standard_normal())
            if t_look > limit:
                break
            t = t_look
            e = self._look(t, planned, held)
            r = self._ratios(e)
            trace.append((t, e["scalp"], e["depth"], math.degrees(e["tilt"])))
            worst = max(r, key=r.get)
            if r[worst] <= 1.0:
                reached_at = t if reached_at is None else reached_at
                on_reads += 1
                if on_reads >= m.dwell_reads:
                    break
                continue
            on_reads = 0
            score = max(r.values())
            if score < best:
                best, since_best, best_pose = score, 0, held
            else:
                since_best += 1
                if time_limit_s is None and since_best >= m.give_up_moves:
                    # gives up and goes back to the best pose seen: one more placement,
                    # with the same floor and fixing-arm shift as any move
                    R, p = self._settle_noise()
                    D = invert(planned) @ best_pose
                    D[:3, :3] = R @ D[:3, :3]
                    D[:3, 3] = D[:3, 3] + p
                    held = planned @ D
                    moves += 1
                    break
            D, amp, tol = self._move(worst, e, invert(planned) @ held)
            dt = m.arm_cycle_s + m.fitts_a_s + m.fitts_b_s_per_bit * math.log2(max(2.0 * amp / tol, 1.0))
            if t + dt > limit:
                # time is up before this move ends: it is not made (part-done moves are not modelled)
                break
            t += dt
            held = planned @ D
            moves += 1
        final = held @ self._tremor()
        fe = split_errors(invert(planned) @ final)
        return ManualTrial(
            target=target, time_limit_s=time_limit_s, reached=on_reads >= m.dwell_reads, time_to_tolerance_s=reached_at,
            duration_s=t, moves=moves, position_mm=float(np.linalg.norm(invert(planned)[:3, :3] @ (final[:3, 3] - planned[:3, 3]))),
            angle_deg=math.degrees(fe["tilt"]), scalp_mm=fe["scalp"], depth_mm=fe["depth"], twist_deg=math.degrees(fe["twist"]),
            measured_position_mm=float(math.sqrt(e["scalp"] ** 2 + e["depth"] ** 2)), measured_angle_deg=math.degrees(e["tilt"]),
            trace=trace,
        )


def run_manual(targets: Mapping[str, np.ndarray], time_limit_s: float | None = 60.0, model: OperatorModel | None = None,
               seed: int = 0, operators: int = 1) -> list[ManualTrial]:
    """Every target (name -> planned image_from_tool) positioned by `operators` simulated
    operators (each with its own noise), one trial each."""
    if not targets:
        raise ValueError("no targets to position: give at least one planned image_from_tool")
    rng = np.random.default_rng(seed)
    out = []
    for k in range(operators):
        op = Operator(model, seed=np.random.default_rng(rng.integers(2**63)))
        for name, P in targets.items():
            out.append(op.run(np.asarray(P, float), time_limit_s=time_limit_s, target=name))
    return out


def mean_errors(trials: list[ManualTrial]) -> dict[str, float]:
    return {
        "position_mm": float(np.mean([t.position_mm for t in trials])),
        "angle_deg": float(np.mean([t.angle_deg for t in trials])),
        "reached_fraction": float(np.mean([t.reached for t in trials])),
        "mean_duration_s": float(np.mean([t.duration_s for t in trials])),
    }
