"""The build cache (planning.subject.build_cache): a stage's key holds all its inputs and its
code, an entry is whole or absent, and a rebuild of a real head from the cache gives the same
subject as its first build, without running ANTs or the skin's extraction."""

import numpy as np
import pytest

from stimnav.planning.subject import build_cache as bc


def test_the_key_holds_every_input_and_the_code(tmp_path):
    from stimnav.planning.subject import brain, mni

    a = np.arange(60, dtype=np.float32).reshape(3, 4, 5)
    k = bc.key("register", (mni,), a, np.eye(4), extra="x")
    assert k == bc.key("register", (mni,), a.copy(), np.eye(4), extra="x")
    b = a.copy()
    b[2, 3, 4] += 1e-3
    T = np.eye(4)
    T[0, 3] = 0.5
    others = {bc.key("register", (mni,), b, np.eye(4), extra="x"), bc.key("register", (mni,), a, T, extra="x"),
              bc.key("register", (mni,), a, np.eye(4), extra="y"), bc.key("register", (brain,), a, np.eye(4), extra="x"),
              bc.key("brain", (mni,), a, np.eye(4), extra="x"),
              bc.key("register", (mni,), a.astype(np.float64), np.eye(4), extra="x")}
    assert k not in others and len(others) == 6


def test_entries_are_whole_and_off_without_the_folder(tmp_path, monkeypatch):
    src = tmp_path / "src"
    src.mkdir()
    (src / "a.mat").write_bytes(b"affine")
    (src / "w.nii.gz").write_bytes(b"warp" * 100)
    monkeypatch.delenv(bc.ENV, raising=False)
    bc.store("register", "k1", src, ["a.mat", "w.nii.gz"])
    assert not bc.fetch("register", "k1", tmp_path / "d0", ["a.mat"])
    monkeypatch.setenv(bc.ENV, str(tmp_path / "cache"))
    assert not bc.fetch("register", "k1", tmp_path / "d1", ["a.mat"])
    bc.store("register", "k1", src, ["a.mat", "w.nii.gz"])
    assert bc.fetch("register", "k1", tmp_path / "d2", ["a.mat", "w.nii.gz"])
    assert (tmp_path / "d2" / "w.nii.gz").read_bytes() == b"warp" * 100
    assert not bc.fetch("register", "k1", tmp_path / "d3", ["a.mat", "inverse.nii.gz"])  # not all there: a miss
    assert [p.name for p in (tmp_path / "cache" / "register").iterdir()] == ["k1"]  # no private folder left


def test_a_second_build_of_the_same_input_waits_for_the_first(tmp_path, monkeypatch):
    import threading

    monkeypatch.setenv(bc.ENV, str(tmp_path / "cache"))
    src = tmp_path / "src"
    src.mkdir()
    order = []
    inside = threading.Event()

    def first():
        with bc.computing("brain", "k2"):
            inside.set()
            order.append("first computes")
            (src / "b.npz").write_bytes(b"mesh")
            bc.store("brain", "k2", src, ["b.npz"])
            order.append("first stored")

    def second():
        inside.wait(5)
        with bc.computing("brain", "k2"):
            order.append("second finds" if bc.fetch("brain", "k2", tmp_path / "d", ["b.npz"]) else "second computes")

    threads = [threading.Thread(target=second), threading.Thread(target=first)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(10)
    assert order == ["first computes", "first stored", "second finds"]


@pytest.mark.slow
def test_a_rebuild_from_the_cache_is_the_first_build_without_ants(real_head_builds, build_cache, tmp_path, monkeypatch):
    from stimnav.planning.subject import brain, mni, skin_from_t1
    from stimnav.planning.subject.build import build_subject
    from tests.conftest import reference

    _, first = real_head_builds("IXI012-HH-1211")
    assert all(any((build_cache / stage).iterdir()) for stage in ("register", "brain", "skin"))

    def no_ants(*a, **k):
        raise AssertionError("the cache should have answered")

    monkeypatch.setattr(mni, "register_template", no_ants)
    monkeypatch.setattr(brain, "segment_brain", no_ants)
    monkeypatch.setattr(skin_from_t1, "extract_skin", no_ants)
    again = build_subject(reference("real_heads", "ixi", "IXI012-HH-1211_T1.nii.gz"), tmp_path / "again",
                          name=first.name).subject
    for f in first.manifest.mni_warp.values():
        assert (again.folder / f).read_bytes() == (first.folder / f).read_bytes()
    for role in ("brain", "brain_full", "inner_skull", "skin"):
        assert np.array_equal(again.mesh(role).vertices, first.mesh(role).vertices)
    assert again.manifest.landmarks == first.manifest.landmarks
