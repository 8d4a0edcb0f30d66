import json
import os
import select
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from stimnav.robots.io.record import SessionRecord, read_record, replay, to_jsonable
from stimnav.registration.frames import make_pose
from stimnav.robots.control.supervisor import State, StopReason, Supervisor
from stimnav.robots.control.tracking import HEAD, Measurement

REPO = Path(__file__).resolve().parents[3]


class Box:
    lower = np.array([-1.0, -1.0])
    upper = np.array([1.0, 1.0])
    max_speed = np.array([0.5, 0.5])


def test_round_trip_of_commands_measurements_errors_and_supervisor_events(tmp_path):
    path = tmp_path / "s.jsonl"
    with SessionRecord(path, meta={"robot": "toy", "seed": 3}) as rec:
        sup = Supervisor(Box(), on_event=rec.supervisor_event)
        sup.start(0.0, [0.0, 0.0])
        pose = make_pose(None, [1.0, 2.0, 3.0])
        rec.measurement(Measurement(0.01, HEAD, pose, True, received=0.03))
        rec.measurement(Measurement(0.02, "Tool", None, False))
        sup.observe(Measurement(0.01, HEAD, pose, True))
        rec.command(sup.command(0.05, [0.5, 0.0]))
        rec.error(0.05, position_mm=0.4, orientation_deg=np.float64(0.2), tangential_mm=np.nan)
        sup.observe_force(0.06, 9.0)
        rec.command(sup.command(0.07, [0.5, 0.0]))
        rec.close(t=0.08)
    r = read_record(path)
    assert not r.truncated
    assert r.header["data"]["meta"] == {"robot": "toy", "seed": 3}
    kinds = [e["kind"] if e["kind"] != "supervisor" else e["data"]["kind"] for e in r.entries]
    assert kinds == ["session_start", "measurement", "measurement", "speed_limited", "state", "command", "error",
                     "stop", "command", "session_end"]
    assert [e["seq"] for e in r.entries] == list(range(10))
    m = r.entries[1]["data"]
    assert m["pose"] == pose.tolist() and m["valid"] is True and m["received"] == 0.03 and r.entries[1]["t"] == 0.01
    assert r.entries[2]["data"]["pose"] is None
    c = r.entries[5]["data"]
    assert c["q"] == pytest.approx([0.025, 0.0]) and c["state"] == "moving" and c["speed_limited"] and "_token" not in c
    assert r.entries[6]["data"] == {"position_mm": 0.4, "orientation_deg": 0.2, "tangential_mm": None}
    stop = r.entries[7]["data"]
    assert stop["reason"] == StopReason.FORCE_LIMIT.value and "9.00 N" in stop["message"] and stop["state"] == "stopped"
    assert r.entries[8]["data"]["hold"] is True


def test_replay_in_order_filtered(tmp_path):
    path = tmp_path / "s.jsonl"
    with SessionRecord(path) as rec:
        for i in range(20):
            rec.append("command" if i % 2 else "measurement", i * 0.1, i=i)
    cmds = list(replay(path, "command"))
    assert [e["data"]["i"] for e in cmds] == list(range(1, 20, 2))
    some = list(replay(path, ["command", "measurement"], since=0.5, until=1.0))
    assert [e["data"]["i"] for e in some] == [5, 6, 7, 8, 9, 10]
    assert [e["seq"] for e in replay(path)] == list(range(21))


def test_cut_last_line_is_dropped_and_reported(tmp_path):
    path = tmp_path / "s.jsonl"
    with SessionRecord(path) as rec:
        for i in range(5):
            rec.append("command", i, q=[i, i])
    full = path.read_bytes()
    path.write_bytes(full[:-9])  # the writer died inside the last event
    r = read_record(path)
    assert r.truncated and len(r.entries) == 5 and r.entries[-1]["data"]["q"] == [3, 3]
    path.write_bytes(full[:-1])  # only the newline is missing: the event is whole
    r = read_record(path)
    assert not r.truncated and len(r.entries) == 6


def test_damage_before_the_end_is_an_error(tmp_path):
    path = tmp_path / "s.jsonl"
    with SessionRecord(path) as rec:
        for i in range(3):
            rec.append("command", i)
    lines = path.read_text().splitlines(keepends=True)
    lines[2] = lines[2][:10] + "\n"
    path.write_text("".join(lines))
    with pytest.raises(ValueError, match="line 3"):
        read_record(path)
    other = tmp_path / "other.jsonl"
    other.write_text(json.dumps({"seq": 0, "t": 0, "kind": "x", "data": {}}) + "\n")
    with pytest.raises(ValueError, match="not a stimnav session record"):
        read_record(other)


def test_never_overwrites_and_rejects_bad_values(tmp_path):
    path = tmp_path / "s.jsonl"
    SessionRecord(path).close()
    with pytest.raises(ValueError, match="already exists"):
        SessionRecord(path)
    with pytest.raises(ValueError, match="fsync"):
        SessionRecord(tmp_path / "x.jsonl", fsync="sometimes")
    with pytest.raises(TypeError, match="object"):
        to_jsonable(object())
    assert to_jsonable({"a": np.array([1.0, np.inf]), "b": State.HOLDING, "c": np.int64(3)}) == {
        "a": [1.0, None], "b": "holding", "c": 3}
    rec = SessionRecord(tmp_path / "y.jsonl")
    rec.close()
    with pytest.raises(ValueError, match="closed"):
        rec.append("command", 0.0)


@pytest.mark.parametrize("policy", ["always", "interval", "never"])
def test_fsync_policies_write_every_event(tmp_path, policy):
    path = tmp_path / f"{policy}.jsonl"
    rec = SessionRecord(path, fsync=policy, fsync_interval_s=0.0)
    for i in range(10):
        rec.append("command", i)
    # readable while the writer is still open: nothing waits in a buffer
    assert len(read_record(path).entries) == 11
    rec.close()


CHILD = textwrap.dedent(
    """
    import sys
    import numpy as np
    from stimnav.robots.io.record import SessionRecord
    rec = SessionRecord(sys.argv[1], fsync="never")
    i = 0
    while True:
        i += 1
        seq = rec.append("command", i * 0.001, q=np.array([i, -i, 0.5 * i]), note="x" * (i % 50))
        if i % 100 == 0:
            sys.stdout.write(f"{seq}\\n")
            sys.stdout.flush()
    """
)


def test_killed_writer_leaves_a_readable_record(tmp_path):
    path = tmp_path / "killed.jsonl"
    env = dict(os.environ, PYTHONPATH=str(REPO))
    p = subprocess.Popen([sys.executable, "-c", CHILD, str(path)], stdout=subprocess.PIPE, env=env, text=True)
    reported = -1
    deadline = time.monotonic() + 30.0
    try:
        while reported < 2000:
            r, _, _ = select.select([p.stdout], [], [], max(0.0, deadline - time.monotonic()))
            assert r, "the writer did not report progress within 30 s"
            line = p.stdout.readline()
            assert line, "the writer exited early"
            reported = int(line)
    finally:
        p.send_signal(signal.SIGKILL)
        p.wait(timeout=30)
        p.stdout.close()
    assert p.returncode == -signal.SIGKILL
    rec = read_record(path)  # tolerates a cut last line
    n = len(rec.entries)
    assert n - 1 >= reported  # every event the writer had appended is there
    assert [e["seq"] for e in rec.entries] == list(range(n))
    last = rec.entries[-1]
    assert last["data"]["q"] == [float(n - 1), float(-(n - 1)), 0.5 * (n - 1)]
