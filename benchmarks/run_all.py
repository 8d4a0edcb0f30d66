"""Run every benchmark script in this folder, each in its own interpreter, and list the
failures at the end (exit 1 if any failed). `python -m benchmarks.run_all [NAME ...]` runs
only the scripts whose names contain one of the NAMEs. Take timing figures with nothing
else running on the machine."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def main(argv: list[str]) -> int:
    scripts = sorted(HERE.glob("bench_*.py"))
    if argv:
        scripts = [s for s in scripts if any(a in s.stem for a in argv)]
        if not scripts:
            print(f"no benchmark matches {' '.join(argv)}", file=sys.stderr)
            return 2
    failed: list[tuple[str, str]] = []
    for script in scripts:
        print(f"== {script.name}", flush=True)
        t0 = time.perf_counter()
        # its own process: a script that calls sys.exit, or crashes, does not end the run
        p = subprocess.run([sys.executable, "-m", f"benchmarks.{script.stem}"], cwd=HERE.parent)
        secs = time.perf_counter() - t0
        if p.returncode != 0:
            failed.append((script.name, f"exit {p.returncode} after {secs:.0f} s"))
        print(f"== {script.name}: {'ok' if p.returncode == 0 else 'FAILED'} in {secs:.1f} s", flush=True)
    print(f"\n{len(scripts) - len(failed)} of {len(scripts)} benchmarks passed")
    for name, why in failed:
        print(f"FAILED {name}: {why}")
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
