"""Making a subject folder from a user's T1: skin, the subject's own brain, skull, landmarks and
the MNI mapping, each stage timed.

Stages: read (NIfTI / .mgz / DICOM -> a de-identified volume), skin, register (Colin 27 ->
subject, ANTs affine + SyN: planning.subject.mni), brain (Atropos inside the carried-over inner skull,
GM/CSF surface: planning.subject.brain; or a FreeSurfer / SimNIBS folder's surfaces), skull (Colin's
inner and outer skull carried over by the warp), landmarks (planning.subject.landmarks), write.
Everything is computed in a temporary folder first; the subject folder is only written when
every stage succeeded, so a bad input leaves nothing behind.
"""

from __future__ import annotations

import shutil
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from stimnav.planning.subject.build_folder import new_build_folder, private_temp, sweep_dead_builds
from stimnav.planning.subject.landmarks import read_landmarks
from stimnav.planning.subject.meshio import MeshError, load_mesh, save_mesh
from stimnav.planning.targets.named import landmark_warnings
from stimnav.planning.subject.skin_from_t1 import SkinOptions
from stimnav.planning.subject.model import MANIFEST, Subject, SubjectError, SubjectManifest, load_subject, write_manifest
from stimnav.planning.subject.volume import VolumeError

Progress = Callable[[str, float, "float | None"], None]

# Nominal seconds per stage for a 1 mm whole head on 2 cores: the weights of the progress bar
# and of the time-left estimate (rescaled by how fast the finished stages actually ran).
STAGE_SECONDS = {"read": 1.0, "skin": 5.0, "register": 14.0, "brain": 14.0, "skull": 1.0, "landmarks": 2.0, "write": 3.0}
TEMPLATE = "colin27"


@dataclass
class BuildReport:
    subject: Subject
    made: list[str] = field(default_factory=list)
    seconds: dict[str, float] = field(default_factory=dict)
    cpu_seconds: dict[str, float] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)  # e.g. found landmarks no adult head has


class _Stages:
    """Times each stage and reports progress; a ticker thread keeps the bar moving inside the
    long ANTs calls (the callback is then called from that thread, never concurrently)."""

    def __init__(self, progress: Progress | None, stages: list[str]):
        self.progress = progress
        self.weights = {s: STAGE_SECONDS.get(s, 1.0) for s in stages}
        self.total = sum(self.weights.values())
        self.done_weight = 0.0
        self.seconds: dict[str, float] = {}
        self.cpu: dict[str, float] = {}
        self.t_start = time.perf_counter()
        self._lock = threading.Lock()
        self._current: tuple[str, float] | None = None
        self._stop = threading.Event()
        self._ticker = None
        if progress is not None:
            self._ticker = threading.Thread(target=self._tick, daemon=True, name="subject-build-progress")
            self._ticker.start()

    def _emit(self, stage: str, within: float) -> None:
        if self.progress is None:
            return
        frac = (self.done_weight + within * self.weights.get(stage, 0.0)) / self.total
        elapsed = time.perf_counter() - self.t_start
        left = None
        if frac > 0.02:
            left = max(0.0, elapsed * (1.0 - frac) / frac)
        with self._lock:
            self.progress(stage, float(min(1.0, frac)), left)

    def _tick(self) -> None:
        while not self._stop.wait(1.0):
            cur = self._current
            if cur is None:
                continue
            stage, t0 = cur
            nominal = self.weights.get(stage, 1.0)
            # Approach 95 % of the stage asymptotically: never claims done before it is.
            within = 0.95 * (1.0 - np.exp(-(time.perf_counter() - t0) / nominal))
            self._emit(stage, within)

    def run(self, stage: str, fn, *args, **kwargs):
        self._emit(stage, 0.0)
        t0, c0 = time.perf_counter(), time.process_time()
        self._current = (stage, t0)
        try:
            return fn(*args, **kwargs)
        finally:
            self._current = None
            self.seconds[stage] = time.perf_counter() - t0
            self.cpu[stage] = time.process_time() - c0
            self.done_weight += self.weights.get(stage, 0.0)

    def finish(self) -> None:
        self._stop.set()
        if self._ticker is not None:
            self._ticker.join(timeout=2.0)
        if self.progress is not None:
            with self._lock:
                self.progress("done", 1.0, 0.0)

    def abort(self) -> None:
        self._stop.set()


