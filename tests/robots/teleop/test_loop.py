"""The bilateral loop on the simulated clock: tracking, delay, safety, RCM."""

from __future__ import annotations

import math

import numpy as np
import pytest

from stimnav.robots.models.najafi2009 import Najafi2009
from stimnav.robots.teleop.link import LinkImpairment, SimLink
from stimnav.robots.teleop.loop import MasterSide, SlaveSide, TeleopConfig, master_from_wrist, run_simulated, wrist_from_master
from stimnav.robots.teleop.master import Script

DEG = math.pi / 180


@pytest.fixture(scope="module")
def wrist():
    return Najafi2009()


@pytest.mark.slow
def test_tracking_follows_the_master(wrist):
    run = run_simulated("sinusoid", TeleopConfig(), wrist=wrist)
    m = run.metrics()
    moving = (run.t > 1.5) & (run.t < 5.5)
    for i in range(4):
        a, b = run.master[moving, i], run.wrist[moving, i]
        # the joint response follows the master: same shape, small lag (palpation also
        # gives way to the tissue force through the PD's compliance)
        assert np.corrcoef(a, b)[0, 1] > (0.98 if i < 3 else 0.95), i
    te = m["tracking_error"]
    assert te["yaw"]["rms_deg"] < 1.0 and te["pitch"]["rms_deg"] < 1.5 and te["roll"]["rms_deg"] < 3.5
    assert te["palpation"]["rms_mm"] < 0.5
    assert m["stable"] and 0.2 < m["max_force_n"] < 1.5  # in contact, gently (thesis: ~0.5 N)


@pytest.mark.slow
def test_step_steady_state_errors(wrist):
    m = run_simulated("step", TeleopConfig(), wrist=wrist).metrics()
    te = m["tracking_error"]
    for dof in ("yaw", "pitch", "roll"):
        assert te[dof]["steady_state_deg"] < 0.2, (dof, te[dof])
        assert te[dof]["max_deg"] > 1.5  # the step really happened
    assert te["palpation"]["steady_state_mm"] < 0.1  # free space: friction only
    assert m["max_force_n"] == 0.0  # the step stays clear of the scalp


@pytest.mark.slow
def test_reflected_force_tracks_the_contact_force(wrist):
    run = run_simulated("press", TeleopConfig(), wrist=wrist)
    hold = run.t > 3.5
    # Fig. 4-11: the operator feels the slave's contact force (n = 1), after the 1 Hz filter
    assert np.mean(run.force_display_n[hold]) == pytest.approx(np.mean(run.force_true_n[hold]), abs=0.05)
    assert np.mean(run.force_true_n[hold]) > 0.3
    # force reflection pushes the hand back: the wrist presses less deep than intended
    assert run.wrist[-1, 3] < run.intent[-1, 3] - 0.5


@pytest.mark.slow
@pytest.mark.parametrize("delay_ms", [0, 50, 100, 200])
def test_delay_with_loss_stays_stable_below_the_force_limit(wrist, delay_ms, record_property):
    cfg = TeleopConfig(delay_ms=delay_ms, jitter_ms=10, loss=0.05, seed=delay_ms)
    m = run_simulated("sinusoid", cfg, wrist=wrist).metrics()
    assert m["stable"], m["stability"]
    assert m["max_force_n"] < cfg.max_force_n
    assert m["link"]["dropped"][0] > 0  # the loss was real
    for dof, e in m["tracking_error"].items():
        record_property(f"rms_{dof}_{delay_ms}ms", next(iter(e.values())))


@pytest.mark.slow
def test_tracking_error_grows_with_delay(wrist):
    errs = []
    for d in (0, 200):
        m = run_simulated("sinusoid", TeleopConfig(delay_ms=d), wrist=wrist).metrics()
        errs.append(m["tracking_error"]["yaw"]["rms_deg"])
    assert errs[1] > errs[0]


