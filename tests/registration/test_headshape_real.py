"""Head shapes as real digitisers record them (issue 29): accepted on the right head, refused when
they cannot be this head's.

Ground truth is constructed: a random image_from_tracker and the digitisation model's
REAL_SESSION acquisition (scatter 2-5 mm, a tail to 30 mm, neck points below the FOV, a skin
0.5-1 mm off) on colin27 and on the real heads built as a user builds them.  The refusal
statistics are checked against distributions drawn from the assumptions they are derived from.
The seeded tables: benchmarks/bench_headshape_real.py.
"""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np
import pytest

from benchmarks._real_heads import trial, tre
from stimnav.registration import frames
from stimnav.registration.digitisation_model import REAL_SESSION, DigitisationModel, smooth_field
from stimnav.registration.errors import SurfaceRefinementError
from stimnav.registration.headshape import register_head_shape
from stimnav.registration.headshape_check import TAIL_FRACTION, coherent_misfit, median_limit_mm
from stimnav.registration.points import fit_points
from stimnav.registration.skin_index import skin_index

LM = ("nasion", "lpa", "rpa")


def quiet(fn, *a, **k):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return fn(*a, **k)


def session(subject, model, seed):
    truth, d, _, touched = trial(subject, model, seed)
    return truth, d, touched


def register(subject, points, touched, **kw):
    fit = fit_points({k: subject.landmarks[k] for k in LM}, touched).a_from_b
    return fit, quiet(register_head_shape, fit, points, subject.skin, subject.landmarks, touched, **kw)


def brain_tre(truth, estimate, subject):
    return tre(truth, estimate, np.asarray(subject.cortex.vertices)[::200])


@pytest.fixture(scope="module")
def colin():
    from stimnav.planning.subject.model import load_subject

    return load_subject("colin27")


def test_the_real_session_model_shows_what_real_sets_show(colin):
    """The MNE sample's figures (median 1.97 mm, p90 4.9 mm, max 31 mm from the skin) come out of
    the model near its lowest scatter (1.8 mm, with 3 mm of hair; the 8 % tail lifts the p90 to
    ~6 mm); the tail and the neck points are there."""
    model = dataclasses.replace(REAL_SESSION, scatter_mm=(1.8, 1.8))
    truth, d, _ = session(colin, model, 11)
    dist = np.abs(skin_index(colin.skin).signed_distance(frames.apply(truth, d.points_tracker)))
    assert len(dist) == 139
    assert 1.5 < np.median(dist) < 2.8 and 4.0 < np.percentile(dist, 90) < 7.5, (np.median(dist), np.percentile(dist, 90))
    assert dist.max() > 15.0
    below = frames.apply(truth, d.points_tracker)[:, 2] < colin.skin.bounds[0][2]
    assert below.sum() == round(REAL_SESSION.below_fov_fraction * 139)


@pytest.mark.slow
def test_the_motivating_head_shape_registers_by_default(colin):
    """A head shape like the MNE sample's is refused no more: the old rule (2.0 mm RMS of the
    inliers) refused it; the registration comes back and is good at the brain."""
    model = dataclasses.replace(REAL_SESSION, scatter_mm=(1.8, 1.8))
    for seed in (11, 12):
        truth, d, touched = session(colin, model, seed)
        fit, r = register(colin, d.points_tracker, touched)
        assert r.shape_only.inlier_rms_after_mm > 2.0  # what the old rule refused
        e = brain_tre(truth, r.refinement.refined, colin)
        assert np.sqrt(np.mean(e**2)) < 3.0 and e.max() < 6.0, (np.sqrt(np.mean(e**2)), e.max())


@pytest.mark.slow  # over a second in the quick loop
def test_the_right_head_is_accepted_at_the_noisiest_real_scatter(colin):
    model = dataclasses.replace(REAL_SESSION, scatter_mm=(5.0, 5.0), skin_error_mm=(1.0, 1.0))
    for seed in (21, 22, 23):
        truth, d, touched = session(colin, model, seed)
        register(colin, d.points_tracker, touched)  # no refusal


def test_a_file_in_cm_or_m_read_as_mm_is_refused_naming_the_unit_option(colin):
    truth, d, touched = session(colin, REAL_SESSION, 31)
    for f in (0.1, 0.001):
        with pytest.raises(SurfaceRefinementError, match="wrong unit \\(--head-points-unit"):
            register(colin, d.points_tracker * f, touched)