def build_subject(
    input: str | Path,
    out: str | Path,
    *,
    name: str | None = None,
    freesurfer: str | Path | None = None,
    m2m: str | Path | None = None,
    series: int | None = None,
    overwrite: bool = False,
    progress: Progress | None = None,
    work: str | Path | None = None,
    meshes: dict[str, str | Path] | None = None,
    landmarks: str | Path | dict[str, np.ndarray] | None = None,
    landmark_method: str = "",
    description: str = "",
    notice: str | Path | None = None,
    skin_options: SkinOptions | None = None,
    segment: bool = True,
    landmark_convention: str = "jurcak2007",
) -> BuildReport:
    """Write a subject folder at `out` from a whole-head T1 (NIfTI, .mgz, DICOM folder or .zip).

    With `segment` (the default) the subject gets its own brain surface (`brain`, decimated for
    the browser, and `brain_full` for picking), inner/outer skull, landmarks and the MNI warp.
    `freesurfer`/`m2m` folders, or `meshes` by role, supply surfaces instead of segmenting;
    `landmarks` (file or dict) instead of finding them. `segment=False` makes the skin only
    (plus what is given), as the built-in assets are made.

    Every temporary file goes into one private build folder (planning.subject.build_folder): `work`,
    made and removed by the caller (the app's upload lives there too), or else one made here,
    after removing those killed builds left behind, and removed when the build ends or fails.
    """
    out = Path(out)
    if (out / MANIFEST).exists() and not overwrite:
        raise SubjectError(f"{out} already holds a subject; choose another --out folder (nothing was changed)")
    if out.exists() and not out.is_dir():
        raise SubjectError(f"--out {out} is a file; give a folder")
    from stimnav.planning.subject.landmark_conventions import ConventionError, convention

    try:
        convention(landmark_convention)  # before any long work
    except ConventionError as e:
        raise SubjectError(str(e)) from None
    stages = ["read", "skin"] + (["register", "brain", "skull", "landmarks"] if segment else []) + ["write"]
    st = _Stages(progress, stages)
    own = work is None
    out_existed = out.exists()
    if own:
        sweep_dead_builds()
        folder = new_build_folder()
    else:
        folder = Path(work)
    try:
        with private_temp(folder):
            stage = folder / "work"
            stage.mkdir(exist_ok=True)
            report = _build(input, out, stage, st, name, freesurfer, m2m, series, meshes, landmarks, landmark_method,
                            description, notice, skin_options, segment, landmark_convention)
    except BaseException:
        st.abort()
        if not out_existed and out.exists() and not (out / MANIFEST).is_file():
            shutil.rmtree(out, ignore_errors=True)  # no half subject folder (only one this build made)
        raise
    finally:
        shutil.rmtree(folder if own else folder / "work", ignore_errors=True)
        if not own:
            shutil.rmtree(folder / "tmp", ignore_errors=True)
    st.finish()
    return report


def _register(volume, skin, template, folder: Path):
    """ANTs affine + SyN of the template to this T1, started from the template's skin fitted to this
    skin and first fitted inside the template's inner skull: heads lie up to ~30 deg pitched in the
    scanner, and from ANTs' centre-of-mass start the whole-head affine stopped 10-15 deg short on
    the IXI heads (the nasion on the nose)."""
    from importlib.metadata import version

    from stimnav.planning.subject.mni import register_template
    from stimnav.planning.subject.skin_fit import fit_skin_similarity

    from stimnav.planning.subject import build_cache, mni, skin_fit
    from stimnav.planning.subject.mni import MniWarp

    names = list(MniWarp(folder).files().values())
    # ANTs' version from its metadata: importing ANTsPy (~2 s, its matplotlib, scikit-learn and
    # statsmodels) only when the registration is computed, not for a build the cache answers
    k = build_cache.key("register", (mni, skin_fit, sys.modules[__name__]), volume.data, volume.image_from_voxel,
                        np.asarray(skin.vertices), np.asarray(skin.faces),
                        extra=f"{TEMPLATE} {version('antspyx')} {mni.RegistrationOptions()}")
    with build_cache.computing("register", k):
        if build_cache.fetch("register", k, folder, names):
            return MniWarp(folder)
        skin_from_template, _ = fit_skin_similarity(template.skin, skin)
        warp = register_template(volume, template.volume, folder, initial_mni_from_image=np.linalg.inv(skin_from_template),
                                 template_brain=template.mesh("inner_skull"))
        build_cache.store("register", k, folder, names)
        return warp