@pytest.mark.slow
def test_rcm_keeps_the_probe_through_the_entry_point(wrist):
    run = run_simulated("kidney-scan", TeleopConfig(delay_ms=100, loss=0.05), wrist=wrist, speed=4.0)
    assert np.max(np.abs(run.wrist[:, :2])) > 3 * DEG  # it did tilt (speed-limited at 4x)
    assert np.max(run.force_true_n) > 0.3  # and pressed on the scalp
    assert np.max(run.rcm_miss_mm) < 1e-9
    # independently of the loop's own check: the logged joints through the model's FK
    for q in run.wrist[::200]:
        T = wrist.fk(wrist_from_master(q, wrist))
        p, z = T[:3, 3], T[:3, 2]
        assert np.linalg.norm(np.cross(p, z)) < 1e-9  # the axis line passes through O


def test_workspace_limits_come_from_the_supervisor(wrist):
    # the hand-controller's cone (35 deg) is wider than the wrist's +-25 deg
    s = Script("wide", 3.5, 1.0, lambda t: np.array([(20 + min(t, 2.0) * 6) * DEG, 0.0, 0.0, 8.0]))
    run = run_simulated(s, TeleopConfig(), wrist=wrist)
    assert run.master[-1, 0] > 29 * DEG
    assert np.max(run.wrist[:, 0]) <= 25 * DEG + 0.2 * DEG  # the servo's overshoot only
    assert run.wrist[-1, 0] == pytest.approx(25 * DEG, abs=0.2 * DEG)


@pytest.mark.slow
def test_force_limit_stops_and_holds(wrist):
    # no force reflected (n = 0) and a hand pushing 12 mm in: the tissue force passes 7 N.
    # (The passivity controller is off: with n = 0 the operator puts no energy into the
    # channel, and the slave's controller would refuse to push at all.)
    s = Script("dig", 8.0, 1.0, lambda t: np.array([0.0, 0.0, 0.0, 15.0 + min(t, 6.0) * 2.0]))
    run = run_simulated(s, TeleopConfig(force_scale=0.0, passivity=False), wrist=wrist)
    assert run.stop_reason == "force_limit"
    assert run.force_true_n.max() > 6.85
    i = int(np.argmax(run.force_true_n > 6.85))  # the sensor (+-0.1 N noise) read 7 N about here
    assert run.force_true_n.max() < 7.5  # stopped at the limit, not far past it
    assert np.ptp(run.wrist[i + 300:, 3]) < 0.05  # held after the stop
    assert run.master[-1, 3] - run.wrist[-1, 3] > 4  # while the hand kept pushing


def test_stale_commands_hold_the_wrist(wrist):
    cfg = TeleopConfig()
    master, slave = MasterSide(wrist, cfg), None
    q0 = np.array([0.0, 0.0, 0.0, 8.0])
    master.q = q0.copy()
    slave = SlaveSide(wrist, cfg, q0=wrist_from_master(q0, wrist))
    link = SimLink(LinkImpairment(), LinkImpairment())
    held_at = None
    for k in range(4000):
        t = k * cfg.dt
        intent = q0 + np.array([min(t, 2.5) * 4 * DEG, 0.0, 0.0, 0.0])  # yaw ramp 4 deg/s
        cmd = master.step(t, intent, link.receive(0, t))
        if not (1.0 <= t < 2.0):  # the link goes dead for a second
            link.send(0, cmd, t)
        link.send(1, slave.step(t, link.receive(1, t)), t)
        if 1.0 + cfg.hold_after_s + 0.05 <= t < 2.0:
            if held_at is None:
                held_at = slave.servo.q.copy()
            assert slave.holding
            assert np.allclose(slave.servo.q, held_at, atol=0.02 * DEG)  # holds, does not coast
    assert [e[1] for e in slave.hold_events] == ["resume", "hold", "resume"]
    assert slave.hold_events[1][0] == pytest.approx(1.0 + cfg.hold_after_s, abs=0.003)
    # after the link is back the wrist catches up with the master (at its speed limit)
    assert master_from_wrist(slave.servo.q, wrist)[0] == pytest.approx(master.q[0], abs=0.3 * DEG)


def test_bad_config():
    with pytest.raises(ValueError, match="loss"):
        TeleopConfig(loss=2.0)
    with pytest.raises(ValueError, match="delay-ms"):
        TeleopConfig(delay_ms=-1)
    with pytest.raises(ValueError, match="force scale"):
        TeleopConfig(force_scale=-1)
    with pytest.raises(ValueError, match="reflection"):
        TeleopConfig(reflection="wave")


