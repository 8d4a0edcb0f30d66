"""Skin extraction: the Colin27 T1 (91x109x91, 2 mm) and a 256^3 1 mm synthetic head."""

from __future__ import annotations

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks._timing import fmt  # noqa: E402
from stimnav.planning.subject.phantom import head_phantom  # noqa: E402
from stimnav.planning.subject.skin_from_t1 import extract_skin  # noqa: E402
from stimnav.planning.subject.model import load_subject  # noqa: E402
from stimnav.planning.subject.volume import Volume  # noqa: E402


def timed(volume: Volume, repeats: int) -> tuple[float, int]:
    best, faces = float("inf"), 0
    for _ in range(repeats):
        t = time.perf_counter()
        mesh = extract_skin(volume)
        best = min(best, time.perf_counter() - t)
        faces = len(mesh.faces)
    return best, faces


def main() -> None:
    colin = load_subject("colin27").volume
    t, f = timed(colin, 5)
    print(f"skin extraction, colin27 {colin.shape} 2 mm: {fmt(t)} ({f} faces)")
    ph = head_phantom((256, 256, 256), voxel_mm=1.0)
    t, f = timed(Volume(ph.data, ph.image_from_voxel), 2)
    print(f"skin extraction, synthetic 256^3 1 mm: {fmt(t)} ({f} faces)")


if __name__ == "__main__":
    main()
