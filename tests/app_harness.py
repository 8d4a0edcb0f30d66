"""Browser test harness: the app in-process on 127.0.0.1:0, Debian's chromium via Playwright.

Waits are on events (server-side client-ready condition, page selectors, the client's scene
tree in `window.__viserMutable`), never fixed sleeps. Screenshots go to test-artifacts/ when
STIMNAV_TEST_SHOTS=1.
Import the fixtures into a test module with `from tests.app_harness import *  # noqa`.

Every page draws its 3D view at most every FRAME_MS, at a quarter of the pixel ratio, and
applies the server's messages as they come. viser's client draws on demand (a frame for each
batch of messages, and a 1 s heartbeat), and the live room sends a few batches a second, so an
open page kept drawing: ~0.23 of a core of chromium an idle page, a frame of the app's scene
~75 ms of SwiftShader CPU at a quarter of the pixel ratio. Only three.js's render loop is
capped (other animation-frame callbacks, Playwright's polls and the GUI's, run as they would),
and the page reads as hidden: viser's client then applies every batch at once instead of at
the next frame, as it does for a background tab. Measured on one idle page: 0.08 of a core,
a GUI or scene-tree update seen in 0.02-0.17 s (0.09-1.04 s with every frame capped at 0.5 s).
Poses and the camera reach three.js's objects at the next frame: `wait_frames` draws one now.

A test process launches one chromium, and `open_page` opens its pages in one browser context
of that process (its other contexts are each test's own): a page there shares the renderer
process, and the script V8 has compiled, of the pages before it, so it loads for about half the
CPU. Each page is still its own viser client. A module's pages and contexts are closed at its end.
"""

from __future__ import annotations

import atexit
import math
import os
import struct
import time
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
ARTIFACTS = REPO / "test-artifacts"
CHROMIUM = os.environ.get("STIMNAV_CHROMIUM", "/usr/bin/chromium")
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
    "--disable-quic",
    # pages of one site (127.0.0.1, whatever the port) share a renderer process: a page opened
    # beside or after another of the shared context costs ~2.5 CPU-s of chromium, not ~5
    "--process-per-site",
]
VIEWPORT = {"width": 1400, "height": 900}
FRAME_MS = 2000
# Runs before the page's scripts: three.js's render loop (react-three-fiber's, the one callback
# that reads `frameloop`) at most every window.__stimnavFrameMs, the page hidden while it is capped,
# and viser's own fixedDpr setting, read from the address at start-up.
FRAME_CAP_JS = """
(() => {
  window.__stimnavFrameMs = window.__stimnavUncapped ? 0 : %d;  // UNCAPPED_JS may run before or after this
  window.__stimnavFrames = 0;
  const q = new URLSearchParams(location.search);
  if (location.protocol.startsWith('http') && !q.has('fixedDpr')) {
    q.set('fixedDpr', '0.25');
    history.replaceState(history.state, '', location.pathname + '?' + q.toString() + location.hash);
  }
  const capped = () => window.__stimnavFrameMs > 0;
  for (const [k, v] of [['hidden', true], ['visibilityState', 'hidden']]) {
    const own = Object.getOwnPropertyDescriptor(Document.prototype, k);
    Object.defineProperty(document, k, { get() { return capped() ? v : own.get.call(this); } });
  }
  const raf = window.requestAnimationFrame.bind(window), caf = window.cancelAnimationFrame.bind(window);
  const isLoop = new WeakMap();
  const loop = cb => { let v = isLoop.get(cb); if (v === undefined) { v = String(cb).includes('frameloop'); isLoop.set(cb, v); } return v; };
  const pending = new Map();
  let next = 1, last = 0;
  window.requestAnimationFrame = cb => {
    if (!loop(cb)) return -raf(cb);
    const id = next++, st = {};
    st.go = () => { clearTimeout(st.timer); st.raf = raf(t => { pending.delete(id); last = performance.now(); window.__stimnavFrames++; cb(t); }); };
    const wait = last + window.__stimnavFrameMs - performance.now();
    if (wait > 0) st.timer = setTimeout(st.go, wait); else st.go();
    pending.set(id, st);
    return id;
  };
  window.cancelAnimationFrame = id => {
    if (id < 0) return caf(-id);
    const st = pending.get(id);
    if (!st) return;
    clearTimeout(st.timer);
    if (st.raf) caf(st.raf);
    pending.delete(id);
  };
  // keyframe animations (the build's striped progress bar, spinners) stand still: each kept
  // the page repainting in software, ~0.25 of a core a page through a whole subject build
  const still = () => { const st = document.createElement('style');
    st.textContent = '*, *::before, *::after { animation-play-state: paused !important; }';
    document.head.appendChild(st); };
  if (document.head) still(); else document.addEventListener('DOMContentLoaded', still);
  // a frame now: the waiting render loop goes at once, and viser is asked for one
  window.__stimnavDraw = () => {
    for (const st of pending.values()) if (!st.raf) st.go();
    const m = window.__viserMutable;
    if (m && m.requestRender) m.requestRender();
  };
})();
""" % FRAME_MS
# For a page that is the live display under test (the aiming view): frames uncapped. A page's
# init scripts and its context's run in no set order, so either way round the cap ends at 0.
UNCAPPED_JS = "window.__stimnavUncapped = true; window.__stimnavFrameMs = 0;"


