"""A build's long stages kept for the next build of the same volume: the ANTs registration
(`register`, ~30 s), the Atropos brain (`brain`, ~15 s) and the skin (`skin`, ~3 s), reused when the same
de-identified T1 is built again (a study re-run, a subject rebuilt with other landmarks or
meshes, the same series reached through a zip, a folder or an upload).

Off unless `STIMNAV_BUILD_CACHE` names a folder. The stages are deterministic (ANTs seeded,
one ITK thread: planning.subject.mni), so a result found here is the one the stage would
compute: its key holds every input of the stage (the volume's voxels and affine, the skin or
the inner skull it starts from) and the source of the code that computes it, so a changed
stimnav computes afresh. An entry is written to a private folder and renamed into place (a
killed build leaves no half entry), and a build of an input another build is computing waits
for it (`computing`).
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np
import trimesh

ENV = "STIMNAV_BUILD_CACHE"


def folder() -> Path | None:
    d = os.environ.get(ENV, "").strip()
    return Path(d) if d else None


def _source(*modules) -> bytes:
    return b"".join(Path(m.__file__).read_bytes() for m in modules)


def key(stage: str, code_modules: tuple, *arrays, extra: str = "") -> str:
    h = hashlib.sha256(stage.encode())
    h.update(_source(*code_modules))
    for a in arrays:
        a = np.ascontiguousarray(a)
        h.update(str((a.dtype.str, a.shape)).encode())
        h.update(a.data)
    h.update(extra.encode())
    return h.hexdigest()[:32]


@contextlib.contextmanager
def computing(stage: str, k: str):
    """Held while a stage is looked up and, on a miss, computed: a second build of the same
    input waits for the first and then finds its entry (a killed holder's lock goes with it)."""
    root = folder()
    if root is None:
        yield
        return
    (root / stage).mkdir(parents=True, exist_ok=True)
    with open(root / stage / f".{k}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        yield


def fetch(stage: str, k: str, dest: Path, names: list[str]) -> bool:
    """Copy the entry's files into `dest`; False if there is none (or the cache is off)."""
    root = folder()
    entry = None if root is None else root / stage / k
    if entry is None or not all((entry / n).is_file() for n in names):
        return False
    dest.mkdir(parents=True, exist_ok=True)
    for n in names:
        shutil.copyfile(entry / n, dest / n)
    return True


def store(stage: str, k: str, src: Path, names: list[str]) -> None:
    root = folder()
    if root is None:
        return
    (root / stage).mkdir(parents=True, exist_ok=True)
    entry = root / stage / k
    if entry.exists():
        return
    tmp = Path(tempfile.mkdtemp(prefix=f".{k}-", dir=root / stage))
    try:
        for n in names:
            shutil.copyfile(src / n, tmp / n)
        os.rename(tmp, entry)
    except OSError:  # another build stored it first, or the disk refused: the build goes on
        pass
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def kept_meshes(stage: str, k: str, work: Path, names: list[str], compute) -> tuple[dict[str, trimesh.Trimesh], dict]:
    """A stage that makes meshes (and JSON-able facts): the entry's if there is one, else
    `compute()`'s ((meshes by name, meta)), kept for the next build when the cache is on."""
    name = f"{stage}.npz"
    cached = work / f"{stage}-cache"
    with computing(stage, k):
        if fetch(stage, k, cached, [name]):
            return load_meshes(cached / name, names)
        meshes, meta = compute()
        if folder() is not None:
            cached.mkdir(parents=True, exist_ok=True)
            save_meshes(cached / name, meshes, **meta)
            store(stage, k, cached, [name])
        return meshes, meta


def save_meshes(path: Path, meshes: dict[str, trimesh.Trimesh], **meta) -> None:
    """Meshes exactly (float64 vertices), with JSON-able `meta`."""
    arrays = {f"{n}_{p}": getattr(m, p) for n, m in meshes.items() for p in ("vertices", "faces")}
    np.savez(path, meta=np.array(json.dumps(meta)), **arrays)


def load_meshes(path: Path, names: list[str]) -> tuple[dict[str, trimesh.Trimesh], dict]:
    z = np.load(path)
    meshes = {n: trimesh.Trimesh(z[f"{n}_vertices"], z[f"{n}_faces"], process=False) for n in names}
    return meshes, json.loads(str(z["meta"]))
