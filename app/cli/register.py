"""`stimnav register`: landmark registration (image <- tracker), its errors, surface refinement."""

from __future__ import annotations

# deferred imports: every subcommand module is imported to build the parser (app.cli.build_parser),
# so each command loads its rooms (numpy, trimesh, Pinocchio, viser...) only when it runs.

import argparse

from stimnav.app.cli.arg_types import finite_float
import csv
import math
import warnings
from pathlib import Path

from stimnav.app.cli import CliError, print_json
from stimnav.app.cli.landmark_option import add_landmark_convention, apply_landmark_convention

LABELS = ("image", "tracker")  # how errors name the two landmark files


def add_parser(sub) -> None:
    p = sub.add_parser(
        "register",
        help="register image and tracker landmarks: transform, FRE, residuals, predicted TRE",
        description="Fit image_from_tracker to landmarks named in both CSV files (header name,x,y,z, mm), "
        "report per-landmark residuals, FRE and the predicted TRE at targets (Fitzpatrick 1998, eq. 46); "
        "optionally refine with head points digitised in tracker space: a hair-aware robust fit onto the subject's "
        "skin that estimates the hair lift and names a landmark the head shape disagrees with.",
    )
    p.add_argument("--image", metavar="IMAGE.csv",
                   help="landmarks in image space: name,x,y,z (mm); default with --subject: the subject's own "
                   "(under --landmark-convention)")
    p.add_argument("--tracker", required=True, metavar="TRACKER.csv", help="the same names in tracker (head-marker) space")
    p.add_argument("--head-points", metavar="PTS",
                   help="head points in tracker space: .csv (x,y,z or name,x,y,z mm, optional on_hair column), "
                   "Polhemus .pos/.hsp/.elp, or MNE .fif (needs mne)")
    p.add_argument("--head-points-unit", default="auto", choices=("auto", "m", "cm", "mm"),
                   help="unit of a Polhemus head-point file (default auto: by the head's size)")
    p.add_argument("--use-landmarks", default="auto", metavar="auto|all|none|NAMES",
                   help="landmarks fitted with the head shape: auto (those the head shape agrees with, default), "
                   "all, none, or names such as nasion")
    p.add_argument("--on-exceed", default=None, choices=("diagnose", "raise", "clip"),
                   help="a head-shape correction beyond the bound: report it with the diagnosis (default), refuse, or clip")
    p.add_argument("--subject", help="subject whose skin the head points are fitted to (built-in name or folder)")
    p.add_argument("--targets", metavar="TARGETS.csv", help="targets in image space: name,x,y,z (mm)")
    p.add_argument("--fle-mm", default="2.0", metavar="MM",
                   help="RMS fiducial localisation error for the TRE prediction (default 2.0), or 'fre' to estimate it from the FRE")
    p.add_argument("--max-change-mm", type=finite_float, default=10.0, help="bound on the surface correction at the head (default 10)")
    p.add_argument("--max-change-deg", type=finite_float, default=10.0, help="bound on the surface correction's rotation (default 10)")
    p.add_argument("--clip", action="store_true", help="clip a surface correction beyond the bound instead of refusing it")
    p.add_argument("--joint", action="store_true",
                   help="refine with the landmarks and the head points together (weighted by --fle-mm and --point-noise-mm)")
    p.add_argument("--point-noise-mm", type=finite_float, default=1.0, metavar="MM",
                   help="RMS 3-D scatter of the head points about the skin, for --joint (default 1.0)")
    p.add_argument("--max-scatter-mm", type=finite_float, default=5.0, metavar="MM",
                   help="the largest point-to-skin scatter (SD, mm) a head shape of this head may show before it is "
                   "refused as another head's or a wrong unit's (default 5, the noisiest real digitisations)")
    add_landmark_convention(p)
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p.set_defaults(func=cmd_register)