def _extract_skin(volume, options, work: Path):
    """planning.subject.skin_from_t1.extract_skin, kept in the build cache: the same T1 reached
    through a zip, a folder, an upload or a study re-run has the same skin (and so the same keys
    for the stages that start from it)."""
    from importlib.metadata import version

    from stimnav.planning.subject import build_cache, skin_from_t1

    libs = " ".join(f"{m} {version(m)}" for m in ("fast-simplification", "scikit-image", "trimesh", "scipy"))
    k = build_cache.key("skin", (skin_from_t1,), volume.data, volume.image_from_voxel,
                        extra=f"{options or skin_from_t1.SkinOptions()!r} {libs}")
    meshes, _ = build_cache.kept_meshes("skin", k, work, ["skin"], lambda: ({"skin": skin_from_t1.extract_skin(volume, options)}, {}))
    return meshes["skin"]


def _segment_brain(volume, inner_skull, work: Path):
    """planning.subject.brain.segment_brain, kept in the build cache (planning.subject.build_cache)."""
    from stimnav.planning.subject import brain, build_cache

    k = build_cache.key("brain", (brain,), volume.data, volume.image_from_voxel, np.asarray(inner_skull.vertices),
                        np.asarray(inner_skull.faces), extra=repr(brain.BrainOptions()))

    def segment():
        res = brain.segment_brain(volume, inner_skull)
        return ({"full": res.full, "display": res.display},
                {"work_from_voxel": np.asarray(res.work_from_voxel).tolist(), "classes_mean": [float(x) for x in res.classes_mean]})

    meshes, meta = build_cache.kept_meshes("brain", k, work, ["full", "display"], segment)
    return brain.BrainResult(full=meshes["full"], display=meshes["display"], work_from_voxel=np.asarray(meta["work_from_voxel"]),
                             classes_mean=meta["classes_mean"])


