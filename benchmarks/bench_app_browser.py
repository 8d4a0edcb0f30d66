"""The app in headless chromium (software WebGL): first-frame time in fresh browsers, with
and without the environment map, and the live pose stream's delivery rate at the browser.

    python benchmarks/bench_app_browser.py

First frame: from `page.goto` to the skin mesh present in the client's scene tree plus two
animation frames drawn after it. Delivery rate: websocket frames received by the browser
that carry the tool node's pose, per second, while the app streams a moving tool at 60 Hz.
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from stimnav.app.server import AppConfig, StimnavApp  # noqa: E402
from tests.app_harness import CHROMIUM, CHROMIUM_ARGS, VIEWPORT, decode_viser_frame, wait_frames, wait_scene_node  # noqa: E402


def first_frame(browser, app, n: int) -> list[float]:
    out = []
    for _ in range(n):
        ctx = browser.new_context(viewport=VIEWPORT)
        page = ctx.new_page()
        t0 = time.perf_counter()
        page.goto(app.url)
        wait_scene_node(page, "/subject/skin", 60000)
        wait_frames(page, 2)
        out.append(time.perf_counter() - t0)
        ctx.close()
    return out


def circle(t: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = [60.0 * np.cos(t), 60.0 * np.sin(t), 110.0]
    return T


def stream_rate(browser, app, seconds: float = 5.0) -> float:
    ctx = browser.new_context(viewport=VIEWPORT)
    page = ctx.new_page()
    frames: list[tuple[float, bytes]] = []
    page.on("websocket", lambda ws: ws.on("framereceived", lambda p: frames.append((time.perf_counter(), p))))
    page.goto(app.url)
    wait_scene_node(page, "/subject/skin", 60000)
    app.pose_source = circle
    page.wait_for_function("() => !!window.__viserMutable.nodeRefFromName['/tool']")
    n0 = len(frames)
    k0 = app.live.ticks
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        page.wait_for_timeout(100)  # lets Playwright deliver websocket events
    frames = frames[n0:]
    ticks_hz = (app.live.ticks - k0) / (time.perf_counter() - t0)
    app.pose_source = None
    ctx.close()
    hits = [ts for ts, p in frames if any(m.get("name") == "/tool" for m in decode_viser_frame(p))]
    rate = (len(hits) - 1) / (hits[-1] - hits[0]) if len(hits) > 1 else 0.0
    return rate, ticks_hz


def run_stream_rate(browser, app, seconds: float = 5.0):
    """Pose delivery while a real simulated robot run (closed loop, then following the head)
    drives the tool: frames carrying /tool per second at the browser."""
    for name in app.subject.landmarks:
        app.registration.acquire(name)
    app.registration.fit()
    app.session.add_target([-40.0, -20.0, 60.0], "cortex")
    app.plan.build()
    ctx = browser.new_context(viewport=VIEWPORT)
    page = ctx.new_page()
    frames: list[tuple[float, bytes]] = []
    page.on("websocket", lambda ws: ws.on("framereceived", lambda p: frames.append((time.perf_counter(), p))))
    page.goto(app.url)
    wait_scene_node(page, "/subject/skin", 60000)
    app.run.start("follow_head", app.session.state.selected)
    n0 = len(frames)
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        page.wait_for_timeout(100)
    app.stop_robot("benchmark done")
    got = frames[n0:]
    ctx.close()
    hits = [ts for ts, p in got if any(m.get("name") == "/tool" for m in decode_viser_frame(p))]
    return (len(hits) - 1) / (hits[-1] - hits[0]) if len(hits) > 1 else 0.0


def main() -> None:
    from playwright.sync_api import sync_playwright

    with tempfile.TemporaryDirectory() as tmp, sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        for env in (False, True):
            app = StimnavApp(AppConfig(port=0, session_dir=Path(tmp) / f"s{int(env)}", environment_map=env))
            try:
                ff = first_frame(browser, app, 3)
                print(f"first frame, environment map {'on ' if env else 'off'}: " + ", ".join(f"{x:.2f}" for x in ff) + f" s (median {np.median(ff):.2f} s)")
                if not env:
                    r, ticks = stream_rate(browser, app)
                    print(f"pose stream delivered to the browser: {r:.1f} Hz (live loop ran at {ticks:.1f} Hz, target 60 Hz)")
                    print(f"pose stream during a robot run (following the head): {run_stream_rate(browser, app):.1f} Hz")
            finally:
                app.stop()
        browser.close()


if __name__ == "__main__":
    main()