def read_points(path: str, what: str, names_required: bool = True) -> tuple[list[str], list[list[float]]]:
    """Rows of a `name,x,y,z` CSV (or `x,y,z` when names are optional), kept as written.

    Duplicates are passed on so the registration's own checks name them; a NaN or inf is
    refused here, naming the file and line.
    """
    from stimnav.planning.files.bounded_read import read_text
    from stimnav.planning.files.csv_rows import csv_rows

    # utf-8-sig: spreadsheets often start a CSV with a byte-order mark.
    text = read_text(path, encoding="utf-8-sig", errors="replace", what=f"{what} file {Path(path).name}")
    rows = [r for r in csv_rows(text.splitlines(), f"{what} file {Path(path).name}") if r and any(c.strip() for c in r)
            and not r[0].lstrip().startswith("#")]
    label = f"{what} file {Path(path).name}"
    if not rows:
        raise CliError(f"{label} is empty: expected a header name,x,y,z and one row per point")
    header = [h.strip().lower() for h in rows[0]]
    named = header == ["name", "x", "y", "z"]
    if not named and not (header == ["x", "y", "z"] and not names_required):
        want = "name,x,y,z" if names_required else "x,y,z or name,x,y,z"
        raise CliError(f"{label}: the header must be {want} (got {','.join(rows[0])})")
    names, xyz = [], []
    for i, r in enumerate(rows[1:], start=2):
        if len(r) != len(header):
            raise CliError(f"{label} line {i}: expected {len(header)} columns ({','.join(header)}), got {len(r)}")
        try:
            xyz.append([float(v) for v in r[-3:]])
        except ValueError:
            raise CliError(f"{label} line {i}: x, y, z must be numbers in mm (got {','.join(r[-3:])})") from None
        if not all(math.isfinite(v) for v in xyz[-1]):
            who = f" ({r[0].strip()})" if named else ""
            raise CliError(f"{label} line {i}{who}: x, y, z must be finite numbers in mm (got {','.join(r[-3:])})")
        names.append(r[0].strip() if named else f"p{i - 1}")
    if not xyz:
        raise CliError(f"{label} has a header but no points")
    return names, xyz


def _fle(value: str) -> float | None:
    if value.strip().lower() == "fre":
        return None
    try:
        fle = float(value)
    except ValueError:
        raise CliError(f"--fle-mm must be a number of mm or 'fre', got {value!r}") from None
    if not math.isfinite(fle) or fle <= 0:
        raise CliError(f"--fle-mm must be a positive number of mm, got {value}")
    return fle


def cmd_register(args: argparse.Namespace) -> int:
    import numpy as np

    from stimnav.registration.points import fit_points

    fle = _fle(args.fle_mm)
    if args.head_points and not args.subject:
        raise CliError("--head-points needs --subject (the skin to fit them to), e.g. --subject colin27")
    if args.subject and not args.head_points and args.image:
        raise CliError("--subject is only used with --head-points (scalp points to refine with) or without --image "
                       "(the subject's landmarks)")
    if not args.image and not args.subject:
        raise CliError("give --image IMAGE.csv (image landmarks), or --subject S to use the subject's own landmarks")
    if args.landmark_convention and not args.subject:
        raise CliError("--landmark-convention needs --subject (the subject whose landmarks it places)")
    if args.joint and not args.head_points:
        raise CliError("--joint needs --head-points and --subject (scalp points to fit with the landmarks)")
    for flag, v in (("--max-change-mm", args.max_change_mm), ("--max-change-deg", args.max_change_deg),
                    ("--point-noise-mm", args.point_noise_mm), ("--max-scatter-mm", args.max_scatter_mm)):
        if not math.isfinite(v) or v <= 0:
            raise CliError(f"{flag} must be a positive number, got {v}")

    tracker = read_points(args.tracker, "tracker landmarks")
    if args.image:
        image = read_points(args.image, "image landmarks")
    else:  # the subject's landmarks for the names touched (a name the subject lacks is left out)
        image = _subject_image_landmarks(args, tracker[0])
        keep = [tracker[0].index(n) for n in image[0]]
        tracker = ([tracker[0][i] for i in keep], [tracker[1][i] for i in keep])
    targets = read_points(args.targets, "targets") if args.targets else None
    head = _read_head(args) if args.head_points else None

    pairs = ((image[0], np.array(image[1])), (tracker[0], np.array(tracker[1])))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # they come back in fit.warnings
        fit = fit_points(*pairs, fle_mm=fle if fle is not None else 2.0, labels=LABELS)
        fle_used = fle if fle is not None else fit.estimated_fle_mm()
        if fle is None and fle_used > 0:  # again, so the warnings quote the estimated FLE
            fit = fit_points(*pairs, fle_mm=fle_used, labels=LABELS)
    out: dict = {
        "image_from_tracker": fit.a_from_b,
        "fre_mm": fit.fre_mm,
        "residuals_mm": fit.residuals_mm,
        "fle_mm": fle_used,
        "fle_source": "given" if fle is not None else "estimated from FRE",
        "spread_ratio": fit.spread_ratio,
        "warnings": list(fit.warnings),
    }
    if targets is not None:
        _check_targets(targets)
        tre = fit.predicted_tre(np.array(targets[1]), fle_mm=fle_used) if fle_used > 0 else np.zeros(len(targets[0]))
        out["tre_mm"] = dict(zip(targets[0], map(_finite, tre)))

    out["diagnosis"] = []
    if head is not None:
        joint = None
        if args.joint:
            if not fle_used > 0:
                raise CliError("--joint needs a positive FLE: the FRE is 0, give --fle-mm")
            order = {n: i for i, n in enumerate(tracker[0])}
            joint = (fit.fiducials_a, np.array(tracker[1])[[order[n] for n in fit.names]], fle_used)
        shape = _head_shape(args, fit.a_from_b, head, dict(zip(*image)), dict(zip(*tracker)))
        out["diagnosis"] = [_with_flag(d.as_dict()) for d in shape.diagnosis]
        if joint is not None:
            out["refined"] = _refine(args, fit.a_from_b, head.points_mm, targets, joint)
            out["refined"]["lift_mm"] = None  # the plain joint fit models no hair
        else:
            out["refined"] = _block(shape.refinement, targets, joint=False)
            out["refined"].update(_shape_extras(shape))
        out["warnings"] += out["refined"].pop("warnings")

    if args.json:
        print_json(out)
    else:
        _print_text(out)
    return 0


