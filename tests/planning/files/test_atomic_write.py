"""Exports are whole or absent, and a run that stopped early says so.

A writer killed half-way (here: a forked child that exits without cleaning up, as kill -9
leaves it) must not leave a shorter file that parses as a complete export; a failing write
leaves the previous file as it was. A simulation record that stopped early ends with
`run_stopped` and why; one refused before it ran is not left behind at all."""

from __future__ import annotations

import csv
import os

import pytest

from stimnav.planning.files.atomic_write import atomic_open, write_text
from stimnav.robots.io.record import SessionRecord, read_record


def test_a_writer_killed_half_way_leaves_no_export(tmp_path):
    out = tmp_path / "samples.csv"
    pid = os.fork()
    if pid == 0:  # the child: half a table, then gone without a word (no finally, no cleanup)
        with atomic_open(out, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["seq", "x_mm"])
            for i in range(500):
                w.writerow([i, 0.5 * i])
            f.flush()
            os._exit(9)
    _, status = os.waitpid(pid, 0)
    assert os.WEXITSTATUS(status) == 9
    assert not out.exists()  # no short table that parses
    assert [p.name.startswith(".samples.csv.") for p in tmp_path.iterdir()] == [True]  # only a hidden temporary


def test_a_failed_write_keeps_the_old_file_and_leaves_no_temporary(tmp_path):
    out = tmp_path / "plan.csv"
    write_text(out, "old,complete\n")
    with pytest.raises(RuntimeError):
        with atomic_open(out, "w") as f:
            f.write("new,half")
            raise RuntimeError("disk gone")
    assert out.read_text() == "old,complete\n" and [p.name for p in tmp_path.iterdir()] == ["plan.csv"]
    write_text(out, "new,complete\n")
    assert out.read_text() == "new,complete\n" and oct(out.stat().st_mode & 0o777) == oct(0o644 & ~_umask())


def _umask() -> int:
    m = os.umask(0)
    os.umask(m)
    return m


def test_a_record_that_stopped_early_says_so_and_a_refused_one_is_gone(tmp_path):
    rec = SessionRecord(tmp_path / "ran.jsonl", meta={"command": "simulate"})
    rec.append("command", 0.1, q=[0.0])
    rec.stopped("KeyboardInterrupt: ^C", t=0.2)
    r = read_record(tmp_path / "ran.jsonl")
    assert r.entries[-1]["kind"] == "run_stopped" and r.entries[-1]["data"]["reason"] == "KeyboardInterrupt: ^C"
    assert not r.truncated and "session_end" not in r.kinds()
    refused = SessionRecord(tmp_path / "refused.jsonl")
    refused.stopped("CliError: --strategy corrected needs identified corrections")
    assert not (tmp_path / "refused.jsonl").exists()
