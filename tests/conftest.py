"""Shared test fixtures: run the CLI as a user would, in its own process."""

from __future__ import annotations

import atexit
import fcntl
import json
import os
import select
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
DATA = Path(__file__).resolve().parent / "data"
# Real data nobody here made (../shared/reference beside the repo; CI lays it there too). Read it
# in place, never copy it into the repo. STIMNAV_REFERENCE overrides the location.
REFERENCE = Path(os.environ.get("STIMNAV_REFERENCE", REPO.parent / "shared" / "reference"))

# Under PYTHONDONTWRITEBYTECODE every test run (and every CLI run) compiles stimnav's ~280
# modules and rewrites the ~80 test files from source again: about 5 s a run, 0.3 s a CLI
# call. The tests write that bytecode where Python keeps it, in each source folder's
# __pycache__ (git ignores them; numba's caches are there too). Not under a pycache prefix:
# one hides the installed packages' own bytecode, so a fresh machine compiled the ~3600
# modules of numpy, scipy, ANTsPy, dask... from source in each of the first processes
# (13.2 CPU-s against 5.3 for the app's and the CLI's imports, measured). Python checks the
# bytecode against each source file's mtime, so an edit is always seen; the interpreters the
# tests start (the CLI, the app's build processes) inherit the setting.
if sys.flags.dont_write_bytecode:
    sys.dont_write_bytecode = False
    os.environ.pop("PYTHONDONTWRITEBYTECODE", None)


def reference(*parts: str) -> Path:
    """A file or folder of the shared reference data; a missing one fails the test (never a skip)."""
    p = REFERENCE.joinpath(*parts)
    if not p.exists():
        raise FileNotFoundError(f"reference data {p} is missing: lay shared/reference beside the repo or set STIMNAV_REFERENCE")
    return p


@dataclass
class CliResult:
    returncode: int
    stdout: str
    stderr: str

    def json(self):
        return json.loads(self.stdout)


def _cli_env() -> dict[str, str]:
    env = dict(os.environ, PYTHONPATH=str(REPO))
    env.pop("STIMNAV_DEBUG", None)
    return env


