"""Head shapes as real digitisers record them, on every real head here (issue 29): refusals, TRE.

    python benchmarks/bench_headshape_real.py [TRIALS] [FOLDER]    (default 10 seeded trials per head)

Heads: colin27 (built in) and the real heads of ../shared/reference/real_heads (the two IXI
NIfTIs, the Trio DICOM series), built by `build_subject` as a user builds them into FOLDER (a
temporary folder by default; an existing FOLDER/<name>/subject.json is reused), with landmarks
by the default convention (planning.subject.landmark_conventions, jurcak2007).  Brain points:
every 200th vertex of the subject's cortex/brain surface.

A trial: a random image_from_tracker, the digitisation model's acquisition with REAL_SESSION
(registration.digitisation_model: 139 points, scatter SD 2-5 mm per session, 5 % of points
5-30 mm off, 3 % on the neck below the FOV, a skin model 0.5-1 mm off, 3 mm of hair, landmark
definition errors nasion 2 mm, ears 5 mm), the nasion/LPA/RPA landmark fit, then
`register_head_shape` with default options:

- right head: the head shape on its own skin; refused or not, TRE at the brain points (RMS, max
  over all trials) of the answer and of the landmarks alone;
- wrong head: the same acquisition registered onto every other head (its landmarks touched on
  the person digitised, the image landmarks of the other head); refused or not.  Also with a
  clean digitiser (the model's defaults: 60 points, 1 mm pointer, 3 mm hair);
- noise-free: the median distance of one head's shape from another's skin after the best fit
  (no noise, no hair, no tail): how alike the heads are, against what a real session of the
  right head shows (median 2-3.6 mm);
- units: the right head's points in cm read as mm, and in m: refused or not;
- the motivating case (MNE's sample: a median 1.97 mm, p90 4.9 mm, max 31 mm): a colin27 head
  shape made to those figures, accepted or not.
"""

from __future__ import annotations

import dataclasses
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks._real_heads import trial, tre  # noqa: E402
from stimnav.registration import frames  # noqa: E402
from stimnav.registration.digitisation_model import REAL_SESSION, DigitisationModel  # noqa: E402
from stimnav.registration.errors import SurfaceRefinementError  # noqa: E402
from stimnav.registration.headshape import register_head_shape  # noqa: E402
from stimnav.registration.points import fit_points  # noqa: E402

REF = Path(__file__).resolve().parents[2] / "shared" / "reference" / "real_heads"
LM = ("nasion", "lpa", "rpa")
CLEAN = DigitisationModel()
NOISE_FREE = DigitisationModel(hair_mm=0.0, pointer_noise_mm=1e-3, compression_mm=(0.0, 0.0), n_points=139)


def heads(folder: Path) -> dict:
    from stimnav.planning.subject.build import build_subject
    from stimnav.planning.subject.landmark_conventions import with_convention
    from stimnav.planning.subject.model import load_subject

    out = {"colin27": load_subject("colin27")}
    for name, src in (("IXI012", REF / "ixi" / "IXI012-HH-1211_T1.nii.gz"), ("IXI015", REF / "ixi" / "IXI015-HH-1258_T1.nii.gz"),
                      ("trio", REF / "trio_mprage_dicom")):
        dst = folder / name
        if not (dst / "subject.json").is_file():
            t = time.perf_counter()
            build_subject(src, dst, name=name)
            print(f"  ({name}: built in {time.perf_counter() - t:.0f} s)", flush=True)
        out[name] = with_convention(load_subject(dst), "jurcak2007")  # an older build: today's landmarks
    return out


def acquire(a, model, seed):
    truth, d, _, touched = trial(a, model, seed)  # the fit is redone on the head registered to
    return truth, d, touched


def register(b, d_points, touched, **kw):
    fit = fit_points({k: b.landmarks[k] for k in LM}, touched).a_from_b
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            return fit, register_head_shape(fit, d_points, b.skin, b.landmarks, touched, **kw)
        except SurfaceRefinementError as e:
            return fit, e


