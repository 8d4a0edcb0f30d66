"""benchmarks/run_all.py runs every script in its own process and lists the failures."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def test_a_failing_benchmark_does_not_stop_the_others(tmp_path):
    # a copy of the runner beside three scripts: one exits 3, one raises, one passes
    pkg = tmp_path / "benchmarks"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "run_all.py").write_text((REPO / "benchmarks" / "run_all.py").read_text())
    (pkg / "bench_a.py").write_text("import sys\nprint('a ran')\nsys.exit(3)\n")
    (pkg / "bench_b.py").write_text("raise RuntimeError('b broke')\n")
    (pkg / "bench_c.py").write_text("print('c ran')\n")
    p = subprocess.run([sys.executable, "-m", "benchmarks.run_all"], cwd=tmp_path, capture_output=True,
                       text=True, timeout=60)
    assert p.returncode == 1
    assert "a ran" in p.stdout and "c ran" in p.stdout
    assert "1 of 3 benchmarks passed" in p.stdout
    assert "FAILED bench_a.py: exit 3" in p.stdout and "FAILED bench_b.py: exit 1" in p.stdout
    only = subprocess.run([sys.executable, "-m", "benchmarks.run_all", "bench_c"], cwd=tmp_path,
                          capture_output=True, text=True, timeout=60)
    assert only.returncode == 0 and "1 of 1 benchmarks passed" in only.stdout