def _check_targets(targets) -> None:
    import numpy as np

    seen = set()
    for n, p in zip(*targets):
        if n in seen:
            raise CliError(f"targets: {n!r} appears twice; give each target a unique name")
        seen.add(n)
        if not np.all(np.isfinite(p)):
            raise CliError(f"targets: {n!r} has a NaN or infinite coordinate")


def _read_head(args):
    from stimnav.registration.headshape_io import read_head_shape

    head = read_head_shape(args.head_points, unit=args.head_points_unit)
    if len(head.points_mm) == 0:
        raise CliError(f"head-point file {Path(args.head_points).name} holds no head points (only fiducials or electrodes)")
    return head


_SUBJECTS: dict = {}  # one load per subject and run: the landmarks and the head shape share it


def _subject(args):
    from stimnav.planning.subject.model import load_subject

    key = (args.subject, args.landmark_convention)
    if key not in _SUBJECTS:
        _SUBJECTS[key] = apply_landmark_convention(load_subject(args.subject), args)
    return _SUBJECTS[key]


def _subject_image_landmarks(args, names: list[str]) -> tuple[list[str], list[list[float]]]:
    """The subject's landmarks (under --landmark-convention) for the names touched, in the tracker file's order."""
    lm = _subject(args).landmarks
    have = [n for n in names if n in lm]
    if len(have) < 3:
        raise CliError(f"subject {args.subject} has landmarks {', '.join(lm) or 'none'}; the tracker file names "
                       f"{', '.join(names)}: name at least 3 of the subject's, or give --image")
    return have, [[float(x) for x in lm[n]] for n in have]


def _head_shape(args, image_from_tracker, head, image_lm: dict, tracker_lm: dict):
    """The hair-aware head-shape registration (registration.headshape) with its diagnosis."""
    import numpy as np

    from stimnav.registration.headshape import register_head_shape

    subject = _subject(args)
    image_lm = {**{k: np.asarray(v, float) for k, v in subject.landmarks.items()},
                **{k: np.asarray(v, float) for k, v in image_lm.items()}}
    on_exceed = args.on_exceed or ("clip" if args.clip else "diagnose")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return register_head_shape(
            image_from_tracker, head.points_mm, subject.skin, image_lm,
            {k: np.asarray(v, float) for k, v in tracker_lm.items()},
            on_hair=head.on_hair, electrodes_tracker=head.electrodes_mm if len(head.electrodes_mm) else None,
            use_landmarks=args.use_landmarks, point_noise_mm=args.point_noise_mm,
            max_translation_mm=args.max_change_mm, max_rotation_deg=args.max_change_deg, on_exceed=on_exceed,
            max_scatter_mm=args.max_scatter_mm)


def _with_flag(d: dict) -> dict:
    """The diagnosis with the command-line form of its alternative."""
    d["message"] += f" (--use-landmarks {d['alternative']['use_landmarks']})"
    return d


