"""Per-call costs of the simulated room's infrastructure (plain script, prints figures).

    python benchmarks/bench_tracker.py

tracker sample generation, head motion evaluation, supervisor filter, record append, and
the OpenIGTLink loopback latency (publish -> the client has it), ours and through pyigtl's
own server for comparison.
"""

from __future__ import annotations

import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from stimnav.robots.sim.head_motion import HeadMotion, SeatedDrift, Shift  # noqa: E402
from stimnav.robots.io.igtl import TrackerClient, TrackerPublisher  # noqa: E402
from stimnav.robots.io.record import SessionRecord  # noqa: E402
from stimnav.registration.frames import exp_so3, make_pose  # noqa: E402
from stimnav.robots.control.supervisor import Supervisor  # noqa: E402
from stimnav.robots.sim.tracker_sim import SimulatedTracker  # noqa: E402
from stimnav.robots.control.tracking import HEAD, POINTER, TOOL, Measurement  # noqa: E402


def per_call(fn, n: int, repeats: int = 5) -> float:
    """Best of `repeats` batches (the machine is shared: the minimum is the cost)."""
    fn()
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(n // repeats):
            fn()
        best = min(best, (time.perf_counter() - t0) / (n // repeats))
    return best


def us(x: float) -> str:
    return f"{x * 1e6:8.1f} us"


def main() -> None:
    T = {
        HEAD: make_pose(exp_so3([0.1, 0.2, 0.3]), [10.0, 20.0, 1100.0]),
        TOOL: make_pose(exp_so3([3.0, 0.1, 0.0]), [-40.0, 50.0, 1150.0]),
        POINTER: make_pose(exp_so3([3.1, 0.0, 0.0]), [0.0, 80.0, 1100.0]),
    }
    trk = SimulatedTracker(seed=0)
    print("tracker  measure(), one frame of 3 markers     ", us(per_call(lambda: trk.measure(1.0, T), 20000)))
    clock = [0.0]

    def step():
        clock[0] += 0.001
        trk.step(clock[0], T)

    print("tracker  step() at 1 kHz (60 Hz frames), /cycle", us(per_call(step, 20000)))

    hm = HeadMotion(T[HEAD], SeatedDrift(1), Shift(5.0, 15.0))
    print("head     tracker_from_head(t), drift + shift   ", us(per_call(lambda: hm(123.4), 20000)))

    class Box:
        lower = np.array([-1.0, -1.0, -1.0, 0.0, -1.0, -1.0, -1.0])
        upper = -lower + np.array([0, 0, 0, 80.0, 0, 0, 0])
        max_speed = np.array([0.5, 0.5, 0.5, 6.0, 0.5, 0.5, 0.5])

    sup = Supervisor(Box())
    q = np.zeros(7)
    q[3] = 40.0
    sup.start(0.0, q)
    k = [0]
    rng = np.random.default_rng(0)
    targets = q + rng.normal(0, 0.01, (1000, 7))
    heads = [Measurement(i * 0.001, HEAD, T[HEAD], True) for i in range(40002)]

    def supervise():  # a 1 kHz loop: a head frame every 16 cycles, a command every cycle
        k[0] += 1
        if k[0] % 16 == 0:
            sup.observe(heads[k[0]])
        sup.command(k[0] * 0.001, targets[k[0] % 1000], q)

    print("supervisor command() (+ observe at 60 Hz), 7 j ", us(per_call(supervise, 20000)))
    assert not sup.stopped
    j = [k[0]]
    pose = T[HEAD].copy()

    def observe():  # 60 Hz frames of a slowly moving head
        j[0] += 1
        pose[0, 3] += 0.01
        sup.observe(Measurement(j[0] / 60.0, HEAD, pose, True))

    print("supervisor observe(head frame), 60 Hz frames    ", us(per_call(observe, 20000)))
    assert not sup.stopped

    with tempfile.TemporaryDirectory() as d:
        for policy, n in (("never", 20000), ("interval", 20000), ("always", 300)):
            rec = SessionRecord(Path(d) / f"{policy}.jsonl", fsync=policy)
            cmd = sup.command(k[0] * 0.001 + 1.0, q)
            print(f"record   append(command), fsync={policy:8s}   ", us(per_call(lambda: rec.command(cmd), n)))
            rec.close()
        rec = SessionRecord(Path(d) / "m.jsonl", fsync="interval")
        m = trk.measure(1.0, T)[0]
        print("record   append(measurement), fsync=interval  ", us(per_call(lambda: rec.measurement(m), 20000)))
        rec.close()

    lat = igtl_latency_ours(300)
    print(f"igtl     publish -> client has it (ours):        median {lat[0] * 1e3:.2f} ms, p95 {lat[1] * 1e3:.2f} ms, max {lat[2] * 1e3:.2f} ms")
    lat = igtl_latency_pyigtl(100)
    print(f"igtl     send -> client has it (pyigtl server):  median {lat[0] * 1e3:.2f} ms, p95 {lat[1] * 1e3:.2f} ms, max {lat[2] * 1e3:.2f} ms")


def _latency(send, cli, n: int):
    got = threading.Event()
    arrivals = {}

    def on(m):
        arrivals[m.timestamp] = time.perf_counter()
        got.set()

    cli.on_measurement = on
    out = []
    for i in range(n):
        got.clear()
        ts = 1.0 + i
        t0 = time.perf_counter()
        send(ts)
        if not got.wait(5.0):
            raise RuntimeError("message lost")
        out.append(arrivals[ts] - t0)
    out.sort()
    return statistics.median(out), out[int(0.95 * len(out))], out[-1]


def igtl_latency_ours(n: int):
    pose = make_pose(exp_so3([0.1, 0.2, 0.3]), [10.0, 20.0, 1100.0])
    with TrackerPublisher() as pub, TrackerClient(port=pub.port) as cli:
        pub.wait_for_clients(1, 5.0)
        return _latency(lambda ts: pub.publish_pose("ToolToTracker", pose, ts), cli, n)


def igtl_latency_pyigtl(n: int):
    import pyigtl

    pose = make_pose(exp_so3([0.1, 0.2, 0.3]), [10.0, 20.0, 1100.0])
    server = pyigtl.OpenIGTLinkServer(port=0, local_server=True)
    try:
        with TrackerClient(port=server.server_address[1]) as cli:
            cli.wait_connected(5.0)
            return _latency(lambda ts: server.send_message(
                pyigtl.TransformMessage(pose, timestamp=ts, device_name="ToolToTracker"), wait=False), cli, n)
    finally:
        server.stop()


if __name__ == "__main__":
    main()
