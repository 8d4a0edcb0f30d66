"""Where a robot's base goes on a subject's head (image mm), from the subject alone.

Each robot names its rule (`Robot.mount_rule`) and what the rule needs from the session
(`Robot.mount_needs`); the rules are here, since they read the subject. The three robots'
default mountings are designed on the built-in head, Colin 27; for another subject the same
rules are applied to that subject:

- worn-least-spread (kim2016, worn): Kim & Lee 2016 Sec. III-C put the spherical five-bar's centre P0 where the
  spread of |P0 Q_i| over ~30 design points Q_i on the target strip (the left postcentral
  gyrus) is smallest (`robots.models.kim2016_design`). Here the design points are found on the
  subject's own brain surface (read in the built-in head's frame through the landmark fit,
  so `postcentral_design_points`' MNI-mm windows apply) and P0 is their least-spread centre;
  the base orientation is the built-in design's, turned with the head. Without a brain
  surface P0 is the built-in P0 carried by the landmark fit.
- floor-arm-centre (zorn2012, floor): the spherical arm's centre goes where the planned coil poses put J4 at
  mid-stroke with the wrist centred: for a coil centre p with normal z (into the head), the
  arm centre that gives J5 = J6 = 0 and J4 = stroke / 2 is p + (rho0 - stroke / 2) z; the
  mount takes the least-squares point of those (their mean). Without poses: the built-in
  head centre carried by the landmark fit. The arm's axes turn with the head.
- rcm-on-entry (najafi2009, an RCM wrist on an XYZ carriage): the remote centre on the entry point (the
  selected target's entry, else the scalp straight above the head centre), the wrist above
  the head, turned with it.
- a robot without a rule: its design `head_from_robot` carried by the landmark fit.

"Carried by the landmark fit" is `subject_from_builtin`: the rigid Arun/Umeyama fit of the
built-in head's landmarks onto the subject's (registration.points.fit_points); subjects
without three common landmarks fall back to the affine parts of their `mni_from_image`.
Robots' modules are only read here (their constants and design functions), never patched:
the caller sets each robot's `head_from_robot` from the returned `image_from_robot`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

BUILTIN = "colin27"


@dataclass
class Mount:
    image_from_robot: np.ndarray  # 4x4, the base (robot frame) in the subject's image mm
    rule: str  # how it was placed, one line
    j4_mm: list[float] = field(default_factory=list)  # floor-arm-centre: J4 per planned pose (mid-stroke = stroke / 2)
    wrist_deg: list[float] = field(default_factory=list)  # floor-arm-centre: coil normal vs the arm centre, per pose
    robot: str = ""  # the robot's name, set by mount_for


def _polar_rotation(M: np.ndarray) -> np.ndarray:
    U, _, Vt = np.linalg.svd(M)
    R = U @ Vt
    if np.linalg.det(R) < 0:
        U[:, -1] *= -1
        R = U @ Vt
    return R


def subject_from_builtin(subject, builtin=None) -> np.ndarray:
    """Rigid 4x4 mapping the built-in head's image frame onto this subject's image frame."""
    from stimnav.planning.subject.model import load_subject

    builtin = builtin if builtin is not None else load_subject(BUILTIN)
    a, b = subject.landmarks, builtin.landmarks
    common = [k for k in a if k in b]
    if len(common) >= 3:
        from stimnav.registration.points import fit_points

        res = fit_points({k: a[k] for k in common}, {k: b[k] for k in common}, labels=("subject", "built-in head"))
        return np.asarray(res.a_from_b, float)
    M = np.linalg.inv(subject.mni_from_image) @ builtin.mni_from_image
    T = np.eye(4)
    T[:3, :3] = _polar_rotation(M[:3, :3])
    T[:3, 3] = M[:3, 3]
    if subject.manifest.mni_from_image is None and subject.has_mesh("skin"):
        # No landmarks, no MNI mapping: at least centre the built-in head on this skin.
        T[:3, 3] = subject.skin.bounding_box.centroid - builtin.skin.bounding_box.centroid
    return T


def _apply(T: np.ndarray, p) -> np.ndarray:
    p = np.asarray(p, float)
    return p @ T[:3, :3].T + T[:3, 3]


def brain_mesh(subject):
    """The subject's brain surface (role `brain_full` or `brain`, or the built-in `cortex`), or None."""
    for role in ("brain_full", "brain", "cortex"):
        if subject.has_mesh(role):
            return subject.mesh(role)
    return None


