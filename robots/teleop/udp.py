"""The bilateral loop as two processes talking real UDP on loopback.

The parent is the operator's site (scripted hand on the hand-controller); a child process
(multiprocessing, spawn) is the patient's site (wrist, scalp, force sensor, supervisor).
Each binds 127.0.0.1 on an ephemeral port; the delay, jitter and loss of the link are
injected in each sender (`UdpEndpoint`). Both step at the control rate in real time on the
shared monotonic clock (catching up in batches when the machine is busy), so the datagrams'
timestamps and the hold-on-stale logic see real network timing.
"""

from __future__ import annotations

import dataclasses
import multiprocessing as mp
import time

import numpy as np

from stimnav.robots.teleop.link import BYE, Packet, UdpEndpoint
from stimnav.robots.teleop.loop import MasterSide, SlaveSide, TeleopConfig, TeleopRun, master_from_wrist, wrist_from_master
from stimnav.robots.teleop.master import script as make_script


def _slave_main(cfg_dict: dict, master_port: int, t_end: float, q0: list, out: "mp.Queue", inbox: "mp.Queue") -> None:
    from stimnav.robots.models.najafi2009 import Najafi2009

    cfg = TeleopConfig(**cfg_dict)
    wrist = Najafi2009()
    _, to_master = cfg.impairments()
    ep = UdpEndpoint(to_master)
    ep.connect(master_port)
    slave = SlaveSide(wrist, cfg, q0=np.array(q0))
    # a throwaway side's first tick loads the compiled servo kernels (about a second), which
    # would otherwise make the real side start that far behind the clock
    SlaveSide(wrist, cfg, q0=np.array(q0)).step(0.0, [])
    # ready: the parent answers with the shared epoch, so neither side starts behind the clock
    out.put(("port", ep.port))
    epoch = inbox.get(timeout=60.0)
    log = []
    k = 0
    try:
        while True:
            now = time.monotonic() - epoch
            packets = ep.receive()
            if any(p.kind == BYE for p in packets) or now > t_end + 2.0:
                break
            # every tick that is due, with the datagrams that arrived delivered at the first
            while k * cfg.dt <= now:
                t = k * cfg.dt
                fb = slave.step(t, packets)
                packets = []
                ep.send(fb, t)
                log.append((t, slave.force_n, slave.rcm_miss_mm, float(slave.holding), *slave.servo.q))
                k += 1
            ep.flush(time.monotonic() - epoch)
            time.sleep(0.0005)
    finally:
        ep.close()
    sup = slave.supervisor
    out.put(("done", {
        "log": np.array(log).tolist(),
        "stop_reason": sup.stop_reason.value if sup.stop_reason else None,
        "hold_events": slave.hold_events,
        "received": slave.receiver.received,
        "mean_age_ms": 1000 * slave.receiver.mean_age_s,
        "median_age_ms": 1000 * slave.receiver.median_age_s,
        "max_age_ms": 1000 * slave.receiver.age_max,
        "stale": slave.receiver.stale,
        "sent": ep.sent,
        "dropped": ep.dropped,
    }))


def _get(q: "mp.Queue", proc, timeout_s: float):
    """The child's next message; fails fast (RuntimeError) if it has died."""
    import queue

    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        try:
            return q.get(timeout=0.2)
        except queue.Empty:
            if not proc.is_alive():
                raise RuntimeError(f"the slave process exited (code {proc.exitcode}) before reporting")
    raise RuntimeError(f"no word from the slave process in {timeout_s:g} s")


def run_udp(master_script: str, config: TeleopConfig | None = None, *, duration_s: float | None = None,
            speed: float = 1.0, timeout_s: float = 60.0) -> TeleopRun:
    """Run `master_script` with the slave in a child process over UDP on 127.0.0.1."""
    from stimnav.robots.models.najafi2009 import Najafi2009

    cfg = config or TeleopConfig()
    wrist = Najafi2009()
    master = MasterSide(wrist, cfg)
    scr = make_script(master_script, master.contact_slide_mm, speed)
    T = scr.duration_s if duration_s is None else float(duration_s)
    q_start = master.device.clamp(scr(0.0))
    master.q = q_start.copy()
    to_slave, _ = cfg.impairments()
    ep = UdpEndpoint(to_slave)
    master_port = ep.port
    ctx = mp.get_context("spawn")
    out = ctx.Queue()
    proc = None
    try:
        inbox = ctx.Queue()
        proc = ctx.Process(target=_slave_main, args=(dataclasses.asdict(cfg), ep.port, T,
                                                      wrist_from_master(q_start, wrist).tolist(), out, inbox), daemon=True)
        proc.start()
        kind, port = _get(out, proc, timeout_s)
        if kind != "port":
            raise RuntimeError("the slave process did not report its port")
        ep.connect(port)
        # both sides step on t = monotonic() (one clock for all processes) - epoch, set once the
        # child has built its side (a start-up of seconds under load), a little ahead for the queue
        epoch = time.monotonic() + 0.2
        inbox.put(epoch)
        while time.monotonic() < epoch:
            time.sleep(0.001)
        n = int(round(T / cfg.dt)) + 1
        rows = []
        k = 0
        excess = 0.0
        while k < n:
            now = time.monotonic() - epoch
            packets = ep.receive()
            while k < n and k * cfg.dt <= now:
                excess = max(excess, master.pc.port.excess)
                t = k * cfg.dt
                intent = scr(t)
                cmd = master.step(t, intent, packets)
                packets = []
                ep.send(cmd, t)
                rows.append((t, *master.device.clamp(intent), *master.q, master.force_display_n,
                             master.force_remote_n / cfg.force_scale if cfg.force_scale else 0.0, *master.slave_q))
                k += 1
            ep.flush(time.monotonic() - epoch)
            time.sleep(0.0005)
        for _ in range(3):  # a lost goodbye only costs the slave its 2 s timeout
            ep.sock.sendto(Packet(BYE, 0, T, ()).encode(), ep.peer)
        kind, res = _get(out, proc, timeout_s)
        proc.join(timeout=10)
    finally:
        ep.close()
        if proc is not None and proc.is_alive():
            proc.terminate()
            proc.join(timeout=5)
    m = np.array(rows)
    s = np.array(res["log"])
    # align the slave's log with the master's ticks (same dt, same clock)
    n = min(len(m), len(s))
    m, s = m[:n], s[:n]
    wrist_q = np.array([master_from_wrist(q, wrist) for q in s[:, 4:8]])
    return TeleopRun(cfg, scr.name, scr.hold_s, m[:, 0], m[:, 1:5], m[:, 5:9], wrist_q, s[:, 1], m[:, 10],
                     m[:, 9], s[:, 3].astype(bool), s[:, 2], res["stop_reason"], res["hold_events"],
                     {"transport": "udp", "master_port": master_port, "slave_port": port, "sent": [ep.sent, res["sent"]],
                      "dropped": [ep.dropped, res["dropped"]], "stale": [master.receiver.stale, res["stale"]],
                      "received": [master.receiver.received, res["received"]],
                      "one_way_ms_mean": [res["mean_age_ms"], 1000 * master.receiver.mean_age_s],
                      "one_way_ms_median": [res["median_age_ms"], 1000 * master.receiver.median_age_s],
                      "one_way_ms_max": [res["max_age_ms"], 1000 * master.receiver.age_max]},
                     master.pc.dissipated_mj, excess)
