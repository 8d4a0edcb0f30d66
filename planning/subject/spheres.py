"""`spheres`: the built-in verification head, four concentric spherical shells.

Inside a spherically symmetric conductor the coil's E-field has a closed form that depends on
no conductivity (planning.dose.sphere), so any head model of these shells must reproduce it:
the boundary-element model is checked against it here (tests, benchmarks/bench_bem.py).

Radii (mm, centre at the origin): scalp 94, outer skull 88, inner skull 82, brain 80 (so a
2 mm CSF layer), and the cortex the field is read on at 75 mm. The surfaces are icospheres,
generated on first use into the user's cache (no data files in the package).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import trimesh

NAME = "spheres"
RADII_MM = {"scalp": 94.0, "outer_skull": 88.0, "inner_skull": 82.0, "brain": 80.0, "cortex": 75.0}
# icosphere subdivisions: 5 for the skin the coil is placed on (2 mm edges), 4 for the BEM scalp
# (bem_head.FACES' 5120), 3 for the inner shells (1280 faces), 4 for the read-out cortex
SUBDIVISIONS = {"skin": 5, "scalp_bem": 4, "outer_skull": 3, "inner_skull": 3, "brain": 3, "cortex": 4}
VERSION = 1


def spheres_folder() -> Path:
    """The subject folder (made once, in $XDG_CACHE_HOME/stimnav/subjects)."""
    from stimnav.planning.subject.model import MANIFEST, SubjectManifest, write_manifest

    base = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "stimnav" / "subjects"
    folder = base / f"{NAME}-v{VERSION}"
    if (folder / MANIFEST).is_file():
        return folder
    folder.mkdir(parents=True, exist_ok=True)
    meshes = {}
    for role, sub in SUBDIVISIONS.items():
        r = RADII_MM["scalp" if role in ("skin", "scalp_bem") else role]
        trimesh.creation.icosphere(sub, r).export(folder / f"{role}.ply")
        meshes[role] = f"{role}.ply"
    R = RADII_MM["scalp"]
    landmarks = {"nasion": [0.0, R, 0.0], "inion": [0.0, -R, 0.0], "lpa": [-R, 0.0, 0.0], "rpa": [R, 0.0, 0.0],
                 "vertex": [0.0, 0.0, R]}
    write_manifest(folder, SubjectManifest(
        name=NAME,
        description="verification head: concentric spheres, scalp 94 / outer skull 88 / inner skull 82 / brain 80 mm, "
                    "cortex read out at 75 mm (the BEM must equal the sphere's closed form here)",
        meshes=meshes, landmarks=landmarks, landmark_method="on the scalp sphere's axes"))
    return folder


__all__ = ["NAME", "RADII_MM", "spheres_folder"]