SHOTS = os.environ.get("STIMNAV_TEST_SHOTS", "") not in ("", "0")


def shot(page, name: str) -> Path | None:
    """test-artifacts/NAME.png of the page as it is now, with STIMNAV_TEST_SHOTS=1 (the README's
    and docs/walkthrough.md's pictures come from these); else nothing: a shot cost ~0.6 CPU-s of
    chromium (two frames drawn, the page captured and encoded), 41 of them a run, and no test
    reads them."""
    if not SHOTS:
        return None
    ARTIFACTS.mkdir(exist_ok=True)
    p = ARTIFACTS / f"{name}.png"
    if page.evaluate("() => window.__viserMutable !== undefined"):
        wait_frames(page, 2)  # the 3D view as it is now, not as of the last capped frame
    page.screenshot(path=str(p))
    return p


_CHROMIUM: dict = {}  # this test process's one chromium and its Playwright driver


def _chromium():
    """One chromium a test process, launched at its first browser module: a launch with its
    Playwright driver costs ~1.6 CPU-s, and 23 modules each launched their own."""
    if "browser" not in _CHROMIUM:
        from playwright.sync_api import sync_playwright

        pw = sync_playwright().start()
        _CHROMIUM["playwright"] = pw
        _CHROMIUM["browser"] = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        atexit.register(_close_chromium)
    return _CHROMIUM["browser"]


# An empty page of the site 127.0.0.1 that stays open in the shared context: with
# --process-per-site it keeps that site's renderer process alive between a test's closed page
# and the next one, so each page does not start a renderer and compile viser's client afresh.
# Playwright answers its address itself (no server; port 9 is never listened on here).
KEEPALIVE_URL = "http://127.0.0.1:9/stimnav-keepalive"


def _shared_context():
    """open_page's context, made at the process's first open_page and again if a test closed it."""
    ctx = _CHROMIUM.get("context")
    if ctx is None:
        ctx = _chromium().new_context(viewport=VIEWPORT, accept_downloads=True)
        ctx.add_init_script(FRAME_CAP_JS)
        ctx.on("close", lambda _: _CHROMIUM.pop("context", None))
        _CHROMIUM["context"] = ctx
        keep = ctx.new_page()
        keep.route(KEEPALIVE_URL, lambda route: route.fulfill(status=200, content_type="text/html", body="<!doctype html><title>keep</title>"))
        keep.goto(KEEPALIVE_URL)
    return ctx


def _close_chromium() -> None:
    b, pw = _CHROMIUM.pop("browser", None), _CHROMIUM.pop("playwright", None)
    for close in (b and b.close, pw and pw.stop):
        try:
            if close:
                close()
        except Exception:  # the driver may be gone already at interpreter exit
            pass


@pytest.fixture(scope="module")
def browser():
    """The process's chromium for one module: every page and context the module opened is closed
    at its end, so modules stay apart as they did with a browser each (an open page draws and
    keeps its app's server busy)."""
    if not Path(CHROMIUM).exists():
        pytest.skip(f"no chromium at {CHROMIUM} (apt install chromium, or set STIMNAV_CHROMIUM)")
    b = CappedBrowser(_chromium())
    yield b
    b.close_contexts()


class CappedBrowser:
    """The Playwright browser, whose every context runs FRAME_CAP_JS in its pages."""

    def __init__(self, browser):
        self._browser = browser
        self._contexts: list = []
        self._pages: list = []

    def shared_page(self):
        """A new page in the process's shared context (open_page's), closed at the module's end."""
        page = _shared_context().new_page()
        self._pages.append(page)
        return page

    def new_context(self, **kw):
        """A new context, closed at the module's end if its test has not closed it."""
        ctx = self._browser.new_context(**kw)
        ctx.add_init_script(FRAME_CAP_JS)
        self._contexts.append(ctx)
        return ctx

    def close_contexts(self) -> None:
        for page in self._pages:
            try:
                page.close()
            except Exception:  # closed by its test already
                pass
        self._pages.clear()
        for ctx in list(self._contexts):
            try:
                ctx.close()
            except Exception:  # closed by its test already
                pass
        self._contexts.clear()

    def __getattr__(self, name):
        return getattr(self._browser, name)