def worn_least_spread(subject, builtin=None) -> Mount:
    from stimnav.robots.models.kim2016_constants import HEAD_FROM_ROBOT, P0_HEAD_MM
    from stimnav.robots.models.kim2016_design import min_spread_centre, postcentral_design_points

    A = subject_from_builtin(subject, builtin)
    H = np.eye(4)
    H[:3, :3] = A[:3, :3] @ HEAD_FROM_ROBOT[:3, :3]
    brain = brain_mesh(subject)
    p0 = _apply(A, P0_HEAD_MM)
    rule = "P0 = the built-in P0 through the landmark fit (no brain surface)"
    if brain is not None:
        v_builtin = _apply(np.linalg.inv(A), np.asarray(brain.vertices, float))
        try:
            Q = _apply(A, postcentral_design_points(v_builtin))
            p0 = min_spread_centre(Q, start=p0)
            d = np.linalg.norm(Q - p0, axis=1)
            rule = f"P0 = least-spread centre of {len(Q)} postcentral design points (|P0 Q| = {d.mean():.1f} +- {d.std():.2f} mm)"
        except ValueError as e:  # a brain surface with holes where the strip should be
            rule += f"; the design points were not found ({e})"
    H[:3, 3] = p0
    return Mount(H, rule)


def floor_arm_centre(subject, image_from_tool=None, *, rho0_mm: float = 150.0, stroke_mm: float = 80.0, builtin=None) -> Mount:
    from stimnav.robots.models.zorn2012 import COLIN27_HEAD_CENTRE_MM

    A = subject_from_builtin(subject, builtin)
    H = np.eye(4)
    H[:3, :3] = A[:3, :3]
    poses = None if image_from_tool is None else np.reshape(np.asarray(image_from_tool, float), (-1, 4, 4))
    if poses is None or len(poses) == 0:
        H[:3, 3] = _apply(A, COLIN27_HEAD_CENTRE_MM)
        return Mount(H, "arm centre = the built-in head centre through the landmark fit (no planned poses)")
    reach = rho0_mm - stroke_mm / 2.0
    p, z = poses[:, :3, 3], poses[:, :3, 2]
    c = np.mean(p + reach * z, axis=0)
    H[:3, 3] = c
    to_c = c - p
    dist = np.linalg.norm(to_c, axis=1)
    j4 = rho0_mm - dist
    wrist = np.degrees(np.arccos(np.clip(np.sum(to_c * z, axis=1) / np.maximum(dist, 1e-9), -1.0, 1.0)))
    return Mount(
        H, f"arm centre {reach:g} mm along the coil normals of {len(poses)} planned poses (J4 mid-stroke)",
        j4_mm=[float(x) for x in j4], wrist_deg=[float(x) for x in wrist],
    )


def scalp_above_centre(subject, builtin=None) -> np.ndarray:
    """The scalp point straight above the head centre (the head's own 'up')."""
    from stimnav.robots.models.zorn2012 import COLIN27_HEAD_CENTRE_MM

    A = subject_from_builtin(subject, builtin)
    o = _apply(A, COLIN27_HEAD_CENTRE_MM)
    up = A[:3, :3] @ np.array([0.0, 0.0, 1.0])
    locs, _, _ = subject.skin.ray.intersects_location(o[None], up[None], multiple_hits=True)
    if len(locs) == 0:
        raise ValueError(f"no scalp above the head centre of subject {subject.name!r}; is the skin closed over the vertex?")
    t = (locs - o) @ up
    return locs[np.argmax(t)]


def rcm_on_entry(subject, entry_mm=None, builtin=None) -> Mount:
    from stimnav.robots.models.najafi2009 import MOUNT_DOWN, Najafi2009

    A = subject_from_builtin(subject, builtin)
    R = A[:3, :3] @ MOUNT_DOWN
    if entry_mm is not None:
        e, rule = np.asarray(entry_mm, float), "remote centre on the target's entry point"
    else:
        e, rule = scalp_above_centre(subject, builtin), "remote centre on the scalp above the head centre (no entry point)"
    return Mount(Najafi2009.carriage_placement(e, R), rule)