def test_the_median_limit_holds_for_the_model_it_is_derived_from():
    """Medians of |d| drawn as the derivation assumes (Gaussian of SD sqrt(5^2 + 1.7) with an 8 %
    tail 5-30 mm off) stay under the limit in 99.9 % of 4000 draws at 139 and at 40 points (Z = 4),
    and a scatter twice the model's exceeds it in over 90 % at 139 points."""
    rng = np.random.default_rng(0)
    sigma = np.sqrt(5.0**2 + 1.7)
    for n in (139, 40):
        k = int(round(TAIL_FRACTION * n))
        d = np.abs(rng.normal(scale=sigma, size=(4000, n)))
        d[:, :k] = rng.uniform(5, 30, size=(4000, k))
        med = np.median(d, axis=1)
        lim = median_limit_mm(n)
        assert med.max() < lim + 0.2 and np.quantile(med, 0.999) < lim, (n, med.max(), lim)
        if n == 139:
            assert np.mean(np.median(np.abs(rng.normal(scale=2 * sigma, size=(200, n))), axis=1) > lim) > 0.9
    assert median_limit_mm(139) == pytest.approx(5.3, abs=0.1)
    assert median_limit_mm(139, 8.0) > median_limit_mm(139)


def test_coherent_misfit_tells_a_patchy_misfit_from_noise(colin):
    """Independent residuals share nothing with their neighbours; a smooth field over the head
    (another head's shape, in kind) is mostly shared."""
    rng = np.random.default_rng(1)
    _, d, _ = session(colin, DigitisationModel(n_points=139), 51)
    p = d.skin_points_image
    c, rho, pairs = coherent_misfit(p, rng.normal(scale=3.0, size=len(p)))
    assert pairs > 300 and abs(rho) < 0.12 and c < 1.5, (c, rho)
    field = smooth_field(rng, p, colin.landmarks, 3.0)
    c, rho, _ = coherent_misfit(p, field + rng.normal(scale=1.0, size=len(p)))
    assert rho > 0.5 and c > 4.0, (c, rho)


@pytest.mark.slow
def test_every_real_head_accepts_its_own_head_shape_and_unlike_heads_are_refused(real_head_builds, colin):
    """REAL_SESSION on each real head built as a user builds it: accepted in every seeded trial,
    good at the brain.  Heads unlike each other (a clean digitiser: the Trio head's shape on
    colin27, colin27's on IXI015; 10/10 each in bench_headshape_real on its builds) are refused in
    nearly every trial (a build of the Trio head here let one of six through: not every trial).
    Similar real heads are not told apart (docs/registration.md, "What it cannot do")."""
    from stimnav.planning.subject.landmark_conventions import with_convention

    heads = {n: with_convention(real_head_builds(n)[1], "jurcak2007") for n in ("IXI012-HH-1211", "IXI015-HH-1258", "dicom")}
    for name, s in heads.items():
        for seed in (61, 62, 63):
            truth, d, touched = session(s, REAL_SESSION, seed)
            fit, r = register(s, d.points_tracker, touched)
            e = brain_tre(truth, r.refinement.refined, s)
            # bench_headshape_real: RMS ~2 mm over 10 trials a head, the worst trial near 4 mm
            assert np.sqrt(np.mean(e**2)) < 4.5, (name, seed, np.sqrt(np.mean(e**2)))
    for digitised, onto in ((heads["dicom"], colin), (colin, heads["IXI015-HH-1258"])):
        refused = 0
        for seed in (71, 72, 73, 74, 75, 76):
            _, d, touched = session(digitised, DigitisationModel(), seed)
            try:
                register(onto, d.points_tracker, touched)
            except SurfaceRefinementError as e:
                assert "fit no pose" in str(e) and "wrong subject" in str(e)
                refused += 1
        assert refused >= 5, (digitised.name, onto.name, refused)

@pytest.mark.slow  # over a second: out of the quick loop
def test_register_cli_returns_a_registration_for_a_real_session_and_refuses_a_cm_file(cli, colin, tmp_path):
    """The contract: `register --head-points P --subject S --json` registers a real digitisation of
    that head with default options; the same file written in cm is refused in one line naming the
    unit option."""
    from tests.conftest import assert_one_line_error

    truth, d, touched = session(colin, REAL_SESSION, 81)
    image, tracker = tmp_path / "image.csv", tmp_path / "tracker.csv"
    image.write_text("name,x,y,z\n" + "".join(f"{k},{','.join(map(str, colin.landmarks[k]))}\n" for k in LM))
    tracker.write_text("name,x,y,z\n" + "".join(f"{k},{','.join(map(str, touched[k]))}\n" for k in LM))
    for name, f in (("mm.csv", 1.0), ("cm.csv", 0.1)):
        (tmp_path / name).write_text("x,y,z\n" + "".join(f"{x:.3f},{y:.3f},{z:.3f}\n" for x, y, z in d.points_tracker * f))
    args = ["register", "--image", image, "--tracker", tracker, "--subject", "colin27", "--json", "--head-points"]
    r = cli(*args, tmp_path / "mm.csv")
    assert r.returncode == 0, r.stderr
    refined = np.array(r.json()["refined"]["image_from_tracker"])
    e = brain_tre(truth, refined, colin)
    assert np.sqrt(np.mean(e**2)) < 4.0
    assert_one_line_error(cli(*args, tmp_path / "cm.csv"), "wrong unit", "--head-points-unit")
