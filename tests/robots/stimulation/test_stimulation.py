"""Issue 18: the stimulator's gate, the MEP model, threshold hunting, hotspot search, map
statistics, LSL inputs and the sample exports (robots/stimulation/, app/tms_motor.py)."""

from __future__ import annotations

import math
import uuid

import numpy as np
import pytest
from scipy.special import ndtr

from stimnav.registration.frames import axis_angle, make_pose
from stimnav.robots.control.supervisor import Supervisor
from stimnav.robots.io.record import SessionRecord, read_record
from stimnav.robots.models.registry import get_robot
from stimnav.robots.stimulation import hotspot as hs
from stimnav.robots.stimulation import mapping, threshold
from stimnav.robots.stimulation.gate import PulseGate, StimulationTolerance, pose_error
from stimnav.robots.stimulation.mep import MepModel
from stimnav.robots.stimulation.stimulator import Protocol, Stimulator

TARGET = make_pose(axis_angle([0.3, 1.0, 0.2], 0.7), np.array([-40.0, -20.0, 75.0]))


def _offset(T, dx_mm=0.0, angle_deg=0.0):
    out = np.array(T)
    out[:3, 3] += T[:3, :3] @ np.array([dx_mm, 0.0, 0.0])
    out[:3, :3] = T[:3, :3] @ axis_angle([1.0, 0.0, 0.0], math.radians(angle_deg))
    return out


def test_no_pulse_fires_outside_tolerance_when_the_tool_leaves_mid_train(tmp_path):
    # a 10-pulse 5 Hz train; the tool drifts 0.5 mm per pulse from pulse 3 on and tips 1 deg
    # per pulse from pulse 6: pulses must stop firing exactly when either error passes 2 mm / 2 deg
    sup = Supervisor(get_robot("zorn2012"))
    pose = {"T": TARGET}
    rec = SessionRecord(tmp_path / "r.jsonl")
    stim = Stimulator(PulseGate(sup), lambda: pose["T"], respond=lambda p: {"amplitude_uv": 100.0}, record=rec)
    stim.set_target(TARGET, "t")
    stim.set_intensity(50.0)
    truth = []

    def move(i, t):
        d, a = max(0, i - 2) * 0.5, max(0, i - 5) * 1.0
        pose["T"] = _offset(TARGET, d, a)
        truth.append(pose_error(TARGET, pose["T"]))

    out = stim.run(Protocol.train(10, 5.0), before_pulse=move)
    rec.close(None)
    expect = [d <= 2.0 and a <= 2.0 for d, a in truth]
    assert [s.fired for s in out] == expect
    assert expect[:3] == [True] * 3 and not all(expect)  # the test does cross the tolerance
    for s, (d, a) in zip(out, truth):
        assert math.isclose(s.position_error_mm, d, abs_tol=1e-9)
        if not s.fired:
            assert s.reason.startswith("off target") and s.response == {}
    assert [e["t"] for e in read_record(tmp_path / "r.jsonl").entries[1:]] == pytest.approx([0.2 * i for i in range(10)])
    kinds = [e["kind"] for e in read_record(tmp_path / "r.jsonl").entries[1:]]
    assert kinds == ["pulse" if f else "pulse_refused" for f in expect]


def test_a_stopped_supervisor_refuses_every_pulse_with_its_reason():
    sup = Supervisor(get_robot("zorn2012"))
    stim = Stimulator(PulseGate(sup), lambda: TARGET)
    stim.set_target(TARGET)
    assert stim.fire(0.0).fired
    sup.operator_stop(1.0, "test")
    s = stim.fire(2.0)
    assert not s.fired and "supervisor stopped" in s.reason and "operator" in s.reason
    stim.tool_pose = lambda: None
    sup.reset(3.0, "tester")
    assert stim.fire(4.0).reason == "tool pose unknown (not tracked)"
    with pytest.raises(ValueError, match="tolerance"):
        StimulationTolerance(position_mm=0.0)


def test_mep_model_threshold_is_where_half_the_pulses_pass_50_uv():
    m = MepModel.sample(3, [0, 0, 0], [1, 0, 0])
    thr = m.threshold_v_m()
    hits = [m.respond(thr)["mep"] for _ in range(6000)]
    assert abs(np.mean(hits) - 0.5) < 0.025
    below = [m.respond(0.85 * thr)["mep"] for _ in range(2000)]
    above = [m.respond(1.15 * thr)["mep"] for _ in range(2000)]
    assert np.mean(below) < 0.15 and np.mean(above) > 0.85
    # the direction matters: a field across the preferred direction does nothing
    assert m.effective_field(np.array([0.0, 80.0, 0.0])) == 0.0


