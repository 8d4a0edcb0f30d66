"""Landmarks by the conventions labs use, and the 10-10 on them, against the published MNI tables (issue 29).

    python benchmarks/bench_landmark_conventions.py [FOLDER]

For colin27 and fsaverage (MNI space) and the real heads of ../shared/reference/real_heads (built
by `build_subject` into FOLDER, a temporary folder by default; an existing FOLDER/<name>/subject.json
is reused, IXI012 / IXI015 / trio), per convention of planning.subject.landmark_conventions:

- the landmarks placed on the head (carried back to MNI through the head's warp) against the
  convention's published MNI fiducials (mm per landmark);
- the 10-10 positions built on them (planning.targets.eeg, Jurcak 2007 UI), taken to MNI through
  the warp, against SimNIBS's MNI152 UI table (tests/data/eeg1010_ui_mni_simnibs.csv): median
  and max over its 76 positions; for colin27 also with the table's own fiducials.
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.bench_named_targets import published_table, real_heads  # noqa: E402
from stimnav.planning.subject.landmark_conventions import CONVENTIONS, subject_landmarks  # noqa: E402
from stimnav.planning.subject.model import load_subject  # noqa: E402
from stimnav.planning.targets.eeg import eeg_positions  # noqa: E402

NAMES = ("nasion", "inion", "lpa", "rpa")


def eeg_vs_table(s, lm, ref) -> tuple[float, float, str]:
    p = eeg_positions(s.skin, lm).positions
    keys = list(ref)
    d = np.linalg.norm(s.image_to_mni(np.array([p[k] for k in keys])) - np.array([ref[k] for k in keys]), axis=1)
    return float(np.median(d)), float(d.max()), keys[int(np.argmax(d))]


def report(s, ref, fid) -> None:
    print(f"{s.name} (recorded convention: {s.manifest.landmark_convention or 'none'}):")
    if s.name == "colin27":
        same = {"nasion": fid["Nz"], "inion": fid["Iz"], "lpa": fid["LPA"], "rpa": fid["RPA"]}
        med, mx, worst = eeg_vs_table(s, same, ref)
        print(f"  {'table fiducials':>16}: 10-10 median {med:.1f}, max {mx:.1f} mm ({worst})")
    for name, conv in CONVENTIONS.items():
        t = time.perf_counter()
        lm = subject_landmarks(s, name)
        dt = time.perf_counter() - t
        back = s.image_to_mni(np.array([lm[k] for k in NAMES]))
        off = {k: float(np.linalg.norm(b - np.asarray(conv.mni[k]))) for k, b in zip(NAMES, back) if k in conv.mni}
        med, mx, worst = eeg_vs_table(s, lm, ref)
        print(f"  {name:>16}: landmarks from the published ({' '.join(f'{k} {v:.1f}' for k, v in off.items())}) mm; "
              f"10-10 median {med:.1f}, max {mx:.1f} mm ({worst}); placed in {dt:.2f} s")


def main() -> None:
    ref, fid = published_table()
    for name in ("colin27", "fsaverage"):
        report(load_subject(name), ref, fid)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(tmp)
        from stimnav.planning.subject.build import build_subject

        for name, src in real_heads():
            dst = folder / name
            if not (dst / "subject.json").is_file():
                build_subject(src, dst, name=name)
            report(load_subject(dst), ref, fid)


if __name__ == "__main__":
    main()
