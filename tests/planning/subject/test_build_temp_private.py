"""A build's temporary files stay in its private folder: what ANTsPy writes through
`tempfile.mktemp()` (Atropos' tissue probability maps `antsr*prob*.nii.gz`, the registration's
`tmp*GenericAffine.mat`) lands in the build folder, 0600, never in the shared $TMPDIR, and
the folder goes with the build. Tiny images, the same calls planning.subject.brain and planning.subject.mni make."""

from __future__ import annotations

import os
import stat
import tempfile

import numpy as np
import pytest

from stimnav.planning.subject.build_folder import new_build_folder, owner_alive, private_temp, sweep_dead_builds


@pytest.mark.slow
def test_ants_temporary_files_land_in_the_private_folder_and_are_0600(private_tmpdir):
    import ants

    folder = new_build_folder()
    assert folder.parent == private_tmpdir and stat.S_IMODE(folder.stat().st_mode) == 0o700
    rng = np.random.default_rng(0)
    data = np.zeros((24, 24, 24), np.float32)
    data[4:20, 4:20, 4:20] = 50.0 + 10.0 * rng.random((16, 16, 16))
    data[8:16, 8:16, 8:16] = 100.0 + 10.0 * rng.random((8, 8, 8))
    with private_temp(folder) as tmp:
        img, mask = ants.from_numpy(data), ants.from_numpy((data > 0).astype(np.float32))
        seg = ants.atropos(a=img, x=mask, i="kmeans[2]", m="[0.1,1x1x1]", c="[2,0]", verbose=0)
        moved = ants.from_numpy(np.roll(data, 1, axis=0))
        reg = ants.registration(fixed=img, moving=moved, type_of_transform="Affine", aff_iterations=(5, 0, 0, 0))
        made = [f for f in os.listdir(tmp)]
        modes = {f: stat.S_IMODE(os.stat(os.path.join(tmp, f)).st_mode) for f in made}
    assert len(seg["probabilityimages"]) == 2 and reg["fwdtransforms"]
    assert any("prob" in f for f in made) and any(f.endswith("GenericAffine.mat") for f in made), made
    assert all(m == 0o600 for m in modes.values()), modes
    assert all(str(t).startswith(str(tmp)) for t in reg["fwdtransforms"])
    assert sorted(os.listdir(private_tmpdir)) == [folder.name]  # nothing beside the private folder
    assert tempfile.gettempdir() == str(private_tmpdir) and os.environ["TMPDIR"] == str(private_tmpdir)  # restored


def test_only_folders_of_dead_owners_are_swept(private_tmpdir):
    mine = new_build_folder()
    dead_pid = os.fork()
    if dead_pid == 0:
        os._exit(0)
    os.waitpid(dead_pid, 0)
    theirs = new_build_folder(pid=dead_pid)  # written while the pid was a zombie: then reaped
    (theirs / "IM0001.dcm").write_bytes(b"\0" * 128 + b"DICM")
    other = private_tmpdir / "not-ours"
    other.mkdir()
    assert owner_alive((mine / "owner").read_text()) and not owner_alive((theirs / "owner").read_text())
    assert sweep_dead_builds() == 1
    assert mine.is_dir() and not theirs.exists() and other.is_dir()