def _build(input, out, work, st, name, freesurfer, m2m, series, meshes, landmarks, landmark_method, description,
           notice, skin_options, segment, landmark_convention="jurcak2007") -> BuildReport:
    found_landmarks = False  # found here (checked for plausibility), not given by the user
    convention_name = ""  # the convention of landmarks found here (a file's are the user's)
    from stimnav.planning.subject.t1_input import read_t1, write_clean_volume

    # Read and check everything the user gave before any long work.
    t1 = st.run("read", read_t1, input, work, series)
    extra: dict = {}
    try:
        extra = {role: load_mesh(p) for role, p in (meshes or {}).items()}
    except MeshError as e:
        raise SubjectError(str(e)) from None
    surfaces_from = ""
    if freesurfer or m2m:
        from stimnav.planning.subject.external_surfaces import external_surfaces

        given, surfaces_from = external_surfaces(freesurfer, m2m)
        extra = {**given, **extra}
    if "cortex" in extra and "brain" not in extra:
        extra["brain"] = extra.pop("cortex")
    if isinstance(landmarks, (str, Path)):
        lm = read_landmarks(landmarks)
        landmark_method = landmark_method or f"read from {Path(landmarks).name}"
    else:
        lm = {k: np.asarray(v, float) for k, v in (landmarks or {}).items()}

    try:
        skin = st.run("skin", _extract_skin, t1.volume, skin_options, work)
    except VolumeError as e:
        raise SubjectError(f"{Path(input).name}: {e}") from None

    stage_dir = work / "subject"
    stage_dir.mkdir()
    files: dict[str, str] = {}
    made_meshes = {"skin": skin}
    warp = None
    mni_from_image = None
    brain_note = ""
    if segment:
        from stimnav.assets import SUBJECTS_DIR

        template = load_subject(SUBJECTS_DIR / TEMPLATE)
        warp = st.run("register", _register, t1.volume, skin, template, stage_dir)
        mni_from_image = warp.mni_from_image()

        def carried(role: str):
            m = template.mesh(role).copy()
            m.vertices = warp.mni_to_image(np.asarray(m.vertices))
            return m

        def skull():
            return {r: extra[r] if r in extra else carried(r) for r in ("inner_skull", "outer_skull")}

        skulls = st.run("skull", skull)
        if "brain" in extra:
            brain_mesh = extra.pop("brain")
            made_meshes["brain"] = brain_mesh
            brain_note = surfaces_from or "brain surface given by the user"
            st.seconds["brain"] = 0.0
        else:
            from stimnav.planning.subject.brain import BrainError

            try:
                res = st.run("brain", _segment_brain, t1.volume, skulls["inner_skull"], work)
            except BrainError as e:
                raise SubjectError(f"{Path(input).name}: {e}") from None
            made_meshes["brain"] = res.display
            made_meshes["brain_full"] = res.full
            brain_note = "brain: GM/CSF surface segmented from this T1 (ANTs Atropos inside Colin 27's inner skull carried over by affine + SyN)"
        made_meshes.update(skulls)
        for r in ("inner_skull", "outer_skull"):
            extra.pop(r, None)
        if not lm:
            from stimnav.planning.subject.landmark_conventions import convention, method_text, place_landmarks

            conv = convention(landmark_convention)
            vertex = template.landmarks.get("vertex")  # Colin 27's (MNI space): the prior of the vertex
            lm = st.run("landmarks", place_landmarks, skin, conv, warp.mni_to_image, warp.mni_from_image(), vertex)
            landmark_method = method_text(conv)
            convention_name = conv.name
            found_landmarks = True
    made_meshes.update(extra)

    def write():
        made = []
        vol_name = "T1.nii.gz"
        write_clean_volume(t1.volume, stage_dir / vol_name)
        made.append(vol_name)
        for role, mesh in made_meshes.items():
            fname = f"{role}.ply"
            save_mesh(mesh, stage_dir / fname)
            files[role] = fname
            made.append(fname)
        if warp is not None:
            made.extend(warp.files().values())
        notice_name = None
        if notice:
            notice_name = Path(notice).name
            shutil.copyfile(notice, stage_dir / notice_name)
            made.append(notice_name)
        source = {"format": t1.format, "orientation": t1.orientation}
        if t1.series:
            source["series"] = t1.series
        desc = description or "; ".join(x for x in (f"built by stimnav from a {t1.format} T1", brain_note) if x)
        manifest = SubjectManifest(
            name=name or out.name,
            description=desc,
            volume=vol_name,
            meshes=files,
            landmarks={k: [round(float(x), 3) for x in v] for k, v in lm.items()},
            landmark_method=landmark_method,
            landmark_convention=convention_name,
            mni_from_image=None if mni_from_image is None else np.round(mni_from_image, 9).tolist(),
            mni_warp=None if warp is None else warp.files(),
            source=source,
            notice=notice_name,
        )
        # Files first, manifest last: a folder without a manifest is not a subject.
        out.mkdir(parents=True, exist_ok=True)
        for f in made:
            shutil.move(str(stage_dir / f), str(out / f))
        write_manifest(out, manifest)
        made.append(MANIFEST)
        return made

    made = st.run("write", write)
    subject = load_subject(out)
    warnings = landmark_warnings(subject) if found_landmarks else []
    return BuildReport(subject=subject, made=made, seconds=dict(st.seconds), cpu_seconds=dict(st.cpu), warnings=warnings)
