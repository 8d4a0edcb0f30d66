"""`stimnav batch study.csv --out DIR` (issue 29, point 6): a study on Dask. Bad study files
are refused whole in one line before any work; Dask is loaded by batch alone; one real head
and one broken file run on a local cluster of 2 worker processes (the broken one fails alone,
a rerun does nothing more); `--scheduler` sends the work to a cluster already running."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import REPO, assert_one_line_error, reference, run_cli


def _study(folder: Path, rows: list[str], header: str = "id,mri,targets") -> Path:
    p = folder / "study.csv"
    p.write_text("\n".join([header, *rows]) + "\n")
    return p


@pytest.mark.parametrize("header, row, words", [
    ("id,mri", "p01,{t1}", ["no column targets"]),
    ("id,mri,targets", "p01,{t1},C3\np01,{t1},F3", ["line 3", "'p01' already on line 2"]),
    ("id,mri,targets", "p01,{t1},C3|F33", ["unknown target 'F33'"]),
    ("id,mri,targets", "p01,{t1},C3\np02,nowhere/T1.nii.gz,C3", ["line 3", "(p02)", "no such file"]),
])
def test_a_bad_study_is_refused_in_one_line_before_any_work(tmp_path, header, row, words):
    t1 = tmp_path / "T1.nii.gz"
    t1.write_bytes(b"\0")
    study = _study(tmp_path, [row.format(t1=t1)], header)
    r = run_cli("batch", study, "--out", tmp_path / "out", "--json")
    assert_one_line_error(r, "study.csv", *words)
    assert r.stdout == "" and not (tmp_path / "out").exists()  # nothing started, nothing written


def test_one_batch_at_a_time_on_an_output_folder(tmp_path):
    import fcntl

    t1 = tmp_path / "T1.nii.gz"
    t1.write_bytes(b"\0")
    study = _study(tmp_path, [f"p01,{t1},C3"])
    out = tmp_path / "out"
    out.mkdir()
    with open(out / ".stimnav-batch.lock", "w") as held:  # as a batch running there holds it
        held.write("4242\n")
        held.flush()
        fcntl.flock(held, fcntl.LOCK_EX | fcntl.LOCK_NB)
        r = run_cli("batch", study, "--out", out, "--json")
    assert_one_line_error(r, "another `stimnav batch` is running on this folder (pid 4242)", "another --out")
    assert sorted(os.listdir(out)) == [".stimnav-batch.lock"]  # nothing started


def _python(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], cwd=REPO, env=dict(os.environ, PYTHONPATH=str(REPO)),
                          capture_output=True, text=True, timeout=120)


@pytest.mark.slow  # over a second: out of the quick loop
def test_without_dask_batch_says_how_to_install_it(tmp_path):
    t1 = tmp_path / "T1.nii.gz"
    t1.write_bytes(b"\0")
    study = _study(tmp_path, [f"p01,{t1},C3"])
    code = ("import sys; sys.modules['dask'] = sys.modules['dask.distributed'] = None\n"  # as if not installed
            "from stimnav.app.cli import main\n"
            f"sys.exit(main(['batch', {str(study)!r}, '--out', {str(tmp_path / 'out')!r}]))")
    p = _python(code)
    assert p.returncode == 2, p.stderr
    assert p.stderr.strip().splitlines() == ["stimnav batch: error: batch runs on Dask, which is not installed: "
                                             "pip install 'stimnav[batch]'"]
    assert not (tmp_path / "out").exists()


@pytest.mark.slow  # over a second: out of the quick loop
def test_the_product_loads_dask_only_in_batch():
    p = _python("import sys\n"
                "import stimnav.app.cli as cli; cli.build_parser()\n"
                "import stimnav.app.server, stimnav.planning.study.participant, stimnav.planning.study.results\n"
                "print(sorted(m for m in sys.modules if m.split('.')[0] in ('dask', 'distributed')))")
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip() == "[]"


def _head_points_pos(subject, path: Path, rng) -> np.ndarray:
    """A digitisation of this head in a digitiser frame (a known rigid motion away): 150 scalp
    points above the ears with 1 mm of scatter and the nasion/lpa/rpa fiducials, as a
    Polhemus .pos file (cm). Returns head_from_image."""
    from stimnav.registration.frames import rx, rz

    lm = {k: np.asarray(v, float) for k, v in subject.landmarks.items()}
    skin = np.asarray(subject.skin.vertices)
    ear_z = 0.5 * (lm["lpa"][2] + lm["rpa"][2])
    top = skin[skin[:, 2] > ear_z + 20]
    pts = top[rng.choice(len(top), 150, replace=False)] + rng.normal(0, 1.0 / np.sqrt(3), (150, 3))
    head_from_image = np.eye(4)
    head_from_image[:3, :3] = rz(0.6) @ rx(-0.3)
    head_from_image[:3, 3] = [12.0, -40.0, 25.0]
    move = lambda p: p @ head_from_image[:3, :3].T + head_from_image[:3, 3]
    lines = [str(150 + 3)] + [f"{name} {' '.join(f'{v / 10:.4f}' for v in move(lm[k]))}"
                              for name, k in (("nasion", "nasion"), ("left", "lpa"), ("right", "rpa"))]
    lines += [f"{i + 1} {' '.join(f'{v / 10:.4f}' for v in q)}" for i, q in enumerate(move(pts))]
    path.write_text("\n".join(lines) + "\n")
    return head_from_image


@pytest.mark.slow
def test_a_study_on_a_real_head_with_a_broken_file(tmp_path, private_tmpdir):
    """IXI012 (a real person's T1) and a participant whose T1 was cut short, on 2 worker
    processes: the broken one fails alone with its reason; the head's rows agree with `stimnav
    efield` and `stimnav targets` on the subject folder batch made; a rerun redoes nothing
    finished; a head-shape file added later redoes the targets but not the build."""
    ixi = reference("real_heads", "ixi", "IXI012-HH-1211_T1.nii.gz")
    (tmp_path / "broken_T1.nii.gz").write_bytes(ixi.read_bytes()[:20000])
    study = _study(tmp_path, [f"ixi012,{ixi},C3|m1-hand|mni:-37;-21;58,fig8-70", "broken,broken_T1.nii.gz,C3,"],
                   "id,mri,targets,coil")
    out = tmp_path / "out"
    r = run_cli("batch", study, "--out", out, "--workers", "2", "--json", timeout=900)
    assert r.returncode == 1, r.stderr  # one participant failed; the table is written anyway
    # the build's and the workers' scratch gone with them (the tests' CLI runner keeps its own there)
    assert [n for n in os.listdir(private_tmpdir) if not n.startswith("stimnav-cli-")] == []
    summary = r.json()
    assert (summary["done"], summary["failed"], summary["skipped"], summary["participants"]) == (1, 1, 0, 2)
    assert summary["seconds"] > 0
    progress = r.stderr.splitlines()
    assert progress[0] == "stimnav batch: 2 participants to run on a local Dask cluster of 2 worker processes"
    assert any(ln.startswith("stimnav batch: [") and "broken FAILED" in ln and "broken_T1.nii.gz" in ln for ln in progress)
    assert any(ln.startswith("stimnav batch: [") and "ixi012 done" in ln and "3 of 3 targets" in ln for ln in progress)

    table = json.loads((out / "results.json").read_text())["rows"]
    assert [(row["id"], row["target"], row["status"]) for row in table] == [
        ("ixi012", "C3", "done"), ("ixi012", "m1-hand", "done"), ("ixi012", "mni:-37;-21;58", "done"),
        ("broken", "C3", "failed")]
    assert "broken_T1.nii.gz" in table[3]["error"] and "truncated" in table[3]["error"]
    csv_lines = (out / "results.csv").read_text().splitlines()
    assert csv_lines[0].startswith("id,target,status,error,coil,image_x_mm") and len(csv_lines) == 5
    # the hand knob preset is that MNI point: the same site
    assert table[1]["image_x_mm"] == table[2]["image_x_mm"] and table[1]["mso_percent"] == table[2]["mso_percent"]
    # the rows are what the single commands give on the subject batch built
    subject = out / "ixi012" / "subject"
    e = run_cli("efield", "--subject", subject, "--position", "C3", "--coil", "fig8-70", "--field-v-m", "100", "--json").json()
    t = run_cli("targets", "--subject", subject, "--position", "C3", "--json").json()
    c3 = table[0]
    assert [c3["image_x_mm"], c3["image_y_mm"], c3["image_z_mm"]] == pytest.approx(e["target_mm"], abs=1e-9)
    assert c3["e_v_m_per_a_us"] == pytest.approx(e["e_at_target_v_m"], rel=1e-9)
    assert c3["mso_percent"] == pytest.approx(e["mso_percent"], rel=1e-9)
    assert c3["depth_mm"] == pytest.approx(t["depth_mm"], rel=1e-9)
    assert [c3["mni_x_mm"], c3["mni_y_mm"], c3["mni_z_mm"]] == pytest.approx(t["mni"]["cortex_mm"], abs=1e-9)

    # rerun: the finished head is not redone (its record untouched), the broken one tried again
    record = out / "ixi012" / "result.json"
    stamp = record.stat().st_mtime_ns
    again = run_cli("batch", study, "--out", out, "--workers", "2", "--json", timeout=300)
    s2 = again.json()
    assert (s2["done"], s2["failed"], s2["skipped"]) == (0, 1, 1), again.stderr
    assert "1 finished before, skipped" in again.stderr and record.stat().st_mtime_ns == stamp

    # a head shape for the head: the targets again with its fit, the subject kept
    from stimnav.planning.subject.model import load_subject

    _head_points_pos(load_subject(subject), tmp_path / "ixi012.pos", np.random.default_rng(7))
    build = (out / "ixi012" / "build.json").stat().st_mtime_ns
    fixed = _study(tmp_path, [f"ixi012,{ixi},C3|m1-hand|mni:-37;-21;58,ixi012.pos"], "id,mri,targets,head_points")
    third = run_cli("batch", fixed, "--out", out, "--workers", "1", "--json", timeout=300)
    assert third.returncode == 0, third.stderr
    assert (third.json()["done"], third.json()["skipped"]) == (1, 0)
    assert (out / "ixi012" / "build.json").stat().st_mtime_ns == build  # not rebuilt
    assert json.loads(record.read_text())["seconds"]["build"] == 0.0
    rows = json.loads((out / "results.json").read_text())["rows"]
    assert [row["headshape_status"] for row in rows] == ["fits"] * 3
    assert rows[0]["headshape_rms_mm"] < 2.0  # 1 mm of scatter about this very skin
    assert rows[0]["e_v_m_per_a_us"] == c3["e_v_m_per_a_us"]  # the same subject, the same dose

    # and once more: all finished, nothing to do, no cluster started, the table as it was
    before = (out / "results.csv").read_bytes()
    last = run_cli("batch", fixed, "--out", out, "--json", timeout=120)
    assert last.returncode == 0 and (last.json()["done"], last.json()["skipped"]) == (0, 1)
    assert last.stderr.strip() == f"stimnav batch: all 1 participants finished before in {out.resolve()}: nothing to do"
    assert (out / "results.csv").read_bytes() == before


def _colin_study(tmp_path: Path, rows: list[tuple[str, str]]) -> tuple[Path, Path]:
    """Participants that are Colin 27 laid out as built under OUT/<id>/ (subject folder and
    build record), so batch's work is the targets and the dose; rows: (id, targets)."""
    from stimnav.assets import SUBJECTS_DIR
    from stimnav.planning.study.participant import BUILD_RECORD, build_key
    from stimnav.planning.study.study_file import read_study

    out = tmp_path / "out"
    for pid, _ in rows:
        shutil.copytree(SUBJECTS_DIR / "colin27", out / pid / "subject")
    study = _study(tmp_path, [f"{pid},{out / pid / 'subject' / 'T1.nii.gz'},{t}" for pid, t in rows])
    for p in read_study(study).participants:
        (out / p.id / BUILD_RECORD).write_text(json.dumps({"key": build_key(p), "warnings": []}))
    return study, out


class CrashOn:
    """A worker plugin that ends its worker's process outright when a task whose key names
    `word` starts: a build killed by the kernel (out of memory) or a crash in native code."""

    def __init__(self, word: str):
        self.word = word

    def setup(self, worker):
        pass

    def teardown(self, worker):
        pass

    def transition(self, key, start, finish, **kw):
        if finish == "executing" and self.word in str(key):
            os._exit(9)


@pytest.mark.slow
def test_a_lost_worker_fails_its_participant_alone(tmp_path):
    import dask
    from dask.distributed import Client, LocalCluster, WorkerPlugin

    plugin = type("CrashPlugin", (CrashOn, WorkerPlugin), {})("-doomed-")
    study, out = _colin_study(tmp_path, [("doomed", "Cz"), ("colin", "C3")])
    # as batch sets up its own cluster: a worker holds one task, and a death fails that task
    with dask.config.set({"distributed.scheduler.allowed-failures": 0, "distributed.scheduler.worker-saturation": 1.0}), \
            LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None,
                         silence_logs=50) as cluster, Client(cluster) as client:
        client.register_plugin(plugin)
        r = run_cli("batch", study, "--out", out, "--scheduler", cluster.scheduler_address, "--json", timeout=300)
    assert r.returncode == 1, r.stderr
    assert (r.json()["done"], r.json()["failed"]) == (1, 1)
    rows = {row["id"]: row for row in json.loads((out / "results.json").read_text())["rows"]}
    assert rows["colin"]["status"] == "done"
    assert rows["doomed"]["status"] == "failed" and "the worker process running it died" in rows["doomed"]["error"]
    assert any("doomed FAILED" in ln for ln in r.stderr.splitlines())


@pytest.mark.slow
def test_scheduler_sends_the_study_to_a_running_cluster(tmp_path, monkeypatch):
    """A cluster started elsewhere (here: in this test's process) runs the participants; the
    batch starts none of its own. The participant is Colin 27 laid out as built, so the work is
    the targets and the dose."""
    from dask.distributed import LocalCluster

    study, out = _colin_study(tmp_path, [("colin", "Cz|FC3")])
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, protocol="tcp://", host="127.0.0.1",
                      dashboard_address=None) as cluster:
        r = run_cli("batch", study, "--out", out, "--scheduler", cluster.scheduler_address, "--json", timeout=300)
        assert r.returncode == 0, r.stderr
        assert f"on the Dask cluster at {cluster.scheduler_address}" in r.stderr
        assert r.json()["done"] == 1
    rows = json.loads((out / "results.json").read_text())["rows"]
    assert [(row["target"], row["status"]) for row in rows] == [("Cz", "done"), ("FC3", "done")]
    monkeypatch.setenv("DASK_DISTRIBUTED__COMM__TIMEOUTS__CONNECT", "2s")  # nobody there: give up soon
    bad = run_cli("batch", study, "--out", tmp_path / "o2", "--scheduler", "tcp://127.0.0.1:9", "--json", timeout=120)
    assert_one_line_error(bad, "--scheduler tcp://127.0.0.1:9", "cannot reach")
