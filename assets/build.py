"""Build the built-in subjects in assets/subjects/ from the source files in assets/source/.

    python -m assets.build            # rebuild every built-in subject

The outputs are committed, so nothing here runs when stimnav starts. Colin27's source files
are unchanged copies from SPM12 (see assets/source/colin27/README.md and NOTICE).
"""

from __future__ import annotations

import gzip
import shutil
import sys
import tempfile
from pathlib import Path

from assets import ASSETS_DIR, SUBJECTS_DIR

SOURCE = ASSETS_DIR / "source"

COLIN27_DESCRIPTION = (
    "Colin 27: MNI single-subject T1 average (Holmes et al. 1998), whole head at 2 mm, "
    "with SPM12's FreeSurfer cortex and BEM skull/scalp meshes; skin extracted by stimnav."
)


def build_colin27(out: Path = SUBJECTS_DIR / "colin27") -> Path:
    from planning.landmarks import LANDMARK_METHOD, find_landmarks
    from planning.subject import load_subject, write_manifest
    from planning.subject_build import build_subject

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
        )
    subject = report.subject
    lm = find_landmarks(subject.skin)
    m = subject.manifest
    m.landmarks = {k: [round(float(x), 3) for x in v] for k, v in lm.items()}
    m.landmark_method = LANDMARK_METHOD
    write_manifest(out, m)
    load_subject(out)  # the folder must load as written
    return out


def main() -> int:
    path = build_colin27()
    size = sum(p.stat().st_size for p in path.rglob("*") if p.is_file())
    print(f"built {path} ({size / 1e6:.1f} MB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