RULES = {"worn-least-spread": worn_least_spread, "floor-arm-centre": floor_arm_centre, "rcm-on-entry": rcm_on_entry}


def _robot_class(robot):
    from stimnav.robots.models.base import Robot
    from stimnav.robots.models.registry import ROBOTS

    if isinstance(robot, str):
        if robot not in ROBOTS:
            raise ValueError(f"no mounting rule for robot {robot!r}: not a known robot ({', '.join(ROBOTS)})")
        return ROBOTS[robot]
    return robot if isinstance(robot, type) else type(robot) if isinstance(robot, Robot) else robot


def mount_for(robot, subject, *, image_from_tool=None, entry_mm=None, builtin=None, **kw) -> Mount:
    """The base pose of `robot` (a name, a Robot class or instance) on this subject, by the rule
    the robot names (see the module notes for each rule). Inputs the rule does not need are ignored."""
    cls = _robot_class(robot)
    rule = RULES.get(cls.mount_rule)
    if cls.mount_rule and rule is None:
        raise ValueError(f"robot {cls.name!r} names mounting rule {cls.mount_rule!r}; known rules: {', '.join(RULES)}")
    if rule is None:
        T = subject_from_builtin(subject, builtin) @ np.asarray(cls().head_from_robot, float)
        return Mount(T, "the design base pose through the landmark fit (the robot names no mounting rule)", robot=cls.name)
    needs = {"coil_poses": {"image_from_tool": image_from_tool}, "entry_mm": {"entry_mm": entry_mm}}
    args = {k: v for need in cls.mount_needs for k, v in needs[need].items()}
    m = rule(subject, builtin=builtin, **args, **kw)
    m.robot = cls.name
    return m


# --- a plan's inputs: the one path for the app and every headless run ------------------------
def mount_inputs(robot, *, image_from_tool=None, entry_mm=None) -> dict:
    """The keyword inputs of `mount_for` that `robot`'s rule needs (`Robot.mount_needs`), of
    those given: what the app's session and a plan file both hand over."""
    needs = _robot_class(robot).mount_needs
    kw = {}
    if "coil_poses" in needs and image_from_tool is not None and len(image_from_tool):
        kw["image_from_tool"] = np.reshape(np.asarray(image_from_tool, float), (-1, 4, 4))
    if "entry_mm" in needs and entry_mm is not None:
        kw["entry_mm"] = np.asarray(entry_mm, float)
    return kw


def plan_inputs(robot, plan, target: str | None = None) -> dict:
    """What `robot`'s rule needs, from a plan (planning.plan.schema.Plan): "coil_poses" = every
    coil pose of the plan (targets, grid, path); "entry_mm" = the entry of `target` (a name;
    default the plan's first target), or, for a target planned without one, the skin contact
    of its pose (where the tool meets the head)."""
    poses = [p.image_from_tool for p in plan.poses] if plan.tool.type == "coil" else None
    entry = None
    chosen = next((t for t in plan.targets if t.name == target), None) if target else None
    chosen = chosen or (plan.targets[0] if plan.targets else None)
    if chosen is not None:
        entry = chosen.entry_mm
        if entry is None:
            entry = next((p.contact_mm for p in plan.poses if p.target == chosen.name), None)
    return mount_inputs(robot, image_from_tool=poses, entry_mm=entry)


def plan_subject(plan):
    """The subject a plan was made for: its folder when the plan names one, else the built-in
    subject of that name (planning.plan.schema.SubjectRef)."""
    from stimnav.planning.subject.model import load_subject

    ref = plan.subject
    try:
        return load_subject(ref.folder or ref.name)
    except (FileNotFoundError, ValueError) as e:
        where = f"folder {ref.folder}" if ref.folder else f"built-in subject {ref.name!r}"
        raise ValueError(f"the plan's subject ({where}) cannot be loaded: {e}") from None


def mount_for_plan(robot, plan, subject=None, *, target: str | None = None, builtin=None) -> Mount:
    """The base pose of `robot` for a plan, on the plan's subject (read from the plan unless
    given): `mount_for` with the inputs the robot's rule takes from the plan (`plan_inputs`).
    The app (app.controllers.subjects) and `stimnav simulate --plan` both place robots so."""
    subject = subject if subject is not None else plan_subject(plan)
    return mount_for(robot, subject, builtin=builtin, **plan_inputs(robot, plan, target))
