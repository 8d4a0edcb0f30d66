"""The loop over real UDP datagrams between two processes on 127.0.0.1."""

from __future__ import annotations

import numpy as np
import pytest

from stimnav.robots.teleop.loop import TeleopConfig
from stimnav.robots.teleop.udp import run_udp


@pytest.mark.slow
def test_udp_two_processes_with_delay_and_loss():
    # direct reflection: the felt force is the measured one, carried back by the datagrams
    cfg = TeleopConfig(delay_ms=100, jitter_ms=10, loss=0.05, seed=5, reflection="direct")
    run = run_udp("press", cfg)  # 4.5 s of real time plus the child's start
    m = run.metrics()
    link = run.link
    assert link["transport"] == "udp" and link["master_port"] != link["slave_port"]
    # datagrams really flowed both ways, some were dropped by the injected loss, and the
    # jitter reordered some (dropped as stale by the sequence numbers)
    assert link["received"][0] > 0.5 * link["sent"][1] and link["received"][1] > 0.5 * link["sent"][0]
    assert 0.02 < link["dropped"][0] / link["sent"][0] < 0.09
    assert sum(link["stale"]) > 0
    # measured on the datagrams' timestamps: each way takes half the 100 ms round trip plus up
    # to 5 ms of jitter, the socket and the polling. A busy machine that makes a loop stall and
    # catch up sends a run of old datagrams, so the median is held tight and the mean loosely
    # (both sides start on the clock: a slave that started behind gave means of 170-560 ms)
    for median, mean in zip(link["one_way_ms_median"], link["one_way_ms_mean"]):
        assert 50.0 <= median < 65.0, link
        assert mean < 120.0, link
    # the wrist followed the hand-controller onto the scalp, and the operator felt it
    assert run.wrist[-1, 3] > 16.3 and abs(run.wrist[-1, 3] - run.master[-1, 3]) < 1.0
    assert m["max_force_n"] > 0.2 and run.force_display_n[-1] > 0.1
    # the reflected force arrived about one round trip plus the 1 Hz filter behind the contact
    first_contact = run.t[np.argmax(run.force_true_n > 0.05)]
    first_felt = run.t[np.argmax(run.force_display_n > 0.05)]
    assert first_felt - first_contact > 0.05
    assert m["max_force_n"] < cfg.max_force_n and run.stop_reason is None
    assert m["max_rcm_miss_mm"] < 1e-9
