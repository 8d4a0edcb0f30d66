"""Surfaces a user already has: a FreeSurfer subject folder or a SimNIBS m2m_* folder.

FreeSurfer: `surf/lh.pial` + `surf/rh.pial` (tkRAS, shifted to scanner RAS by the c_ras in
their headers) are the brain; `bem/inner_skull.surf` / `bem/outer_skull.surf` (from
mri_watershed / mne watershed_bem) the skull when present. SimNIBS: `surfaces/lh.pial.gii` +
`surfaces/rh.pial.gii` (charm) or `gm.stl` (headreco) are the brain; `csf.stl` / `bone.stl`
(headreco's CSF and bone compartments) the inner and outer skull when present.
"""

from __future__ import annotations

from pathlib import Path

import trimesh

from stimnav.planning.subject.meshio import MeshError, load_mesh
from stimnav.planning.subject.model import SubjectError


def _first(folder: Path, *candidates: str) -> Path | None:
    for c in candidates:
        if (folder / c).is_file():
            return folder / c
    return None


def _load(path: Path) -> trimesh.Trimesh:
    try:
        return load_mesh(path)
    except MeshError as e:
        raise SubjectError(str(e)) from None


def external_surfaces(freesurfer: str | Path | None = None, m2m: str | Path | None = None) -> tuple[dict[str, trimesh.Trimesh], str]:
    """{role: mesh} (image mm) and a one-line provenance; only the roles the folder has."""
    if freesurfer and m2m:
        raise SubjectError("give --freesurfer or --m2m, not both")
    kind, folder = ("FreeSurfer", freesurfer) if freesurfer else ("SimNIBS m2m", m2m)
    folder = Path(folder)
    if not folder.is_dir():
        raise SubjectError(f"{kind} folder not found: {folder}")
    out: dict[str, trimesh.Trimesh] = {}
    if freesurfer:
        hemis = [_first(folder, f"surf/{h}.pial", f"surf/{h}.pial.T1") for h in ("lh", "rh")]
        if None in hemis:
            raise SubjectError(f"{folder} has no surf/lh.pial and surf/rh.pial: is it a FreeSurfer subject folder (recon-all done)?")
        inner = _first(folder, "bem/inner_skull.surf", "bem/watershed/inner_skull.surf")
        outer = _first(folder, "bem/outer_skull.surf", "bem/watershed/outer_skull.surf")
    else:
        hemis = [_first(folder, f"surfaces/{h}.pial.gii") for h in ("lh", "rh")]
        if None in hemis:
            gm = _first(folder, "gm.stl")
            if gm is None:
                raise SubjectError(
                    f"{folder} has neither surfaces/lh.pial.gii + rh.pial.gii (charm) nor gm.stl (headreco): is it a SimNIBS m2m_* folder?"
                )
            hemis = [gm]
        inner = _first(folder, "csf.stl")
        outer = _first(folder, "bone.stl")
    parts = [_load(p) for p in hemis]
    brain = trimesh.util.concatenate(parts) if len(parts) > 1 else parts[0]
    out["brain"] = brain
    if inner is not None:
        out["inner_skull"] = _load(inner)
    if outer is not None:
        out["outer_skull"] = _load(outer)
    used = ", ".join(str(p.relative_to(folder)) for p in [*hemis, inner, outer] if p is not None)
    return out, f"{kind} surfaces ({used})"
