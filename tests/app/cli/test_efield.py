"""`stimnav efield` with a named target (issue 29): `--position`, `--mni`, `--preset` work
like `--target` at the point `stimnav targets` names, and the normal field it prints has the
sign its sweep maximised."""

from __future__ import annotations

import numpy as np
import pytest

from tests.conftest import run_cli


def _efield(*args):
    r = run_cli("efield", "--subject", "colin27", "--coil", "fig8-70", "--json", *args)
    assert r.returncode == 0, r.stderr
    return r.json()


@pytest.mark.slow
def test_the_normal_field_has_the_sign_the_sweep_maximised():
    """`--objective normal` maximises E along the inward cortex normal; the printed
    e_normal_at_target_v_m is that same component (it printed the outward one, -0.625 after a
    sweep that maximised +0.625)."""
    d = _efield("--target=-37,-21,58", "--optimise", "--objective", "normal", "--angles", "12")
    best = max(d["sweep"]["score_v_m"])
    assert best > 0.1  # a figure-of-eight over the knob drives current into the cortex at its best angle
    assert d["e_normal_at_target_v_m"] == pytest.approx(best, rel=0.02)  # the sweep's field vs the exact one
    # and it is E along the inward normal of the cortex mesh at the target, computed here
    from stimnav.planning.dose.efield import cortex_normal_at
    from stimnav.planning.subject.model import load_subject

    n_out = cortex_normal_at(load_subject("colin27"), np.array(d["target_mm"]))
    assert d["e_normal_at_target_v_m"] == pytest.approx(-float(np.dot(d["e_at_target"], n_out)), rel=1e-9)


@pytest.mark.slow
def test_a_named_target_works_like_target():
    """--position C3 is --target at C3's cortex point as `stimnav targets` gives it; so are
    --mni and --preset with --anterior-cm."""
    for named, targets_args in ((("--position", "C3"), ("--position", "C3")),
                                (("--mni=-38,44,26",), ("--mni=-38,44,26",)),
                                (("--preset", "m1-hand", "--anterior-cm", "5"), ("--preset", "m1-hand", "--anterior-cm", "5"))):
        site = run_cli("targets", "--subject", "colin27", *targets_args, "--json").json()
        by_name = _efield(*named)
        by_point = _efield("--target=" + ",".join(f"{v:.9f}" for v in site["cortex_mm"]))
        assert np.allclose(by_name["target_mm"], site["cortex_mm"])
        assert by_name["named_target"]["name"] == site["name"]
        assert np.allclose(by_name["image_from_coil"], by_point["image_from_coil"], atol=1e-6), named
        assert by_name["e_at_target_v_m"] == pytest.approx(by_point["e_at_target_v_m"], rel=1e-6)