def _psychometric(t_true, seed):
    rng = np.random.default_rng(seed)
    return lambda i: bool(rng.random() < ndtr((i - t_true) / (0.07 * t_true)))


@pytest.mark.slow
def test_ml_pest_finds_a_known_threshold_in_20_pulses_better_than_5_of_10():
    pe, rf, rfn = [], [], []
    for seed in range(60):
        t_true = 35.0 + (seed % 7) * 4.0
        r = threshold.ml_pest(_psychometric(t_true, seed), pulses=20)
        assert r.pulses == 20 and len(r.trials) == 20
        pe.append(abs(r.estimate_pct - t_true))
        q = threshold.relative_frequency(_psychometric(t_true, 1000 + seed), start_pct=t_true + 12)
        rf.append(q.estimate_pct - t_true)
        rfn.append(q.pulses)
    assert np.median(pe) <= 2.0
    assert np.median(rfn) > 20
    # 5 of 10 sits at P = 0.5 up to its 1-2 % steps
    assert abs(np.median(rf)) <= 2.0


def test_hotspot_search_finds_a_known_peak_and_orientation():
    peak, best_angle = np.array([4.0, -3.0]), 12.0
    errs, aerrs = [], []
    for seed in range(6):
        rng = np.random.default_rng(seed)

        def measure(u, v, a):
            r2 = (u - peak[0]) ** 2 + (v - peak[1]) ** 2
            mean = 1500.0 * math.exp(-r2 / (2 * 9.0 ** 2)) * math.cos(math.radians(a - best_angle)) ** 4
            return mean * math.exp(0.3 * rng.standard_normal()) + 5.0

        res = hs.search(measure, lambda: None, 50.0)
        errs.append(math.hypot(res.u_mm - peak[0], res.v_mm - peak[1]))
        aerrs.append(abs(res.angle_deg - best_angle))
        assert res.pulses == sum(len(s["amplitudes_uv"]) for s in res.sites)
    # the coarse grid alone is 7.5 mm apart; the refinement must do much better than that
    assert np.median(errs) < 1.5 and max(errs) < 3.0, errs
    assert np.median(aerrs) < 8.0, aerrs


@pytest.mark.slow
def test_hotspot_search_starts_where_it_is_told():
    """A search started at a named site (issue 29: `--position C3`) lays its grid, and bounds
    its peak, around that site: a peak 30 mm from the origin is found from a start beside it;
    from the origin the search stops at its grid's corner, 15 mm out."""
    peak = np.array([24.0, -18.0])
    rng = np.random.default_rng(3)

    def measure(u, v, a):
        r2 = (u - peak[0]) ** 2 + (v - peak[1]) ** 2
        return 1500.0 * math.exp(-r2 / (2 * 9.0 ** 2)) * math.cos(math.radians(a)) ** 4 * math.exp(0.3 * rng.standard_normal()) + 5.0

    near = hs.search(measure, lambda: None, 50.0, centre_uv=(20.0, -14.0))
    assert math.hypot(near.u_mm - peak[0], near.v_mm - peak[1]) < 3.0
    coarse = [s for s in near.sites if s["stage"] == "coarse"]
    assert np.allclose(np.mean([[s["u_mm"], s["v_mm"]] for s in coarse], axis=0), [20.0, -14.0])
    far = hs.search(measure, lambda: None, 50.0)
    assert (far.u_mm, far.v_mm) == (15.0, -15.0)  # from the origin: held at its grid's corner


def test_map_centre_of_gravity_and_area_on_a_known_map():
    g = np.arange(-20.0, 20.1, 1.0)
    uu, vv = np.meshgrid(g, g)
    uv = np.c_[uu.ravel(), vv.ravel()]
    R = 12.0
    a = np.maximum(0.0, 1.0 - np.hypot(uv[:, 0] - 3, uv[:, 1] + 2) / R) * 1000.0  # a cone at (3, -2)
    pts = np.c_[uv, np.zeros(len(uv))]
    assert np.allclose(mapping.centre_of_gravity(pts, a)[:2], [3.0, -2.0], atol=1e-9)
    area = mapping.map_area(uv, a, 1.0)
    assert area["area_mm2"] == pytest.approx(math.pi * (0.9 * R) ** 2, rel=0.03)  # > 10 % of the peak
    with pytest.raises(ValueError, match="no responses"):
        mapping.centre_of_gravity(pts, np.zeros(len(pts)))