def _shape_extras(shape) -> dict:
    import numpy as np

    from collections import Counter

    return {
        "lift_mm": _finite(shape.lift_mm) if np.isfinite(shape.lift_mm) else None,
        "cap_lift_mm": _finite(shape.cap_lift_mm) if np.isfinite(shape.cap_lift_mm) else None,
        "landmarks_used": list(shape.landmarks_used),
        "on_hair": int((shape.groups == 1).sum()),
        "regions": dict(Counter(shape.regions)),
        "warnings": list(shape.refinement.warnings)
        + [w for w in shape.warnings if w not in shape.refinement.warnings and w not in {d.message for d in shape.diagnosis}],
    }


def _refine(args, image_from_tracker, points, targets, joint=None) -> dict:
    from stimnav.registration.surface import refine_on_surface

    skin = _subject(args).skin
    extra = {} if joint is None else dict(landmarks=joint[:2], fle_mm=joint[2], point_noise_mm=args.point_noise_mm)
    on_exceed = "clip" if (args.clip or args.on_exceed == "clip") else "raise"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = refine_on_surface(image_from_tracker, points, skin,
                                max_translation_mm=args.max_change_mm, max_rotation_deg=args.max_change_deg,
                                on_exceed=on_exceed, **extra)
    return _block(res, targets, joint is not None)


def _block(res, targets, joint: bool) -> dict:
    import numpy as np

    block = {
        "image_from_tracker": res.refined,
        "surface_rms_before_mm": res.rms_before_mm,
        "surface_rms_after_mm": res.rms_after_mm,
        "inlier_rms_after_mm": _finite(res.inlier_rms_after_mm),
        "outliers": [int(i) for i in res.outliers],
        "change_mm": res.change_mm,
        "change_deg": res.change_deg,
        "clipped": res.clipped,
        "converged": res.converged,
        "iterations": res.iterations,
        "rotation_sd_deg": _finite(res.rotation_sd_deg()),
        "warnings": list(res.warnings),
        "joint": joint,
    }
    if joint:
        block["landmark_rms_before_mm"] = res.landmark_rms_before_mm
        block["landmark_rms_after_mm"] = res.landmark_rms_after_mm
    if targets is not None:
        tre = res.predicted_tre(np.array(targets[1]))
        block["surface_tre_mm"] = dict(zip(targets[0], map(_finite, tre)))
    return block


def _finite(x) -> float | None:
    """JSON has no NaN/inf: an undetermined value is null."""
    x = float(x)
    return x if math.isfinite(x) else None


def _print_text(out: dict) -> None:
    def matrix(m):
        for row in m:
            print("  " + " ".join(f"{v:11.5f}" for v in row))

    print("image_from_tracker")
    matrix(out["image_from_tracker"])
    print(f"FRE {out['fre_mm']:.2f} mm   (FLE {out['fle_mm']:.2f} mm, {out['fle_source']})")
    print("residuals (mm)")
    for n, r in out["residuals_mm"].items():
        print(f"  {n:<16} {r:6.2f}")
    if "tre_mm" in out:
        print("predicted RMS TRE at targets (mm)")
        for n, t in out["tre_mm"].items():
            print(f"  {n:<16} {_fmt(t)}")
    if "refined" in out:
        r = out["refined"]
        print("surface-refined image_from_tracker" + (" (joint fit with the landmarks)" if r["joint"] else ""))
        matrix(r["image_from_tracker"])
        if r["joint"]:
            print(f"landmark RMS {r['landmark_rms_before_mm']:.2f} -> {r['landmark_rms_after_mm']:.2f} mm")
        print(f"surface RMS {r['surface_rms_before_mm']:.2f} -> {r['surface_rms_after_mm']:.2f} mm; "
              f"change {r['change_mm']:.2f} mm / {r['change_deg']:.2f} deg"
              + (" (clipped to the bound)" if r["clipped"] else "")
              + (f"; outliers {r['outliers']}" if r["outliers"] else ""))
        if r.get("lift_mm") is not None:
            print(f"estimated hair lift {r['lift_mm']:.1f} mm over {r['on_hair']} points; "
                  f"landmarks in the fit: {', '.join(r['landmarks_used']) or 'none'}")
        if "surface_tre_mm" in r:
            print("predicted RMS error from " + ("scalp-point scatter and FLE" if r["joint"] else "scalp-point scatter")
                  + " at targets (mm)")
            for n, t in r["surface_tre_mm"].items():
                print(f"  {n:<16} {_fmt(t)}")
    for d in out.get("diagnosis", []):
        print(f"diagnosis: {d['message']}")
    for w in out["warnings"]:
        if not any(w == d["message"] for d in out.get("diagnosis", [])):
            print(f"warning: {w}")


def _fmt(v) -> str:
    return f"{v:6.2f}" if v is not None else "   n/a"