def start_app(tmp_dir: Path, **kw):
    from stimnav.app.server import AppConfig, StimnavApp

    return StimnavApp(AppConfig(port=0, session_dir=tmp_dir / "session", **kw))


def running_app(tmp_path_factory, name: str, **kw):
    """A module's app, for a fixture to `yield from`: started in a fresh folder, stopped after
    the module's tests, and no bug papered over meanwhile (no internal errors)."""
    a = start_app(tmp_path_factory.mktemp(name), **kw)
    yield a
    a.stop()
    assert a.internal_errors == [], a.internal_errors


@pytest.fixture(scope="module")
def app(tmp_path_factory):
    # Robot runs at 3x real time: a closed loop (~7 simulated seconds) takes ~2.5 s here.
    yield from running_app(tmp_path_factory, "app", sim_speed=3.0)


def open_page(browser, app, n_expected: int, record_ws: bool = False):
    """A new page on the app, in the process's shared context; returns (page, its ClientUI,
    websocket frames list). `n_expected` is the number of browsers connected once this one is.
    Close it with `page.close()`."""
    page = browser.shared_page()
    frames: list[tuple[float, bytes]] = []
    if record_ws:
        page.on("websocket", lambda ws: ws.on("framereceived", lambda payload: frames.append((time.perf_counter(), payload))))
    before = set(app.clients)
    page.goto(app.url)
    deadline = time.monotonic() + 30.0
    while True:  # a browser that went just before may still be counted: wait for this one
        app.wait_clients(n_expected)
        new = [ui for cid, ui in app.clients.items() if cid not in before]
        if new or time.monotonic() > deadline:
            break
        time.sleep(0.02)
    assert len(new) == 1, f"expected one new browser, got {len(new)}"
    ui = new[0]
    wait_scene_node(page, "/subject/skin")
    page.get_by_text("Targets", exact=True).first.wait_for()
    return page, ui, frames


def wait_scene_node(page, name: str, timeout_ms: float = 30000) -> None:
    page.wait_for_function(
        "n => !!(window.__viserMutable && window.__viserMutable.nodeRefFromName[n])", arg=name, timeout=timeout_ms
    )


def wait_frames(page, n: int = 2) -> None:
    """Let the page's 3D view draw n frames now (an event, not a sleep), the frame cap lifted:
    the poses and camera it has received are then on three.js's objects and on screen."""
    page.evaluate(
        """n => new Promise(r => { const cap = window.__stimnavFrameMs; window.__stimnavFrameMs = 0;
             const f0 = window.__stimnavFrames;
             const f = () => { if (window.__stimnavFrames >= f0 + n) { window.__stimnavFrameMs = cap; r(); }
                               else { window.__stimnavDraw(); requestAnimationFrame(f); } };
             f(); })""", n
    )


def wait_camera(client, timeout: float = 20.0, view=None) -> None:
    """The browser's camera reported, at its start view: a first report 5 mm from the origin is
    viser's client having dropped the initial position (the app sets it then:
    StimnavApp._start_camera), and the next report is the view. With `view` (a camera with
    `position` and `look_at`), until the report is that view within 1 mm: a client can drop the
    point looked at alone, and the app's correction comes a report later."""
    t0 = time.monotonic()
    while True:
        st = client.camera._state
        if st.update_timestamp != 0.0 and np.linalg.norm(st.position) > 10.0:
            if view is None:
                return
            if max(np.linalg.norm(np.asarray(st.position) - view.position),
                   np.linalg.norm(np.asarray(st.look_at) - view.look_at)) < 1.0:
                return
        if time.monotonic() - t0 > timeout:
            raise TimeoutError(f"the browser never reported its camera at a start view (it is at {st.position})")
        time.sleep(0.01)


def project(client, point_mm: np.ndarray) -> tuple[float, float]:
    """Screen (CSS px) of a world point, from the camera the browser reports: pinhole model,
    OpenCV camera axes (viser's convention: z forward, y down), vertical field of view."""
    import viser.transforms as vtf

    cam = client.camera
    R = vtf.SO3(np.asarray(cam.wxyz)).as_matrix()  # world_from_camera rotation
    pc = R.T @ (np.asarray(point_mm, float) - np.asarray(cam.position))
    if pc[2] <= 0:
        raise ValueError("point is behind the camera")
    W, H = cam.image_width, cam.image_height
    f = 0.5 * H / math.tan(0.5 * cam.fov)
    return W / 2 + f * pc[0] / pc[2], H / 2 + f * pc[1] / pc[2]


