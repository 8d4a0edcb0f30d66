"""`stimnav batch study.csv --out DIR`: a whole study on Dask, one participant a task.

The per-participant work is planning.study.participant.run_participant (build, named targets,
depths, dose, %MSO); this command reads and checks the study file, leaves out the participants
already finished, hands the others to Dask (a LocalCluster of worker processes on this
machine's cores, or an existing cluster with --scheduler), prints a line on stderr as each
one finishes, and writes the table. Dask is imported only here, only when the command runs.
"""

from __future__ import annotations

# deferred imports: every subcommand module is imported to build the parser (app.cli.build_parser),
# so planning, numpy and Dask load only when a command runs.

import argparse
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

from stimnav.app.cli import CliError, print_json
from stimnav.app.cli.arg_types import finite_float, positive_int

INSTALL = "pip install 'stimnav[batch]'"


def add_parser(sub) -> None:
    p = sub.add_parser("batch", help="a whole study on Dask: build, named targets, depths, dose and %%MSO per participant",
                       description="Run every participant of a study CSV (columns id,mri,targets; optional landmarks, "
                       "head_points, coil, series; targets are 10-10 names, presets or mni:X;Y;Z separated by '|') on Dask: "
                       "one folder per participant under --out, and the table results.csv / results.json. "
                       "A finished participant is not redone; a failed one is tried again.")
    p.add_argument("study", help="the study CSV (relative paths in it start at its folder)")
    p.add_argument("--out", required=True, help="output folder (made if missing; one folder per participant)")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--workers", type=positive_int, help="worker processes of the local cluster (default: this machine's cores)")
    where.add_argument("--scheduler", metavar="ADDRESS", help="an existing Dask cluster's scheduler, e.g. tcp://10.0.0.5:8786 "
                       "(its workers must see the same paths and have stimnav installed)")
    p.add_argument("--field-v-m", type=finite_float, default=100.0, help="the wanted |E| at each target, for %%MSO (default 100)")
    p.add_argument("--didt-max-a-per-us", type=finite_float, default=100.0,
                   help="the stimulator's dI/dt with the coil at 100 %% output (default 100 A/us)")
    p.add_argument("--json", action="store_true", help="print only the summary, one JSON object on stdout")
    p.set_defaults(func=cmd_batch)


def _cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def _progress(text: str) -> None:
    sys.stderr.write(f"stimnav batch: {text}\n")
    sys.stderr.flush()


def cmd_batch(args: argparse.Namespace) -> int:
    from stimnav.planning.study.participant import DoseOptions, finished_record
    from stimnav.planning.study.results import write_results
    from stimnav.planning.study.study_file import StudyError, read_study

    t0 = time.perf_counter()
    for flag, v in (("--field-v-m", args.field_v_m), ("--didt-max-a-per-us", args.didt_max_a_per_us)):
        if not v > 0:
            raise CliError(f"{flag} {v:g}: give a positive number")
    try:
        study = read_study(args.study)
    except StudyError as e:
        raise CliError(str(e)) from None
    out = Path(args.out).resolve()  # absolute: the workers may run elsewhere
    if out.exists() and not out.is_dir():
        raise CliError(f"--out {args.out} is a file; give a folder")
    options = DoseOptions(field_v_m=args.field_v_m, didt_max_a_per_us=args.didt_max_a_per_us)
    records = {p.id: finished_record(p, out, options) for p in study.participants}
    todo = [p for p in study.participants if records[p.id] is None]
    skipped = len(study.participants) - len(todo)
    if todo:
        records.update(_run(todo, out, options, args, skipped))
    else:
        _progress(f"all {skipped} participants finished before in {out}: nothing to do")
    rows = [r for p in study.participants for r in records[p.id]["rows"]]
    csv_path, json_path = write_results(rows, out)
    failed = sum(records[p.id]["status"] != "done" for p in todo)
    summary = {
        "done": len(todo) - failed,
        "failed": failed,
        "skipped": skipped,
        "seconds": round(time.perf_counter() - t0, 3),
        "participants": len(study.participants),
        "targets_failed": sum(r["status"] != "done" for r in rows),
        "results_csv": str(csv_path),
        "results_json": str(json_path),
    }
    if args.json:
        print_json(summary)
    else:
        print(f"{summary['done']} done, {failed} failed, {skipped} skipped (finished before) in {summary['seconds']:.1f} s; "
              f"{summary['targets_failed']} of {len(rows)} target rows failed")
        print(f"wrote {csv_path} and {json_path}")
    return 1 if failed else 0  # the table is written either way; a script sees that some failed


def _client(args, n_todo: int):
    """A Dask client: on the cluster at --scheduler, or on a new LocalCluster of worker
    processes, one thread each (a subject build sets the process's umask and $TMPDIR while it
    runs, and ANTs runs single-threaded for reproducible registrations: a process per build)."""
    import logging

    import dask
    from dask.distributed import Client, LocalCluster

    # A worker that dies (out of memory, a crash in a native library) fails its participant
    # after one more try, not after Dask's default three (on our own cluster; a running one
    # keeps its scheduler's setting).
    dask.config.set({"distributed.scheduler.allowed-failures": 1})
    if args.scheduler:
        try:
            # Dask's own connect timeout (30 s unless DASK_DISTRIBUTED__COMM__TIMEOUTS__CONNECT says otherwise)
            timeout = dask.config.get("distributed.comm.timeouts.connect")
            return Client(args.scheduler, timeout=timeout), None, f"the Dask cluster at {args.scheduler}", None
        except (OSError, TimeoutError, ValueError) as e:
            raise CliError(f"--scheduler {args.scheduler}: cannot reach a Dask scheduler there ({' '.join(str(e).split())}); "
                           "check the address (tcp://HOST:PORT) and that the scheduler runs") from None
    n = min(args.workers or _cores(), n_todo)
    # the workers' scratch folders in one of our own, removed with the cluster (Dask's default
    # leaves $TMPDIR/dask-scratch-space behind)
    scratch = tempfile.mkdtemp(prefix="stimnav-batch-dask-")
    dask.config.set({"temporary-directory": scratch})
    cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None,
                           silence_logs=logging.ERROR, local_directory=scratch)
    client = Client(cluster)
    client.wait_for_workers(n)
    return client, cluster, f"a local Dask cluster of {n} worker process{'es' if n > 1 else ''}", scratch


