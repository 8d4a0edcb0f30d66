"""Issue 29, point 6, measured: `stimnav batch` on the real heads with 2 worker processes,
against the sum of the same participants run one at a time.

The study: every real head of ../shared/reference/real_heads (IXI012, IXI015: NIfTI; the Trio
MPRAGE: a DICOM folder), each with the targets C3|F3|m1-hand (fig8-70), plus a participant
whose T1 is cut short. First each participant alone, one after another, in this process
(planning.study.participant.run_participant, the job batch hands to Dask: build, targets,
dose): the sum of single runs. Then `stimnav batch study.csv --out DIR --workers 2 --json` as a
user runs it (a fresh output folder: everything is built again), and the same command again
(all finished: nothing to do). Prints the figures and writes them to out.json when given.
Run: python -m benchmarks.bench_batch [out.json]
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
REAL = ROOT.parent / "shared" / "reference" / "real_heads"
TARGETS = "C3|F3|m1-hand"


def study_file(folder: Path) -> Path:
    heads = [(t1.name.split("_")[0], t1) for t1 in sorted((REAL / "ixi").glob("*_T1.nii.gz"))]
    heads.append(("trio", REAL / "trio_mprage_dicom"))
    broken = folder / "broken_T1.nii.gz"
    broken.write_bytes(heads[0][1].read_bytes()[:20000])  # a copy cut short
    rows = [f"{pid},{t1},{TARGETS}" for pid, t1 in heads] + [f"broken,{broken},C3"]
    p = folder / "study.csv"
    p.write_text("id,mri,targets\n" + "\n".join(rows) + "\n")
    return p


def batch(study: Path, out: Path, workers: int) -> tuple[dict, float, str]:
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "-m", "stimnav", "batch", str(study), "--out", str(out), "--workers", str(workers),
                        "--json"], cwd=ROOT, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if p.returncode not in (0, 1):
        raise SystemExit(f"batch failed ({p.returncode}): {p.stderr}")
    return json.loads(p.stdout), wall, p.stderr


def main(argv: list[str]) -> int:
    from stimnav.planning.study.participant import run_participant
    from stimnav.planning.study.study_file import read_study

    load_before = os.getloadavg()[0]  # the machine may be shared: say how busy it was
    with tempfile.TemporaryDirectory(prefix="bench-batch-") as tmp:
        tmp = Path(tmp)
        study = study_file(tmp)
        single: dict[str, float] = {}
        for p in read_study(study).participants:  # one at a time, nothing else running beside it
            t0 = time.perf_counter()
            rec = run_participant(p, tmp / "single")
            single[p.id] = time.perf_counter() - t0
            print(f"alone: {p.id:<16} {rec['status']:<6} {single[p.id]:6.1f} s", flush=True)
        summary, wall, progress = batch(study, tmp / "batch", 2)
        print(progress, end="")
        again, wall_again, progress_again = batch(study, tmp / "batch", 2)
        finished = {p.id for p in read_study(study).participants} - {"broken"}
        rows = json.loads((tmp / "batch" / "results.json").read_text())["rows"]
    total = sum(single.values())
    res = {
        "participants": len(single),
        "single_seconds": single,
        "sum_of_single_seconds": total,
        "batch_2_workers_wall_seconds": wall,
        "batch_summary": summary,
        "speedup": total / wall,
        "rerun_wall_seconds": wall_again,
        "rerun_summary": again,
        "rerun_skipped_all_finished": again["skipped"] == len(finished) and again["done"] == 0,
        "rows": len(rows),
        "rows_failed": sum(r["status"] != "done" for r in rows),
        "load_average_1min_before_after": [load_before, os.getloadavg()[0]],
    }
    print(f"sum of single runs {total:.1f} s; batch on 2 workers {wall:.1f} s wall (x{total / wall:.2f}); "
          f"done {summary['done']}, failed {summary['failed']}; rerun {wall_again:.1f} s "
          f"(done {again['done']}, failed {again['failed']}, skipped {again['skipped']}); "
          f"load average {load_before:.1f} before, {os.getloadavg()[0]:.1f} after")
    if argv:
        Path(argv[0]).write_text(json.dumps(res, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