def page_xy(page, client, point_mm: np.ndarray) -> tuple[float, float]:
    """Page coordinates (CSS px) of a world point, for a mouse event. The camera reports its
    render size, which is below the canvas's CSS size (FRAME_CAP_JS's fixedDpr, and viser's
    own adaptive resolution when frames are slow), so the projection is scaled to the canvas
    as laid out."""
    left, top, w, h = canvas_rect(page)
    u, v = project(client, point_mm)
    cam = client.camera
    sx, sy = w / cam.image_width, h / cam.image_height
    assert abs(sx - sy) < 0.02 * sx, (w, h, cam.image_width, cam.image_height)  # the same view, only scaled
    return left + u * sx, top + v * sy


def decode_viser_frame(payload: bytes) -> list[dict]:
    """The messages in one viser websocket frame (header, zstd msgpack; see viser.infra)."""
    import msgspec
    import zstandard

    if not isinstance(payload, (bytes, bytearray)) or len(payload) < 16:
        return []
    raw_len, comp_len = struct.unpack("<QQ", payload[:16])
    inner = zstandard.ZstdDecompressor().decompress(payload[16 : 16 + comp_len], max_output_size=raw_len)
    return list(msgspec.msgpack.decode(inner).get("messages", []))


def canvas_rect(page) -> tuple[float, float, float, float]:
    return tuple(
        page.evaluate("() => { const r = window.__viserMutable.canvas.getBoundingClientRect(); return [r.left, r.top, r.width, r.height]; }")
    )


def visible_skin_point(app, client, toward_mm) -> np.ndarray:
    """A skin vertex near `toward_mm` that the camera sees unobstructed: the first skin hit of
    the ray from the camera to the vertex is the vertex itself (ground truth for a click)."""
    from stimnav.app.picking import first_hit

    skin = app.meshes["skin"]
    cam = np.asarray(client.camera.position)
    d = np.linalg.norm(skin.vertices - np.asarray(toward_mm), axis=1)
    for i in np.argsort(d)[:50]:
        v = skin.vertices[i]
        n = skin.vertex_normals[i]
        ray = v - cam
        if n @ (-ray / np.linalg.norm(ray)) < 0.7:
            continue
        hit = first_hit(skin, cam, ray)
        if hit is not None and np.linalg.norm(hit - v) < 0.1:
            return v.copy()
    raise AssertionError(f"no unobstructed skin vertex near {toward_mm} (camera at {cam}, looking at {client.camera.look_at}, {client.camera.image_width}x{client.camera.image_height})")


def select_option(page, label: str, option: str) -> None:
    """Choose `option` in the viser dropdown labelled `label` (a Mantine select)."""
    box = page.get_by_label(label, exact=True).first
    box.click()
    page.get_by_role("option", name=option, exact=True).click()


def upload(page, button_label: str, name: str, content: bytes) -> None:
    """Pick a file for a viser upload button (the browser's file chooser). The bytes go to a
    file first, which the local browser reads itself: passed as a buffer, a 34 MB DICOM zip took
    Playwright ~20 s to carry over its own pipe (8 MB: 2.7 s), and far longer beside a busy app.
    The browser reads the file as it sends it, so the files stay until the test run ends."""
    import atexit
    import shutil
    import tempfile

    button = page.get_by_role("button", name=button_label)
    button.wait_for()
    d = Path(tempfile.mkdtemp(prefix="stimnav-upload-"))
    atexit.register(shutil.rmtree, d, True)
    f = d / name
    f.write_bytes(content)
    with page.expect_file_chooser() as fc:
        button.click()
    fc.value.set_files(f)


def wait_notification(page, text: str, timeout_ms: float = 20000):
    loc = page.get_by_text(text).first
    loc.wait_for(timeout=timeout_ms)
    return loc


# Timestamps every message batch the page's viser client hands to the scene: the client reads
# the websocket in a worker (decoding there), which posts each received frame to the page.
# A test can wait for "n more" as an event and measure delivery in the browser itself.
WS_CLOCK_JS = """
(() => {
  window.__wsTimes = [];
  const Orig = window.Worker;
  window.Worker = function (...args) {
    const w = new Orig(...args);
    w.addEventListener('message', () => window.__wsTimes.push(performance.now()));
    return w;
  };
  window.Worker.prototype = Orig.prototype;
})();
"""