@pytest.mark.slow
def test_high_force_scale_with_delay_is_caught_as_unstable(wrist):
    # direct reflection, n = 6 at 200 ms: loop gain well above one - a sustained oscillation, which the stability
    # criterion must report and the passivity observer must see as energy made by the channel
    bad = run_simulated("press", TeleopConfig(delay_ms=200, force_scale=6.0, reflection="direct"), wrist=wrist).metrics()
    good = run_simulated("press", TeleopConfig(delay_ms=200, force_scale=1.0, reflection="direct"), wrist=wrist).metrics()
    assert not bad["stable"] and good["stable"]
    assert bad["stability"]["final_hold_peak_to_peak"]["slide_mm"] > 1.0
    assert bad["stability"]["max_channel_excess_mj"] > 20 * good["stability"]["max_channel_excess_mj"]


@pytest.mark.slow
@pytest.mark.parametrize("n, delay_ms", [(3.0, 200), (6.0, 200), (3.0, 400)])
def test_model_mediated_reflection_stays_stable_where_direct_does_not(wrist, n, delay_ms):
    cfg = dict(delay_ms=delay_ms, jitter_ms=10, loss=0.05, force_scale=n)
    direct = run_simulated("press", TeleopConfig(reflection="direct", **cfg), wrist=wrist)
    model = run_simulated("press", TeleopConfig(reflection="model", **cfg), wrist=wrist)
    assert not direct.metrics()["stable"]
    m = model.metrics()
    assert m["stable"] and m["max_force_n"] < 7.0
    # transparent at steady state: the hand feels n times the contact force
    hold = model.t > model.t[-1] - 0.5
    felt, contact = np.mean(model.force_display_n[hold]), np.mean(model.force_true_n[hold])
    assert felt == pytest.approx(n * contact, rel=0.1)


@pytest.mark.slow
def test_direct_reflection_as_in_the_thesis_is_stable_with_n_1(wrist):
    for d in (0, 200):
        m = run_simulated("sinusoid", TeleopConfig(delay_ms=d, jitter_ms=10, loss=0.05, reflection="direct"),
                          wrist=wrist).metrics()
        assert m["stable"] and m["max_force_n"] < 7.0, (d, m["stability"])


@pytest.mark.slow
def test_virtual_surface_keeps_the_contact_light_and_stable(wrist):
    cfg = dict(delay_ms=100, jitter_ms=10, loss=0.05)
    plain = run_simulated("press", TeleopConfig(**cfg), wrist=wrist)
    wall = run_simulated("press", TeleopConfig(virtual_surface=True, **cfg), wrist=wrist)
    m = wall.metrics()
    assert m["stable"]
    # Sec. 3.7's 5 N/mm wall at the scalp holds the hand near first contact: in contact, but
    # pressing less than without it
    assert 0.05 < wall.force_true_n[-1] < 0.6 * plain.force_true_n[-1]
    contact = -wrist.lower[3]  # slide at which the tip reaches the RCM, i.e. the scalp
    assert wall.master[-1, 3] - contact < 0.5 * (plain.master[-1, 3] - contact)


def test_wrist_at_entry_puts_the_rcm_on_the_scalp_point():
    from stimnav.robots.teleop.live import wrist_at_entry

    entry, inward = np.array([-40.0, -10.0, 80.0]), np.array([0.45, 0.1, -0.9])
    w = wrist_at_entry(entry, inward)
    n = inward / np.linalg.norm(inward)
    for q in ([0, 0, 0, 0.0], [0.3, -0.2, 0.5, 0.0], [0.0, 0.0, 0.0, 5.0]):
        head_from_tool = w.head_from_robot @ w.fk(np.array(q))
        p, z = head_from_tool[:3, 3], head_from_tool[:3, 2]
        d = p - entry
        assert np.linalg.norm(d - np.dot(d, z) * z) < 1e-9  # the probe axis passes through the entry point
    home = w.head_from_robot @ w.fk(np.array([0, 0, 0, 5.0]))
    assert np.allclose(home[:3, 2], n) and np.allclose(home[:3, 3], entry + 5.0 * n)