def run_cli_subprocess(*args: str, cwd: Path | None = None, timeout: float = 300) -> CliResult:
    """`python -m stimnav ARGS...` in a new interpreter, from this checkout (not whatever copy is installed)."""
    p = subprocess.run(
        [sys.executable, "-m", "stimnav", *map(str, args)],
        cwd=cwd or REPO,
        env=_cli_env(),
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    return CliResult(p.returncode, p.stdout, p.stderr)


class _Zygote:
    """`tests/cli_zygote.py`, started once: each run is a fork of an interpreter that has the
    third-party libraries imported (about 1.5 s a run saved) and none of stimnav's modules."""

    def __init__(self) -> None:
        self.proc: subprocess.Popen | None = None
        self.dir = Path(tempfile.mkdtemp(prefix="stimnav-cli-"))
        atexit.register(self.close)

    def _start(self) -> subprocess.Popen:
        if self.proc is None or self.proc.poll() is not None:
            self.proc = subprocess.Popen(
                [sys.executable, str(Path(__file__).with_name("cli_zygote.py"))],
                cwd=REPO, env=_cli_env(), stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, bufsize=1,
            )
        return self.proc

    def _reply(self, proc: subprocess.Popen, timeout: float | None) -> dict:
        if timeout is not None and not select.select([proc.stdout], [], [], timeout)[0]:
            return {}
        line = proc.stdout.readline()
        if not line:
            raise RuntimeError(f"the CLI zygote died (exit {proc.wait()}); see its stderr above")
        return json.loads(line)

    def run(self, args: list[str], cwd: Path, timeout: float) -> CliResult:
        proc = self._start()
        out, err = self.dir / "stdout", self.dir / "stderr"
        req = {"argv": args, "cwd": str(cwd), "env": _cli_env(), "out": str(out), "err": str(err)}
        pid = None
        try:
            proc.stdin.write(json.dumps(req) + "\n")
            proc.stdin.flush()
            pid = self._reply(proc, None)["pid"]
            done = self._reply(proc, timeout)
        except BaseException:  # interrupted (a test's timeout, ^C): end the run and the zygote
            if pid is not None:
                os.kill(pid, signal.SIGKILL)
            proc.kill()
            proc.wait()
            raise
        if not done:  # as subprocess.run does: kill the run, then raise
            os.kill(pid, signal.SIGKILL)
            self._reply(proc, None)
            raise subprocess.TimeoutExpired(["python", "-m", "stimnav", *args], timeout)
        # read as subprocess.run(text=True) decodes: locale encoding, universal newlines
        return CliResult(done["returncode"], out.read_text(), err.read_text())

    def close(self) -> None:
        # killed, not asked to exit: it holds nothing to save (every run it forked has ended), and
        # its interpreter took 1.5 s to wind down numba, scipy and friends at each worker's exit
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(timeout=10)
        shutil.rmtree(self.dir, ignore_errors=True)


_ZYGOTE: _Zygote | None = None


def run_cli(*args: str, cwd: Path | None = None, timeout: float = 300) -> CliResult:
    """`stimnav ARGS...` from this checkout (not whatever copy is installed): a new process
    forked from the warm CLI zygote (`tests/cli_zygote.py`); STIMNAV_TEST_CLI=subprocess runs
    each in a new interpreter instead (`run_cli_subprocess`)."""
    global _ZYGOTE
    if os.environ.get("STIMNAV_TEST_CLI") == "subprocess":
        return run_cli_subprocess(*args, cwd=cwd, timeout=timeout)
    if _ZYGOTE is None:
        _ZYGOTE = _Zygote()
    return _ZYGOTE.run([str(a) for a in args], Path(cwd or REPO), timeout)


def assert_one_line_error(r: CliResult, *words: str) -> None:
    """Bad input: exit 2, a single line on stderr naming the problem, no traceback."""
    assert r.returncode == 2, (r.returncode, r.stdout, r.stderr)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, r.stderr
    assert "Traceback" not in r.stderr
    for w in words:
        assert w.lower() in lines[0].lower(), (w, lines[0])


def trio_with_a_second_series() -> dict[str, bytes]:
    """The Trio series under a/ and a short second series (its first 20 slices, a new series UID,
    number 99, "second") under b/: a scanner export holding two series. Relative path -> bytes."""
    import io

    import pydicom

    files = {}
    src = sorted(reference("real_heads", "trio_mprage_dicom").glob("*.dcm"))
    for p in src:
        files[f"a/{p.name}"] = p.read_bytes()
    for p in src[:20]:
        ds = pydicom.dcmread(str(p))
        ds.SeriesInstanceUID = ds.SeriesInstanceUID + ".9"
        ds.SeriesNumber = 99
        ds.SeriesDescription = "second"
        b = io.BytesIO()
        ds.save_as(b)
        files[f"b/{p.name}"] = b.getvalue()
    return files


def shared_dir(tmp_path_factory, name: str) -> Path:
    """A folder every test process of this run sees (pytest-xdist's workers share their base
    temp's parent), so a session fixture's expensive product is made once a run, not once a worker."""
    base = tmp_path_factory.getbasetemp()
    root = base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base
    d = root / f"shared-{name}"
    d.mkdir(exist_ok=True)
    return d


def made_once(done: Path, make) -> None:
    """Run `make()` unless another process of this run has (it wrote `done`); the first to ask
    makes it while the others wait on the lock. `make` writes `done` last."""
    with open(done.with_name(done.name + ".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not done.exists():
            make()
            assert done.exists(), f"{make} did not write {done}"


@pytest.fixture(scope="session", autouse=True)
def build_cache(tmp_path_factory) -> Path:
    """One build cache for every build of the run (planning.subject.build_cache): the same real
    series is built along several users' paths (the CLI, a zip upload, a folder scan, a batch),
    and its registration and brain, deterministic, are computed once a run.
    tests/planning/subject/test_build_cache.py checks what a hit gives."""
    from stimnav.planning.subject.build_cache import ENV

    d = shared_dir(tmp_path_factory, "build-cache")
    os.environ.setdefault(ENV, str(d))
    return Path(os.environ[ENV])


@pytest.fixture(scope="session")
def trio_dicom_zip(tmp_path_factory) -> Path:
    """The Siemens MPRAGE series zipped as a scanner export is (one folder inside, slices in file order)."""
    import zipfile

    z = shared_dir(tmp_path_factory, "zip") / "mprage.zip"

    def make() -> None:
        part = z.with_name(z.name + ".part")
        # deflated as an export is, at zlib's fastest level (0.4 s against 1.9 s at its default)
        with zipfile.ZipFile(part, "w", zipfile.ZIP_DEFLATED, compresslevel=1) as zf:
            for f in sorted(reference("real_heads", "trio_mprage_dicom").iterdir()):
                zf.write(f, f"export/{f.name}")
        part.rename(z)

    made_once(z, make)
    return z


@pytest.fixture(scope="session")
def real_head_builds(tmp_path_factory, trio_dicom_zip):
    """Each real head of the reference data built once a test run, as a user builds it
    (`stimnav subject build INPUT --out DIR --json`): name ("IXI012-HH-1211", "IXI015-HH-1258",
    "dicom": the Trio zip) -> (the CLI's JSON, the Subject). Shared by every test process of the
    run: a build takes ~15-25 s."""
    from stimnav.planning.subject.model import load_subject

    inputs = {n: reference("real_heads", "ixi", f"{n}_T1.nii.gz") for n in ("IXI012-HH-1211", "IXI015-HH-1258")}
    inputs["dicom"] = trio_dicom_zip
    root = shared_dir(tmp_path_factory, "heads")
    cache: dict = {}

    def build(name: str, done: Path) -> None:
        tmp = root / f"{name}-tmpdir"  # the build's own $TMPDIR: it must leave nothing there (ANTs' maps went there once)
        tmp.mkdir()
        old = os.environ.get("TMPDIR")
        os.environ["TMPDIR"] = str(tmp)
        try:
            r = run_cli("subject", "build", inputs[name], "--out", root / name, "--json", timeout=900)
        finally:
            if old is None:
                os.environ.pop("TMPDIR", None)
            else:
                os.environ["TMPDIR"] = old
        assert r.returncode == 0, r.stderr
        assert os.listdir(tmp) == [], f"the build of {name} left {os.listdir(tmp)} in $TMPDIR"
        done.write_text(r.stdout)

    def get(name: str):
        if name not in cache:
            done = root / f"{name}.json"  # the CLI's JSON, written when the build has finished
            made_once(done, lambda: build(name, done))
            cache[name] = (json.loads(done.read_text()), load_subject(root / name))
        return cache[name]

    return get


def wait_until(pred, timeout: float = 60.0) -> None:
    """Poll `pred` until it holds (a state another thread reaches); fail after `timeout` s."""
    t0 = time.monotonic()
    while not pred():
        assert time.monotonic() - t0 < timeout, "timed out"
        time.sleep(0.01)


@pytest.fixture
def private_tmpdir(tmp_path, monkeypatch) -> Path:
    """This test's own $TMPDIR (and Python's tempfile directory), to see what is left in it."""
    d = tmp_path / "tmp"
    d.mkdir()
    monkeypatch.setenv("TMPDIR", str(d))
    monkeypatch.setattr(tempfile, "tempdir", str(d))
    return d


@pytest.fixture
def cli():
    return run_cli


QUICK_TIMEOUT_S = 180  # a test outside `slow`/`browser` runs in seconds; minutes means it hangs


# How long each test module takes (seconds, one process, a quiet run: tests/module_seconds.json,
# written by `python tests/module_seconds.py JUNIT.xml`), for the order below; a module not in it
# is guessed from its markers: a browser test several seconds, a slow one a few, the rest less.
_MODULE_SECONDS = json.loads((Path(__file__).with_name("module_seconds.json")).read_text()) \
    if Path(__file__).with_name("module_seconds.json").exists() else {}
_WEIGHT = {"browser": 6.0, "slow": 2.0}


def _exit_now() -> None:
    """A worker's interpreter, once its results are sent and pytest's cleanups have run: the
    atexit handlers as a normal exit runs them, then out without the interpreter's own
    teardown, which spent 1.5-3 s freeing numba, pinocchio, BLAS pools and a heap of meshes
    while the run waited for it."""
    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    os._exit(0)  # the run's result went to the controller with the worker's report, not by this code


@pytest.hookimpl(tryfirst=True)
def pytest_configure(config):
    """One garbage collection at the session's end to find unraisable exceptions, not pytest's
    five: each is a full pass over a worker's heap of meshes and volumes (the five took ~3 s of
    every test process's exit, in the quick loop too). A worker (pytest-xdist) then leaves
    without its interpreter's teardown: registered first, this cleanup runs last."""
    if os.environ.get("PYTEST_XDIST_WORKER"):
        config.add_cleanup(_exit_now)
    try:  # pytest's own knob (its pytester sets it), not public: without it, pytest's default stays
        from _pytest.unraisableexception import gc_collect_iterations_key
    except ImportError:
        return
    config.stash[gc_collect_iterations_key] = 1


def pytest_collection_modifyitems(config, items):
    """The quick loop's tests get a tighter per-test timeout than the default in pyproject
    (600 s, sized for the slowest browser test on two loaded cores), unless they set their own.
    The heaviest modules run first, each module's tests together and in their order: the two
    test processes (`-n 2 --dist loadscope`) then end together instead of one waiting out a
    long browser module that started last."""
    weight: dict[str, float] = {}
    first: dict[str, int] = {}
    for i, item in enumerate(items):
        marks = [m for m in _WEIGHT if item.get_closest_marker(m)]
        if not marks and not item.get_closest_marker("timeout"):
            item.add_marker(pytest.mark.timeout(QUICK_TIMEOUT_S))
        mod = item.nodeid.split("::", 1)[0]
        first.setdefault(mod, i)
        weight[mod] = weight.get(mod, 0.0) + max((_WEIGHT[m] for m in marks), default=0.1)
    for mod in weight:
        weight[mod] = _MODULE_SECONDS.get(mod, weight[mod])
    items.sort(key=lambda it: (-weight[it.nodeid.split("::", 1)[0]], first[it.nodeid.split("::", 1)[0]]))


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    """With STIMNAV_TEST_TIMELINE=PATH each test process appends `worker start end nodeid` per
    test (setup to teardown) to PATH.WORKER: where a run's two processes wait, or end apart
    (tests/timeline.py reads it)."""
    path = os.environ.get("STIMNAV_TEST_TIMELINE")
    t0, c0 = time.time(), _tree_cpu_s() if path else {}
    yield
    if path:
        w = os.environ.get("PYTEST_XDIST_WORKER", "main")
        with open(f"{path}.{w}", "a") as f:
            f.write(f"{w} {t0:.3f} {time.time():.3f} {_cpu_since(c0):.2f} {item.nodeid}\n")


def _tree_cpu_s() -> dict[int, float]:
    """CPU seconds of this process and each live descendant (chromium, the CLI's processes), each
    with its reaped children's, by pid (Linux's /proc; empty elsewhere)."""
    ticks: dict[int, int] = {}
    children: dict[int, list[int]] = {}
    try:
        for d in os.listdir("/proc"):
            if d.isdigit():
                try:
                    f = open(f"/proc/{d}/stat").read().rsplit(")", 1)[1].split()
                except OSError:
                    continue
                ticks[int(d)] = sum(int(x) for x in f[11:15])  # utime stime cutime cstime
                children.setdefault(int(f[1]), []).append(int(d))  # by ppid
    except OSError:
        return {}
    tree, todo = [], [os.getpid()]
    while todo:
        p = todo.pop()
        tree.append(p)
        todo += children.get(p, [])
    tick = os.sysconf("SC_CLK_TCK")
    return {p: ticks[p] / tick for p in tree if p in ticks}


def _cpu_since(before: dict[int, float]) -> float:
    """What the process tree spent since `before`: each process alive now, less what it had
    then. A process that ended meanwhile counts in its parent's reaped time, if that parent is
    in the tree (chromium's, the CLI's): in full, so one that was already running at `before`
    counts its earlier part twice; one handed to init (chromium, at its test process's end) loses
    its last moments."""
    now = _tree_cpu_s()
    return sum(c - before.get(p, 0.0) for p, c in now.items())