@pytest.mark.slow
def test_lsl_emg_and_trigger_markers_over_a_loopback_outlet(tmp_path):
    import pylsl

    tag = uuid.uuid4().hex[:8]
    fs = 2000.0
    emg_out = pylsl.StreamOutlet(pylsl.StreamInfo(f"emg-{tag}", "EMG", 1, fs, "float32", f"emg-{tag}"))
    mk_out = pylsl.StreamOutlet(pylsl.StreamInfo(f"mk-{tag}", "Markers", 1, 0, "string", f"mk-{tag}"))
    from stimnav.robots.stimulation.lsl import LslEmg

    emg = LslEmg(emg_name=f"emg-{tag}", marker_name=f"mk-{tag}", timeout_s=10.0)
    stim = Stimulator(PulseGate(None), lambda: TARGET, respond=emg.respond_to)
    stim.set_target(TARGET)
    t0 = pylsl.local_clock()
    amps = [800.0, 30.0]  # a 0.8 mV MEP, then none (below the criterion)
    n = int(2.0 * fs)
    ts = t0 + np.arange(n) / fs
    x = np.random.default_rng(0).normal(0.0, 1.0, n)  # uV noise
    for k, a in enumerate(amps):
        tk = t0 + 0.4 + 0.8 * k
        w = (ts > tk + 0.022) & (ts < tk + 0.034)
        x[w] += 0.5 * a * np.sin(2 * np.pi * (ts[w] - tk - 0.022) / 0.012)
        mk_out.push_sample(["pulse"], tk)
    emg_out.push_chunk([[float(v)] for v in x], list(ts))
    got = []
    for _ in range(2):
        got += emg.pump(stim, timeout_s=5.0)
    assert len(got) == 2 and all(s.source == "external-trigger" for s in got)
    assert got[0].t == pytest.approx(t0 + 0.4, abs=1e-3)
    assert got[0].response["amplitude_uv"] == pytest.approx(800.0, rel=0.02) and got[0].response["mep"]
    assert got[1].response["amplitude_uv"] == pytest.approx(30.0, rel=0.25) and not got[1].response["mep"]


def test_samples_export_to_localite_and_brainsight(tmp_path):
    from stimnav.app.tms_motor import export_samples
    from stimnav.planning.plan.formats import brainsight, localite

    poses = [_offset(TARGET, 0.3 * i, 0.2 * i) for i in range(4)]
    it = iter(poses)
    stim = Stimulator(PulseGate(None), lambda: next(it),
                      respond=lambda p: {"amplitude_uv": 100.0 + p.seq, "mep": True})
    stim.set_target(TARGET, "hotspot")
    for i in range(4):
        stim.set_intensity(40.0 + i)
        stim.fire(5.0 * (i + 1))
    files = export_samples(stim.samples, tmp_path, {"hotspot": TARGET})
    lo = localite.read(files["localite_trigger_markers"])
    assert len(lo.samples) == 4
    for s, p in zip(lo.samples, stim.samples):
        assert np.allclose(s.image_from_tool, p.image_from_tool, atol=1e-6)
        assert s.intensity_pct_mso == pytest.approx(p.intensity_pct_mso)
        assert s.response_uv == pytest.approx(p.response["amplitude_uv"])
        assert s.didt_a_per_us == pytest.approx(p.didt_a_per_us)
        assert s.time_s == pytest.approx(p.t)
    bs = brainsight.read(files["brainsight"])
    assert [p.name for p in bs.poses] == ["hotspot"]
    assert len(bs.samples) == 4
    for s, p in zip(bs.samples, stim.samples):
        assert np.allclose(s.image_from_tool, p.image_from_tool, atol=1e-6)
        assert s.intensity_pct_mso == pytest.approx(p.intensity_pct_mso)
    assert (tmp_path / "samples.csv").read_text().count("\n") == 5


def test_protocols_time_their_pulses():
    assert Protocol.train(4, 20.0).times_s == pytest.approx((0.0, 0.05, 0.1, 0.15))
    assert Protocol.at_times([0.0, 0.5, 1.25]).times_s == (0.0, 0.5, 1.25)  # e.g. planning.placement.paths' Path.time_s
    for bad in ([1.0, 0.5], [], [0.0, float("nan")]):
        with pytest.raises(ValueError, match="pulse times"):
            Protocol.at_times(bad)
    with pytest.raises(ValueError, match="train"):
        Protocol.train(0, 5.0)
    stim = Stimulator(PulseGate(None), lambda: TARGET)
    stim.set_target(TARGET)
    out = stim.run(Protocol.train(3, 10.0), t0=2.0)
    assert [s.t for s in out] == pytest.approx([2.0, 2.1, 2.2]) and all(s.source == "protocol" for s in out)
    with pytest.raises(ValueError, match="intensity"):
        stim.set_intensity(120.0)
