"""A warm `python -m stimnav` for the tests: the third-party libraries imported once, each CLI run
a fork of this process.

A fresh interpreter spends about 1.5 s importing numpy, scipy, trimesh, nibabel, numba and
friends before the CLI does any work; the quick loop ran the CLI some 150 times. Here each
request forks a child that starts with those libraries loaded but none of stimnav's own modules
(so the checkout's code is imported afresh, as by a new process), with its own cwd,
environment, stdin (/dev/null) and stdout/stderr files, runs `app/__main__.py` as `python -m stimnav`
would, and exits as the interpreter does (SystemExit codes, an uncaught exception's traceback
and exit 1, threads joined, atexit run). Its exit status is the run's return code.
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


def main() -> None:
    sys.path[0] = os.getcwd()
    for name in PRELOAD:
        try:
            __import__(name)
        except ImportError:
            pass
    own = sorted(m for m in sys.modules if m.split(".")[0] in OWN)
    assert not own, f"the zygote must not hold stimnav's modules: {own}"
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
