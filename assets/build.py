"""Build the built-in subjects in assets/subjects/ from the source files in assets/source/.

    python -m stimnav.assets.build            # rebuild every built-in subject

The outputs are committed, so nothing here runs when stimnav starts. Colin27's source files
are unchanged copies from SPM12 (see assets/source/colin27/README.md and NOTICE).
"""

from __future__ import annotations

import gzip
import shutil
import sys
import tempfile
from pathlib import Path

from stimnav.assets import ASSETS_DIR, SUBJECTS_DIR

SOURCE = ASSETS_DIR / "source"

COLIN27_DESCRIPTION = (
    "Colin 27: MNI single-subject T1 average (Holmes et al. 1998), whole head at 2 mm, "
    "with SPM12's FreeSurfer cortex and BEM skull/scalp meshes; skin extracted by stimnav."
)


def build_colin27(out: Path = SUBJECTS_DIR / "colin27") -> Path:
    from stimnav.planning.subject.model import load_subject, write_manifest
    from stimnav.planning.subject.build import build_subject

    src = SOURCE / "colin27"
    if out.exists():
        shutil.rmtree(out)
    with tempfile.TemporaryDirectory() as tmp:
        t1 = Path(tmp) / "T1.nii.gz"
        with open(src / "single_subj_T1.nii", "rb") as fi, gzip.GzipFile(t1, "wb", mtime=0) as fo:
            shutil.copyfileobj(fi, fo)
        report = build_subject(
            t1,
            out,
            name="colin27",
            description=COLIN27_DESCRIPTION,
            meshes={
                "cortex": src / "cortex_20484.surf.gii",
                "outer_skull": src / "oskull_2562.surf.gii",
                "inner_skull": src / "iskull_2562.surf.gii",
                "scalp_bem": src / "scalp_2562.surf.gii",
            },
            notice=ASSETS_DIR / "NOTICE-colin27.txt",
            segment=False,  # Colin 27 is the template: its surfaces are SPM's, its frame MNI
        )
    subject = report.subject
    set_convention_landmarks(subject)
    write_manifest(out, subject.manifest)
    load_subject(out)  # the folder must load as written
    return out


FSAVERAGE_DESCRIPTION = (
    "fsaverage: FreeSurfer's average head (MNE's fsaverage-head, upsampled), its inner skull (MNE) with an "
    "outer skull grown 6 mm from it, and fsaverage5 pial cortex (nilearn), mapped MNI305 -> MNI152, over "
    "the skull-stripped MNI152 2009a T1 (nilearn)."
)


def build_fsaverage(out: Path = SUBJECTS_DIR / "fsaverage") -> Path:
    """Read from the mne and nilearn wheels (build-time only: `pip install mne nilearn`)."""
    import mne
    import nibabel as nib
    import numpy as np
    import trimesh

    from stimnav.planning.subject.landmarks import FSAVERAGE_FIDUCIALS_MNI305, MNI152_FROM_MNI305, find_landmarks
    from stimnav.planning.subject.meshio import save_mesh
    from stimnav.planning.subject.model import SubjectManifest, load_subject, write_manifest

    mne_dir = Path(mne.__file__).parent / "data" / "fsaverage"
    nl_dir = Path(__import__("nilearn").__file__).parent / "datasets" / "data"
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)

    def to_mni152(v):
        return v @ MNI152_FROM_MNI305[:3, :3].T + MNI152_FROM_MNI305[:3, 3]

    head = mne.read_bem_surfaces(str(mne_dir / "fsaverage-head.fif"), verbose="error")[0]
    skin = trimesh.Trimesh(to_mni152(head["rr"] * 1000.0), head["tris"], process=True)
    # 4k faces are too coarse for a coil-sized tangent patch: one Loop subdivision (~16k).
    v, f = trimesh.remesh.subdivide_loop(skin.vertices, skin.faces, iterations=1)
    skin = trimesh.Trimesh(v, f, process=True)
    if skin.volume < 0:
        skin.invert()
    save_mesh(skin, out / "skin.ply")
    hemis = [nib.load(str(nl_dir / "fsaverage5" / f"pial_{h}.gii.gz")) for h in ("left", "right")]
    parts = [trimesh.Trimesh(to_mni152(g.agg_data("pointset")), g.agg_data("triangle"), process=False) for g in hemis]
    save_mesh(trimesh.util.concatenate(parts), out / "cortex.ply")
    # the skull for the boundary-element E-field: MNE's fsaverage inner skull, an outer one grown from it
    from stimnav.planning.subject.skin_from_t1 import decimate

    ib = mne.read_bem_surfaces(str(mne_dir / "fsaverage-inner_skull-bem.fif"), verbose="error")[0]
    inner = trimesh.Trimesh(to_mni152(ib["rr"] * 1000.0), ib["tris"], process=True)
    if inner.volume < 0:
        inner.invert()
    inner = decimate(inner, 5120)  # Colin 27's inner skull's resolution; the BEM decimates further
    save_mesh(inner, out / "inner_skull.ply")
    save_mesh(fsaverage_skull(inner, skin), out / "outer_skull.ply")
    shutil.copyfile(nl_dir / "mni_icbm152_t1_tal_nlin_sym_09a_converted.nii.gz", out / "T1.nii.gz")
    shutil.copyfile(ASSETS_DIR / "NOTICE-fsaverage.txt", out / "NOTICE-fsaverage.txt")

    found = find_landmarks(skin)
    lm = {}
    for name in ("nasion", "lpa", "rpa"):
        p = to_mni152(FSAVERAGE_FIDUCIALS_MNI305[name])
        lm[name] = skin.nearest.on_surface([p])[0][0]
    lm["inion"], lm["vertex"] = found["inion"], found["vertex"]
    manifest = SubjectManifest(
        name="fsaverage",
        description=FSAVERAGE_DESCRIPTION,
        volume="T1.nii.gz",
        meshes={"skin": "skin.ply", "cortex": "cortex.ply", "outer_skull": "outer_skull.ply", "inner_skull": "inner_skull.ply"},
        landmarks={k: [round(float(x), 3) for x in np.asarray(p)] for k, p in lm.items()},
        landmark_method=(
            "nasion, lpa, rpa: MNE's fsaverage fiducials mapped MNI305 -> MNI152 and moved to the "
            "nearest skin point; inion and vertex as for colin27 (planning.subject.landmarks.find_landmarks)."
        ),
        notice="NOTICE-fsaverage.txt",
    )
    write_manifest(out, manifest)
    subject = load_subject(out)
    set_convention_landmarks(subject)
    write_manifest(out, subject.manifest)
    load_subject(out)
    return out


