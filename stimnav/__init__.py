"""stimnav: image-guided navigation for robotic non-invasive brain stimulation.

The rooms install under this one name: `stimnav.registration` (point and head-shape
registration), `stimnav.planning` (the subject, targets, placement, dose, the plan file and
other navigators' files), `stimnav.robots` (models, control and the supervisor, the simulated
room, stimulation), `stimnav.app` (the browser app and the CLI) and `stimnav.assets` (the
built-in subjects). What a script needs is here at the top, imported on first use so that
`import stimnav` stays cheap::

    import stimnav
    subject = stimnav.load_subject("colin27")
    hand = stimnav.preset_target(subject, "m1-hand")
    dose = stimnav.plan_efield(subject, hand.cortex_mm, stimnav.get_coil("fig8-70"), optimise=True)
"""

from __future__ import annotations

import importlib
from pathlib import Path

# In a source checkout the rooms sit beside this folder (pyproject.toml maps them under
# stimnav.* when installed). Searching the checkout first makes a checkout always run its own
# code, whichever checkout `pip install -e` last pointed the editable finder at.
_checkout = Path(__file__).resolve().parent.parent
if (_checkout / "pyproject.toml").is_file() and (_checkout / "planning" / "__init__.py").is_file():
    __path__.append(str(_checkout))  # noqa: F821 (a package's own __path__)

# public name -> module that defines it
_API = {
    # the subject: a built-in head, a participant's folder, or a build from their MRI
    "Subject": "stimnav.planning.subject.model",
    "load_subject": "stimnav.planning.subject.model",
    "builtin_subjects": "stimnav.planning.subject.model",
    "build_subject": "stimnav.planning.subject.build",
    # named targets: 10-10 positions, MNI points, presets (the hand knob, Beam F3)
    "eeg_target": "stimnav.planning.targets.named",
    "eeg_targets": "stimnav.planning.targets.named",
    "mni_target": "stimnav.planning.targets.named",
    "preset_target": "stimnav.planning.targets.named",
    "read_targets_csv": "stimnav.planning.targets.target",
    # registration: landmarks (Arun/Umeyama) and head shapes on real heads
    "fit_points": "stimnav.registration.points",
    "register_head_shape": "stimnav.registration.headshape",
    # the plan: tool poses per target, reachability, the one plan file
    "build_plan": "stimnav.planning.plan.planner",
    "add_reachability": "stimnav.planning.plan.planner",
    "Plan": "stimnav.planning.plan.schema",
    "load_plan": "stimnav.planning.plan.schema",
    "save_plan": "stimnav.planning.plan.schema",
    # the dose: the coil's E-field, best orientation, %MSO
    "plan_efield": "stimnav.planning.dose.efield",
    "get_coil": "stimnav.planning.dose.coil_models",
    # robots and the simulated room
    "get_robot": "stimnav.robots.models.registry",
    "Room": "stimnav.robots.sim.room",
    # other navigators' files in and out
    "read_file": "stimnav.planning.plan.formats",
    "export_plan": "stimnav.planning.plan.formats",
}

__all__ = sorted(_API)


def __getattr__(name: str):
    if name not in _API:
        raise AttributeError(f"module 'stimnav' has no attribute {name!r}")
    value = getattr(importlib.import_module(_API[name]), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_API))
