"""Reading surfaces in the formats the field uses: GIFTI, FreeSurfer, and whatever trimesh reads."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh


class MeshError(ValueError):
    """A mesh file cannot be used; the message says why."""


FREESURFER_NAMES = ("pial", "white", "inflated", "sphere", "smoothwm", "orig", "mid", "midthickness")


def load_mesh(path: str | Path) -> trimesh.Trimesh:
    """A triangle mesh in world (RAS) mm. FreeSurfer surfaces are shifted from tkRAS to
    scanner RAS with the c_ras their header carries."""
    path = Path(path)
    if not path.exists():
        raise MeshError(f"mesh file not found: {path}")
    if path.is_dir():
        raise MeshError(f"{path} is a folder, not a mesh file")
    name = path.name.lower()
    try:
        if name.endswith(".gii") or name.endswith(".gii.gz"):
            v, f = _read_gifti(path)
        elif _looks_freesurfer(path):
            v, f = _read_freesurfer(path)
        else:
            loaded = trimesh.load(str(path), force="mesh", process=False)
            if not isinstance(loaded, trimesh.Trimesh):
                raise MeshError(f"{path.name} holds no triangle mesh")
            if name.endswith(".stl"):  # STL stores every triangle's corners separately
                loaded.merge_vertices()
            v, f = loaded.vertices, loaded.faces
    except MeshError:
        raise
    except Exception as e:
        raise MeshError(
            f"{path.name} does not parse as a mesh ({type(e).__name__}: {' '.join(str(e).split())[:120]}); "
            "use GIFTI (.gii), a FreeSurfer surface, or STL/PLY/OBJ/OFF"
        ) from None
    v = np.asarray(v, np.float64)
    f = np.asarray(f, np.int64)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) < 4 or f.ndim != 2 or f.shape[1] != 3 or len(f) < 4:
        raise MeshError(f"{path.name} is not a triangle surface ({len(v)} vertices, {len(f)} faces)")
    if not np.all(np.isfinite(v)):
        raise MeshError(f"{path.name} has NaN or infinite vertex coordinates")
    if f.min() < 0 or f.max() >= len(v):
        raise MeshError(f"{path.name} has faces that index missing vertices")
    return trimesh.Trimesh(v, f, process=False)


def _read_gifti(path: Path):
    import nibabel as nib

    g = nib.load(str(path))
    v = g.agg_data("pointset")
    f = g.agg_data("triangle")
    if v is None or f is None or (isinstance(v, tuple) and not v) or (isinstance(f, tuple) and not f):
        raise MeshError(f"{path.name} is GIFTI but has no POINTSET and TRIANGLE arrays (is it a data file?)")
    return v, f


def _looks_freesurfer(path: Path) -> bool:
    if path.suffix.lower() in {".stl", ".ply", ".obj", ".off", ".glb", ".gltf", ".vtk"}:
        return False
    with open(path, "rb") as fh:
        magic = fh.read(3)
    return magic in (b"\xff\xff\xfe", b"\xff\xff\xff") or any(n in path.name for n in FREESURFER_NAMES)


def _read_freesurfer(path: Path):
    import nibabel as nib

    v, f, meta = nib.freesurfer.read_geometry(str(path), read_metadata=True)
    cras = np.asarray(meta.get("cras", np.zeros(3)), float) if meta else np.zeros(3)
    return v + cras, f


def save_mesh(mesh: trimesh.Trimesh, path: str | Path) -> None:
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    mesh.export(str(path))