def _input_bytes(path: Path) -> int:
    """The T1's size on disk (a DICOM folder's files together): how long its build runs, roughly."""
    try:
        return sum(f.stat().st_size for f in path.rglob("*") if f.is_file()) if path.is_dir() else path.stat().st_size
    except OSError:
        return 0


LOCK = ".stimnav-batch.lock"


def _lock(out: Path):
    """One batch at a time on an output folder: two would build the same participants into
    the same folders. An advisory lock (flock) on a file there, held while the batch runs and
    released by the kernel however it ends."""
    import fcntl

    f = open(out / LOCK, "a+")
    try:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        f.seek(0)
        who = f.read().strip()
        f.close()
        raise CliError(f"--out {out}: another `stimnav batch` is running on this folder{f' (pid {who})' if who else ''}; "
                       "wait for it to finish, or give another --out") from None
    f.truncate(0)
    f.write(f"{os.getpid()}\n")
    f.flush()
    return f


def _lost(e: Exception) -> str:
    """Why a participant's task came back without its record: one line."""
    from dask.distributed import KilledWorker

    if isinstance(e, KilledWorker):
        return ("the worker process running it died (out of memory, or a crash in a native library): "
                "see the worker's log, or run this participant alone with `stimnav subject build`")
    why = " ".join(str(e).split()) or type(e).__name__
    return f"Dask lost the task ({type(e).__name__}: {why})"


def _run(todo, out: Path, options, args, skipped: int) -> dict:
    from stimnav.planning.study.participant import run_participant
    from stimnav.planning.study.results import empty_row

    try:
        import dask.distributed  # noqa: F401  (there before anything is written)
    except ImportError:
        raise CliError(f"batch runs on Dask, which is not installed: {INSTALL}") from None
    out.mkdir(parents=True, exist_ok=True)  # a folder we cannot make fails here, once, not in every task
    lock = _lock(out)
    client, cluster, where, scratch = _client(args, len(todo))
    done: dict = {}
    try:
        _progress(f"{len(todo)} participant{'s' if len(todo) > 1 else ''} to run on {where}"
                  + (f"; {skipped} finished before, skipped" if skipped else ""))
        from dask.distributed import as_completed

        # Dask holds one participant per worker thread, and gets the next as one finishes: a
        # task waiting on a worker that dies fails with it (Dask counts every task the worker
        # held), so a worker holds only the one it runs. And the largest inputs first: a long
        # build started last keeps one worker busy while the others idle (longest processing
        # time first, Graham 1969).
        size = {p.id: _input_bytes(p.mri) for p in todo}
        waiting = sorted(todo, key=lambda p: -size[p.id])
        futures: dict = {}
        running = as_completed()

        def hand_over() -> None:
            slots = max(1, sum(client.nthreads().values()))  # a running cluster may grow or shrink
            while waiting and running.count() < slots:
                p = waiting.pop(0)
                fut = client.submit(run_participant, p, str(out), options, key=f"stimnav-batch-{p.id}-{time.time_ns()}",
                                    pure=False)
                futures[fut] = p
                running.add(fut)

        hand_over()
        for k, fut in enumerate(running, start=1):
            p = futures.pop(fut)
            try:
                rec = fut.result()
            except Exception as e:  # the task itself was lost (its worker died): this participant alone
                msg = _lost(e)
                rec = {"id": p.id, "status": "failed", "error": msg, "seconds": {}, "warnings": [],
                       "rows": [empty_row(id=p.id, target=t.text, status="failed", error=msg, coil=p.coil) for t in p.targets]}
            fut.release()
            hand_over()
            done[p.id] = rec
            secs = rec.get("seconds", {}).get("total")
            took = f" in {secs:.1f} s" if secs is not None else ""
            if rec["status"] == "done":
                bad = sum(r["status"] != "done" for r in rec["rows"])
                _progress(f"[{k}/{len(todo)}] {p.id} done{took}: {len(rec['rows']) - bad} of {len(rec['rows'])} targets"
                          + "".join(f"; warning: {w}" for w in rec.get("warnings", [])))
            else:
                _progress(f"[{k}/{len(todo)}] {p.id} FAILED{took}: {rec['error']}")
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
            shutil.rmtree(scratch, ignore_errors=True)
        lock.close()
    return done
