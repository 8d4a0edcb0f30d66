"""Read the per-test timeline of a run (`STIMNAV_TEST_TIMELINE=/tmp/tl python -m pytest`):
each process's busy time, when it ended, and its modules in order with their spans. Run:
`python tests/timeline.py /tmp/tl`."""

from __future__ import annotations

import glob
import sys
from collections import defaultdict


def main(prefix: str) -> None:
    rows = []
    for p in glob.glob(prefix + ".*"):
        for line in open(p):
            w, a, b, rest = line.split(" ", 3)
            cpu, _, node = rest.partition(" ")
            try:
                c = float(cpu)
            except ValueError:  # a timeline written before stop 37 has no CPU column
                c, node = float("nan"), rest
            rows.append((w, float(a), float(b), node.strip(), c))
    if not rows:
        sys.exit(f"no timeline files {prefix}.*")
    t0 = min(r[1] for r in rows)
    by = defaultdict(list)
    for r in rows:
        by[r[0]].append(r)
    for w, rs in sorted(by.items()):
        rs.sort(key=lambda r: r[1])
        busy = sum(b - a for _, a, b, _, _ in rs)
        cpu = sum(r[4] for r in rs)
        print(f"{w}: {len(rs)} tests, busy {busy:.0f} s, CPU {cpu:.0f} s (its processes and theirs), ends at {rs[-1][2] - t0:.0f} s")
        mods: dict[str, list[float]] = {}
        for _, a, b, node, c in rs:
            m = node.split("::", 1)[0]
            s = mods.setdefault(m, [a, b, 0.0, 0.0])
            s[1] = b
            s[2] += b - a
            s[3] += c
        for m, (a, b, busy_m, cpu_m) in sorted(mods.items(), key=lambda kv: kv[1][0]):
            if busy_m > 5:
                print(f"  {a - t0:6.0f} -> {b - t0:6.0f}  {busy_m:6.1f} s  CPU {cpu_m:6.1f} s  {m}")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "/tmp/tl")