def main() -> None:
    trials = int(sys.argv[1]) if len(sys.argv) > 1 else 10
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(sys.argv[2]) if len(sys.argv) > 2 else Path(tmp)
        hs = heads(folder)
        names = list(hs)
        brain = {n: np.asarray(s.cortex.vertices)[::200] for n, s in hs.items()}
        print(f"REAL_SESSION, {trials} seeded trials per head, default options (max_scatter_mm 5):")
        wrong_real = {}
        for a in names:
            e_ans, e_lm, refused, times = [], [], 0, []
            for k in range(trials):
                truth, d, touched = acquire(hs[a], REAL_SESSION, 2900 + k)
                t = time.perf_counter()
                fit, r = register(hs[a], d.points_tracker, touched)
                times.append(time.perf_counter() - t)
                if isinstance(r, Exception):
                    refused += 1
                    continue
                e_ans.append(tre(truth, r.refinement.refined, brain[a]))
                e_lm.append(tre(truth, fit, brain[a]))
                for b in names:
                    if b != a:
                        wrong_real.setdefault((a, b), []).append(isinstance(register(hs[b], d.points_tracker, touched)[1],
                                                                            Exception))
            ea, el = np.concatenate(e_ans) if e_ans else np.zeros(1), np.concatenate(e_lm) if e_lm else np.zeros(1)
            print(f"  {a:8s} right head refused {refused}/{trials}; TRE RMS {np.sqrt(np.mean(ea**2)):.2f} mm, max "
                  f"{ea.max():.2f} mm (landmarks alone {np.sqrt(np.mean(el**2)):.2f} / {el.max():.2f}); "
                  f"{np.median(times):.2f} s per registration")
        print("  wrong head refused (rows: the head digitised, columns: the subject registered onto):")
        print("           " + " ".join(f"{b:>8s}" for b in names))
        for a in names:
            print(f"  {a:8s} " + " ".join(f"{'-':>8s}" if a == b else f"{sum(wrong_real[a, b]):>5d}/{len(wrong_real[a, b]):<2d}"
                                          for b in names))
        print(f"Clean digitiser (60 points, 1 mm pointer, 3 mm hair), {trials} trials, wrong head refused "
              "(diagonal: right head accepted):")
        for a in names:
            row = []
            for b in names:
                if a == b:
                    ok = 0
                    for k in range(trials):
                        _, d, touched = acquire(hs[a], CLEAN, 3900 + k)
                        ok += not isinstance(register(hs[a], d.points_tracker, touched)[1], Exception)
                    row.append(f"ok {ok}/{trials}")
                    continue
                n = 0
                for k in range(trials):
                    _, d, touched = acquire(hs[a], CLEAN, 3900 + k)
                    n += isinstance(register(hs[b], d.points_tracker, touched)[1], Exception)
                row.append(f"{n:>5d}/{trials:<2d}")
            print(f"  {a:8s} " + " ".join(f"{x:>8s}" for x in row))
        print("Noise-free head shape of one head on another's skin: median distance after the best fit (mm), "
              "* where the check refuses it:")
        import stimnav.registration.headshape as hmod

        check = hmod.check_belongs
        for a in names:
            row = []
            for b in names:
                _, d, touched = acquire(hs[a], NOISE_FREE, 4900)
                refused = isinstance(register(hs[b], d.points_tracker, touched)[1], Exception)
                hmod.check_belongs = lambda *a_, **k_: None  # the fit itself, unchecked
                try:
                    r = register(hs[b], d.points_tracker, touched)[1]
                finally:
                    hmod.check_belongs = check
                row.append(f"{np.median(np.abs(r.shape_only.residuals_mm)):.2f}{'*' if refused else ' '}")
            print(f"  {a:8s} " + " ".join(f"{x:>8s}" for x in row))
        print("Units (right head, REAL_SESSION), refused:")
        for unit, f in (("cm", 0.1), ("m", 0.001)):
            n = 0
            for a in names:
                for k in range(min(trials, 3)):
                    truth, d, touched = acquire(hs[a], REAL_SESSION, 5900 + k)
                    n += isinstance(register(hs[a], d.points_tracker * f, touched)[1], Exception)
            print(f"  points in {unit} read as mm: {n}/{len(names) * min(trials, 3)}")
        mne_like(hs["colin27"], trials)


def mne_like(colin, trials: int) -> None:
    """colin27 head shapes with the MNE sample's distance figures (median ~2 mm, p90 ~5 mm, max ~31 mm)."""
    model = dataclasses.replace(REAL_SESSION, scatter_mm=(1.8, 1.8))
    ok, figs = 0, []
    for k in range(trials):
        truth, d, touched = acquire(colin, model, 6900 + k)
        from stimnav.registration.skin_index import skin_index

        dist = np.abs(skin_index(colin.skin).signed_distance(frames.apply(truth, d.points_tracker)))
        figs.append((np.median(dist), np.percentile(dist, 90), dist.max()))
        ok += not isinstance(register(colin, d.points_tracker, touched)[1], Exception)
    f = np.array(figs)
    print(f"MNE-sample-like colin27 head shapes (distance under the true pose: median {f[:, 0].mean():.2f}, "
          f"p90 {f[:, 1].mean():.2f}, max {f[:, 2].mean():.0f} mm): accepted {ok}/{trials}")


if __name__ == "__main__":
    main()
