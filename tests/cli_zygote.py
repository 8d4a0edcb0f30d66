"""A warm `python -m stimnav` for the tests: the libraries imported once, each CLI run a fork
of this process.

A fresh interpreter spends about 1.5 s importing numpy, scipy, trimesh, nibabel, numba and
friends before the CLI does any work, and a command another 0.1-0.2 s importing stimnav's models
(a bad `export` took 0.22 s, 0.05 of it the fork and the parser); the quick loop runs the CLI
some 150 times. Here each request forks a child that starts with those libraries and stimnav's
model rooms (planning, registration, robots) and its CLI imported, as a new process has them
once it imported them: nothing of stimnav runs at import (the models read their settings and
environment when called, and start no thread), and the zygote never runs a command, so each
fork starts from the same untouched modules. The app's server, viser, ANTs and Dask stay out
(a command imports them itself, as a new process does). The child takes its own cwd,
environment, stdin (/dev/null) and stdout/stderr files, runs `app/__main__.py` as `python -m
stimnav` would, and exits as the interpreter does (SystemExit codes, an uncaught exception's
traceback and exit 1, threads joined, atexit run). Its exit status is the run's return code.
`tests/app/cli/test_runner.py` checks that this gives the bytes and codes of a real subprocess.

Protocol, one JSON object a line: request {argv, cwd, env, out, err} on stdin; replies
{"pid": N} when the child starts and {"returncode": N} when it ends.
"""

from __future__ import annotations

import json
import os
import sys

OWN = ("stimnav", "app", "planning", "registration", "robots", "assets", "tests")
PRELOAD = (
    "numpy", "scipy.spatial", "scipy.ndimage", "scipy.optimize", "scipy.linalg", "scipy.special",
    "scipy.interpolate", "scipy.sparse", "trimesh", "nibabel", "pydicom", "skimage.measure",
    "skimage.filters", "skimage.morphology", "numba", "pinocchio", "pydantic", "argparse", "csv",
    "networkx", "shapely", "yaml", "charset_normalizer", "rtree", "PIL", "pydantic_core", "pydantic.main",
    "pydantic._internal._generate_schema", "pydantic._internal._validators", "annotated_types",
    "zoneinfo", "fractions", "zipfile", "tempfile", "shutil", "socket", "threading", "multiprocessing", "json",
)


def _child(req: dict, private: tuple[int, ...]) -> None:
    import atexit
    import runpy
    import threading

    code = 1
    try:
        for fd in private:
            os.close(fd)
        os.chdir(req["cwd"])
        os.environ.clear()
        os.environ.update(req["env"])
        import tempfile

        tempfile.tempdir = None  # a new process reads $TMPDIR afresh: so does each run
        fds = [os.open(os.devnull, os.O_RDONLY),
               os.open(req["out"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC),
               os.open(req["err"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC)]
        for target, fd in enumerate(fds):
            os.dup2(fd, target)
            os.close(fd)
        # the interpreter's own streams for a non-tty: stdout block-buffered, stderr line-buffered
        sys.stdin = sys.__stdin__ = open(0, "r", closefd=False)
        sys.stdout = sys.__stdout__ = open(1, "w", closefd=False)
        sys.stderr = sys.__stderr__ = open(2, "w", buffering=1, errors="backslashreplace", closefd=False)
        sys.path[0] = os.getcwd()  # `python -m` puts the working directory first
        sys.argv = ["-m", *req["argv"]]
        try:
            runpy.run_module("stimnav", run_name="__main__", alter_sys=True)
            code = 0
        except SystemExit as e:
            if e.code is None:
                code = 0
            elif isinstance(e.code, int):
                code = e.code & 0xFF
            else:
                print(e.code, file=sys.stderr)
                code = 1
        except BaseException:
            sys.excepthook(*sys.exc_info())
            code = 1
        threading._shutdown()  # what interpreter exit does: wait for non-daemon threads
        atexit._run_exitfuncs()
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except (BrokenPipeError, ValueError):
                pass
    finally:
        os._exit(code)


# What a command may import itself and the zygote must not: threads, servers, ITK's settings
# read from the environment at first use, and the optional extras whose absence a test checks.
NOT_PRELOADED = ("viser", "ants", "dask", "distributed", "sklearn")


def _preload_models() -> None:
    import importlib
    import pkgutil

    import stimnav.app.cli  # the parser, as every run builds it
    import stimnav.planning
    import stimnav.registration
    import stimnav.robots

    for pkg in (stimnav.planning, stimnav.registration, stimnav.robots, stimnav.app.cli):
        for m in pkgutil.walk_packages(pkg.__path__, pkg.__name__ + "."):
            importlib.import_module(m.name)
    held = sorted(m for m in sys.modules if m.split(".")[0] in NOT_PRELOADED)
    assert not held, f"the zygote must not hold {held}: a command imports them itself"
    own = sorted(m for m in sys.modules if m.split(".")[0] in OWN and not m.startswith("stimnav"))
    assert not own, f"the zygote holds modules by another name than stimnav's: {own}"


def main() -> None:
    sys.path[0] = os.getcwd()
    for name in PRELOAD:
        try:
            __import__(name)
        except ImportError:
            pass
    _preload_models()
    # the protocol on private descriptors; the zygote's own fd 0/1 are /dev/null and stderr
    req_fd, resp_fd = os.dup(0), os.dup(1)
    null = os.open(os.devnull, os.O_RDONLY)
    os.dup2(null, 0)
    os.dup2(2, 1)
    requests, replies = os.fdopen(req_fd, "r"), os.fdopen(resp_fd, "w")

    def reply(**kw) -> None:
        replies.write(json.dumps(kw) + "\n")
        replies.flush()

    for line in requests:
        req = json.loads(line)
        pid = os.fork()
        if pid == 0:
            _child(req, (req_fd, resp_fd, null))
        reply(pid=pid)
        _, status = os.waitpid(pid, 0)
        reply(returncode=os.waitstatus_to_exitcode(status))


if __name__ == "__main__":
    main()
