"""`subject build` end to end: the 1 mm Siemens MPRAGE DICOM series (176 x 256 x 256, whole head)
to a ready subject (skin, own brain, skull, landmarks, MNI warp). Per stage: wall seconds and CPU
seconds of this process (ANTs' threads included), so a machine shared with other work still
shows what the pipeline itself costs. Run once: `python benchmarks/bench_subject_build.py`."""

from __future__ import annotations

import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from stimnav.planning.subject.build import build_subject  # noqa: E402

DICOM = Path(__file__).resolve().parents[2] / "shared" / "reference" / "real_heads" / "trio_mprage_dicom"


def main() -> None:
    src = Path(sys.argv[1]) if len(sys.argv) > 1 else DICOM
    if not src.exists():
        src = Path("/work/shared/reference/real_heads/trio_mprage_dicom")
    with tempfile.TemporaryDirectory() as tmp:
        t0, c0 = time.perf_counter(), time.process_time()
        load0 = os.getloadavg()[0]
        r = build_subject(src, Path(tmp) / "subject")
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        print(f"subject build, DICOM {r.subject.volume.shape} 1 mm, {os.cpu_count()} cores, load average {load0:.1f}")
        for stage, s in r.seconds.items():
            print(f"  {stage:<10} {s:7.1f} s wall  {r.cpu_seconds.get(stage, 0.0):7.1f} s CPU")
        print(f"  {'total':<10} {wall:7.1f} s wall  {cpu:7.1f} s CPU  (target <= 60 s)")
        for role in ("skin", "brain", "brain_full", "inner_skull", "outer_skull"):
            m = r.subject.mesh(role)
            print(f"  {role:<12} {len(m.faces):>7} faces  watertight {m.is_watertight}")


if __name__ == "__main__":
    main()