FSAVERAGE_SKULL_MM = 6.0  # outer skull this far outside the inner skull (a typical adult vault: 5-7 mm)
FSAVERAGE_SCALP_MM = 3.0  # ... and at least this far under the skin


def fsaverage_skull(inner: "trimesh.Trimesh", skin: "trimesh.Trimesh") -> "trimesh.Trimesh":
    """fsaverage's outer skull, which MNE's wheel does not ship (it has the inner skull): the inner
    skull grown FSAVERAGE_SKULL_MM, kept FSAVERAGE_SCALP_MM under the skin (exact distance
    transforms on a 1 mm grid, marching cubes, smoothed, 5120 triangles). A uniform-thickness
    model, not a segmented bone: docs/dose.md says so where its field is shown."""
    import numpy as np
    import trimesh
    from scipy import ndimage
    from skimage.measure import marching_cubes

    from stimnav.planning.dose.bem_envelope import _filled
    from stimnav.planning.subject.skin_from_t1 import decimate

    h = 1.0
    lo = np.asarray(skin.vertices).min(0) - 4.0
    shape = tuple(int(x) for x in np.ceil((np.asarray(skin.vertices).max(0) + 4.0 - lo) / h) + 1)
    grown = ndimage.distance_transform_edt(~_filled(inner, lo, shape, h), sampling=h) <= FSAVERAGE_SKULL_MM
    under_skin = ndimage.distance_transform_edt(_filled(skin, lo, shape, h, strict=True), sampling=h) >= FSAVERAGE_SCALP_MM
    solid = ndimage.binary_fill_holes(grown & under_skin)
    lab, k = ndimage.label(solid)
    if k > 1:
        solid = lab == (1 + int(np.argmax(ndimage.sum(solid, lab, range(1, k + 1)))))
    v, f, _, _ = marching_cubes(np.pad(ndimage.gaussian_filter(solid.astype(np.float32), 0.7), 1), 0.5, spacing=(h, h, h))
    m = trimesh.Trimesh(v - h + lo, f, process=True)
    trimesh.repair.fix_winding(m)
    if m.volume < 0:
        m.invert()
    trimesh.smoothing.filter_taubin(m, iterations=10)
    m = decimate(m, 5120)
    if m.volume < 0:
        m.invert()
    return m


def set_convention_landmarks(subject, name: str = "jurcak2007") -> None:
    """A built-in (MNI-space) subject's nasion, inion, lpa, rpa by a published convention, on its skin;
    the vertex is the highest skin point."""
    from stimnav.planning.subject.landmark_conventions import convention, method_text, place_landmarks

    conv = convention(name)
    lm = place_landmarks(subject.skin, conv)
    m = subject.manifest
    m.landmarks.update({k: [round(float(x), 3) for x in v] for k, v in lm.items()})
    m.landmark_convention = conv.name
    m.landmark_method = method_text(conv) + " vertex: the highest skin point."


def main() -> int:
    builders = [build_colin27]
    try:
        import mne  # noqa: F401
        import nilearn  # noqa: F401

        builders.append(build_fsaverage)
    except ImportError:
        print("skipping fsaverage: `pip install mne nilearn` to build it", file=sys.stderr)
    for build in builders:
        path = build()
        size = sum(p.stat().st_size for p in path.rglob("*") if p.is_file())
        print(f"built {path} ({size / 1e6:.1f} MB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
