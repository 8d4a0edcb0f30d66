"""Per-call costs of the aiming view and the manual operator model (plain script).

    python benchmarks/bench_aiming.py [--browser]

aiming_errors (one live frame), the bullseye image, one MRI reslice along the tool axis
(0.5 mm, 100 x 100 mm, Colin27), one simulated manual trial (60 s limit), and the whole
kim2016-manual-vs-robot experiment.

--browser (headless chromium, /usr/bin/chromium): the aiming view's latency, from the
tracker frame the view measured (its wall-clock time on the server) to the moment the page
shows that frame's readout (`#aiming-readout`'s data-seq, seen by a MutationObserver, on
the page's clock: the same machine's epoch clock), while the hand moves; and the live
pose stream's rate at the page while a robot follows the head with a 335 Hz tracker.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks._timing import fmt, per_call  # noqa: E402


def main() -> None:
    from stimnav.app.aiming_draw import bullseye, reslice_along_axis
    from stimnav.app.slices import default_window
    from stimnav.planning.placement.aiming import AimingTolerance, aiming_errors
    from stimnav.planning.subject.model import load_subject
    from stimnav.robots.experiments.manual_vs_robot import kim2016_manual_vs_robot
    from stimnav.robots.sim.manual import Operator
    from stimnav.registration.frames import exp_so3, make_pose

    P = make_pose(exp_so3(np.array([2.6, 0.3, 0.2])), np.array([-40.0, -20.0, 60.0]))
    L = P @ make_pose(exp_so3(np.array([0.05, -0.03, 0.1])), np.array([3.0, -2.0, 1.0]))
    tol = AimingTolerance()
    e = aiming_errors(P, L, tolerance=tol)
    print(f"aiming_errors:              {fmt(per_call(lambda: aiming_errors(P, L, tolerance=tol)))} per frame")
    print(f"bullseye image (310x260):   {fmt(per_call(lambda: bullseye(P, L, e, tol, P[:3, 3])))} per frame")
    vol = load_subject("colin27").volume
    win = default_window(vol)
    print(f"reslice along axis (0.5 mm, 201x201): "
          f"{fmt(per_call(lambda: reslice_along_axis(vol, L, win, 0, spacing_mm=0.5, target_mm=P[:3, 3], planned=P)))} per plane")
    op = Operator(seed=0)
    print(f"one manual trial (60 s):    {fmt(per_call(lambda: op.run(P, time_limit_s=60.0)))}")
    t = time.perf_counter()
    out = kim2016_manual_vs_robot(repetitions=5, operators=5)
    print(f"kim2016-manual-vs-robot (5 robot visits/target/strategy, 5 operators): {time.perf_counter() - t:.1f} s")
    for c in out["conditions"]:
        print(f"  {c['label']:20s} {c['position_mm']:6.2f} mm {c['angle_deg']:6.2f} deg   "
              f"(paper {c['paper_position_mm']} mm / {c['paper_angle_deg']} deg, n = {c['n']})")


def _aiming_run(app, browser, uncapped: bool, seconds: float) -> None:
    """One page: the aiming view's frame-to-readout latency while the hand moves."""
    from stimnav.app.controllers.aiming import AimingController
    from stimnav.registration.frames import exp_so3, make_pose
    from tests.app_harness import UNCAPPED_JS, VIEWPORT

    before = set(app.clients)
    ctx = browser.new_context(viewport=VIEWPORT)
    if uncapped:
        ctx.add_init_script(UNCAPPED_JS)
    page = ctx.new_page()
    page.goto(app.url)
    t_wait = time.perf_counter()
    while not set(app.clients) - before and time.perf_counter() - t_wait < 60.0:  # this page's panels built
        time.sleep(0.05)
    page.get_by_role("tab", name="Aiming").click()
    page.locator("#aiming-readout").wait_for(timeout=60000)
    ctl = AimingController.of(app)
    sent: dict[int, float] = {}
    measure = ctl.measure

    def timed(t=None):
        f = measure(t)
        sent[f.seq] = time.time()  # the frame's wall-clock time on the server
        return f

    ctl.measure = timed
    page.evaluate("""() => { window.__shown = [];
      const seen = new Set();
      new MutationObserver(() => { const el = document.querySelector('#aiming-readout');
        if (!el) return; const s = +el.dataset.seq;
        if (!seen.has(s)) { seen.add(s); window.__shown.push([s, performance.timeOrigin + performance.now()]); } })
      .observe(document.body, {subtree: true, childList: true, attributes: true}); }""")
    planned = app.plan.pose_for(app.session.state.selected).image_from_tool
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < seconds:  # the operator's hand moving near the plan
        a = time.perf_counter() - t0
        ctl.move_hand(np.asarray(planned) @ make_pose(exp_so3([0.0, 0.0, 0.2 * np.sin(a)]),
                                                      [3.0 * np.sin(2 * a), 2.0 * np.cos(a), 0.0]))
        page.wait_for_timeout(20)
    shown = page.evaluate("() => window.__shown")
    ctl.measure = measure
    lat = np.array([ms / 1000.0 - sent[s] for s, ms in shown if s in sent]) * 1e3
    span = (shown[-1][1] - shown[0][1]) / 1000.0 if len(shown) > 1 else float("nan")
    what = "3D view drawn every frame (software WebGL)" if uncapped else "3D view drawn every 500 ms"
    print(f"aiming view, {what}: tracker frame -> readout shown in the page: mean {lat.mean():.0f} ms, p95 "
          f"{np.percentile(lat, 95):.0f} ms, max {lat.max():.0f} ms over {len(lat)} frames "
          f"({(len(shown) - 1) / span:.1f} readouts/s of the view's 10 Hz)")
    ctx.close()


def aiming_latency(seconds: float = 10.0) -> None:
    import tempfile

    from playwright.sync_api import sync_playwright

    from stimnav.app.server import AppConfig, StimnavApp
    from tests.app_harness import CHROMIUM, CHROMIUM_ARGS

    from benchmarks.bench_app_browser import run_stream_rate

    with tempfile.TemporaryDirectory() as tmp, sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        app = StimnavApp(AppConfig(port=0, session_dir=Path(tmp) / "s"))
        try:
            app.session.add_target(np.array([-40.0, -20.0, 60.0]), surface="cortex")
            app.targets.changed()
            app.plan.build()
            for uncapped in (True, False):
                _aiming_run(app, browser, uncapped, seconds)
        finally:
            app.stop()
        app = StimnavApp(AppConfig(port=0, session_dir=Path(tmp) / "r"))
        try:
            app.run.set_tracker("Atracsys-like, 335 Hz / 5 ms", True)
            print(f"live pose stream at the page while the robot follows the head (335 Hz tracker): "
                  f"{run_stream_rate(browser, app, 8.0):.1f} Hz")
        finally:
            app.stop()
        browser.close()


if __name__ == "__main__":
    import argparse

    ap = argparse.ArgumentParser()
    ap.add_argument("--browser", action="store_true", help="only the browser measurements")
    if ap.parse_args().browser:
        aiming_latency()
    else:
        main()
