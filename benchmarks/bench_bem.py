"""The boundary-element E-field (planning.dose.bem, bem_head): accuracy and cost (plain script).

    python benchmarks/bench_bem.py [--real-head DIR] [--skip-resolution]

1. `spheres` (four concentric shells, 94/88/82/80 mm; cortex read out at 75 mm): BEM vs the
   sphere's closed form for four fig8-70 poses, against mesh resolution (icosphere subdivisions
   of each shell; the spheres subject's own is 4/3/4/4): error relative to the cortex peak, the largest
   relative magnitude error and direction error at every cortical point, and among the points
   above 10 % of the peak; precompute (assemble + invert) and per-pose time on the cortex.
2. Colin 27 (and a built real head with --real-head DIR: `stimnav subject build T1 --out DIR`):
   precompute (cold, then cached) and per-pose time on the full cortex, against the 60 s / 20 ms
   goals and the sphere's cost; the brain envelope (cortical points enclosed, margins); the
   three-compartment head (no CSF) beside the four; sphere vs BEM at the hand knob, DLPFC
   (Beam F3) and 10-10 positions: |E|, direction, best handle angle (normal objective), %MSO for
   100 V/m, and |E| without CSF; the field through scalp, skull, CSF and brain under the coil, and
   on the cortex's crowns against its sulcal walls.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import trimesh

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks._timing import fmt, per_call  # noqa: E402


def sphere_pose(radius_mm: float = 94.0, target=(20.0, 10.0, 72.0), angle_deg: float = 30.0):
    from stimnav.planning.placement.coil import CoilGeometry, DEFAULT_COIL_RADIUS_MM, place_coils
    from stimnav.planning.placement.scalp import surface_of

    skin = surface_of(trimesh.creation.icosphere(5, radius_mm))
    return place_coils(skin, np.array([target], float), angle_deg, CoilGeometry(radius_mm=DEFAULT_COIL_RADIUS_MM)).image_from_tool[0]


# the verification poses: the first is the tests' and the docs' table's; the others move the coil
# over the sphere and turn it
SPHERE_POSES = (((20.0, 10.0, 72.0), 30.0), ((-40.0, 20.0, 60.0), -45.0), ((0.0, -50.0, 70.0), 90.0), ((60.0, 0.0, 30.0), 10.0))


def spheres_errors(E: np.ndarray, ref: np.ndarray) -> dict:
    n_e, n_r = np.linalg.norm(E, axis=1), np.linalg.norm(ref, axis=1)
    pk = n_r.max()
    mag = np.abs(n_e - n_r) / n_r
    ang = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", E, ref) / (n_e * n_r), -1, 1)))
    big = n_r >= 0.1 * pk
    return {"vec_over_peak": float((np.linalg.norm(E - ref, axis=1) / pk).max()), "mag_max": float(mag.max()),
            "ang_max_deg": float(ang.max()), "mag_max_10pc": float(mag[big].max()), "ang_max_10pc_deg": float(ang[big].max()),
            "worst_at_of_peak": float(n_r[np.argmax(mag)] / pk)}


def shell_layers(subs):
    """The spheres head's four shells as icospheres of these subdivisions (scalp, outer skull,
    inner skull, brain)."""
    from stimnav.planning.dose.bem_head import SIGMA_S_M
    from stimnav.planning.subject.spheres import RADII_MM

    sig = {"scalp": "scalp", "outer_skull": "skull", "inner_skull": "csf", "brain": "brain"}
    return [(k, trimesh.creation.icosphere(s, RADII_MM[k]), SIGMA_S_M[sig[k]]) for k, s in zip(sig, subs)]


def resolution_table(subs=((3, 2, 2, 2), (3, 3, 3, 3), (4, 2, 2, 2), (4, 3, 3, 3), (4, 3, 4, 3), (4, 3, 3, 4), (4, 3, 4, 4))) -> None:
    from stimnav.planning.dose.bem_head import build_head
    from stimnav.planning.dose.coil_models import get_coil
    from stimnav.planning.dose.sphere import Sphere, efield_at
    from stimnav.planning.subject.spheres import RADII_MM

    coil = get_coil("fig8-70")
    poses = [sphere_pose(target=t, angle_deg=a) for t, a in SPHERE_POSES]
    cortex = trimesh.creation.icosphere(4, RADII_MM["cortex"]).vertices
    refs = [efield_at(cortex, T, coil, 1.0, Sphere(np.zeros(3), RADII_MM["inner_skull"]), exact=True) for T in poses]
    print(f"spheres: {len(poses)} fig8-70 poses, {len(cortex)} cortex points; first pose / worst of the {len(poses)}")
    print("| scalp / outer / inner / brain faces | n | |E-E_ref| / peak | max magnitude err, every point (its |E| / peak) "
          "| max angle, every point | points >= 10 % of peak: mag, angle | precompute | per pose |")
    print("|---|---|---|---|---|---|---|---|")
    for sb in subs:
        head = build_head(shell_layers(sb), {k: 10**9 for k in ("scalp", "outer_skull", "inner_skull", "brain")})
        es = [spheres_errors(head.efield(cortex, T, coil), ref) for T, ref in zip(poses, refs)]
        w = {k: max(e[k] for e in es) for k in es[0]}
        wi = int(np.argmax([e["mag_max"] for e in es]))
        e = es[0]
        pp = per_call(lambda: head.efield(cortex, poses[0], coil), min_time_s=0.3, repeats=3)
        print(f"| {' / '.join(str(20 * 4**x) for x in sb)} | {head.n} | {100 * e['vec_over_peak']:.2f} / {100 * w['vec_over_peak']:.2f} % | "
              f"{100 * e['mag_max']:.2f} / {100 * w['mag_max']:.2f} % ({100 * es[wi]['worst_at_of_peak']:.1f} %) | "
              f"{e['ang_max_deg']:.2f} / {w['ang_max_deg']:.2f} deg | "
              f"{100 * e['mag_max_10pc']:.2f} / {100 * w['mag_max_10pc']:.2f} %, {e['ang_max_10pc_deg']:.2f} / {w['ang_max_10pc_deg']:.2f} deg | "
              f"{head.precompute_s:.1f} s | {fmt(pp)} |", flush=True)


def head_figures(subject_ref: str, positions=("C3", "C4", "FC3", "CP3", "F4", "Fz", "Cz", "P3")) -> None:
    from stimnav.planning.dose.bem_head import MAP_POSES, build_head, sample_poses, subject_head, subject_layers
    from stimnav.planning.dose.coil_models import get_coil
    from stimnav.planning.dose.efield import FieldModel, plan_efield, subject_sphere
    from stimnav.planning.dose.sphere import efield_at, mso_percent
    from stimnav.planning.subject.model import load_subject
    from stimnav.planning.targets import named as nt

    s = load_subject(subject_ref)
    coil = get_coil("fig8-70")
    cx = np.asarray(s.cortex.vertices)
    layers = subject_layers(s)
    head = build_head(layers)  # cold: not from the cache
    el = head.elements
    print(f"\n{s.name}: BEM on {', '.join(head.names)}: {len(el.areas_mm2)} triangles "
          f"({', '.join(str(int((el.surface == k).sum())) for k in range(len(head.names)))}); cortex {len(cx)} points")
    if head.notes:
        nt_ = head.notes
        print(f"brain envelope: cortex points enclosed {nt_['cortex_points'] - nt_['csf_points']} of {nt_['cortex_points']} "
              f"(least margin {nt_['envelope_margin_mm']:.2f} mm), least gap to the inner skull {nt_['envelope_gap_mm']:.2f} mm")
    head3 = build_head(subject_layers(s, csf=False))
    print(f"three compartments (no CSF): {head3.n} triangles, precompute {head3.precompute_s:.1f} s")
    t = time.perf_counter()
    tg = cx[cx[:, 2] > np.quantile(cx[:, 2], 0.3)]
    rm = head.reduced_map(cx, sample_poses(s.skin, tg, MAP_POSES), coil)
    t_map = time.perf_counter() - t
    print(f"precompute (cold): head {head.precompute_s:.1f} s + cortex map ({MAP_POSES} poses) {t_map:.1f} s "
          f"= {head.precompute_s + t_map:.1f} s (goal 60 s)")
    cached = subject_head(s)  # writes / reads the subject folder's cache
    t = time.perf_counter()
    subject_head(load_subject(subject_ref))
    print(f"cached head read: {time.perf_counter() - t:.2f} s")
    site = nt.m1_hand(s)
    from stimnav.planning.placement.coil import place_coils
    from stimnav.planning.placement.scalp import surface_of

    T = place_coils(surface_of(s.skin), np.asarray(site.target().point_mm, float)[None], -45.0).image_from_tool[0]
    sph = subject_sphere(s, T)
    pp = per_call(lambda: head.efield_reduced(rm, cx, T, coil))
    pd = per_call(lambda: head.efield(cx, T, coil), min_time_s=0.3, repeats=3)
    ps = per_call(lambda: efield_at(cx, T, coil, 1.0, sph))
    print(f"one pose on the cortex: BEM (cortex map) {fmt(pp)} (goal 20 ms), BEM direct {fmt(pd)}, sphere {fmt(ps)}")
    errs = []
    for Tn in sample_poses(s.skin, tg, 10, seed=99):
        Ed, Er = head.efield(cx, Tn, coil), head.efield_reduced(rm, cx, Tn, coil)
        errs.append(np.linalg.norm(Ed - Er, axis=1).max() / np.linalg.norm(Ed, axis=1).max())
    print(f"cortex map vs direct BEM on 10 new poses: max |dE| / peak {100 * max(errs):.2f} %, median {100 * np.median(errs):.2f} %")
    E_b, E_s = head.efield(cx, T, coil), efield_at(cx, T, coil, 1.0, sph, exact=True)
    near = np.linalg.norm(E_s, axis=1) > 0.5 * np.linalg.norm(E_s, axis=1).max()
    print(f"hand-knob pose, cortex where the sphere's |E| > 50 % of its peak ({int(near.sum())} points): "
          f"peak |E| sphere {np.linalg.norm(E_s, axis=1).max():.3f}, BEM {np.linalg.norm(E_b, axis=1).max():.3f} V/m per A/us; "
          f"median |E_bem|/|E_sphere| {np.median(np.linalg.norm(E_b[near], axis=1) / np.linalg.norm(E_s[near], axis=1)):.3f}")
    fm = {m: FieldModel(s, coil, m) for m in ("sphere", "bem")}
    sites = [("m1-hand", site), ("beam-f3", nt.beam_f3(s))] + [(p, nt.eeg_target(s, p)) for p in positions]
    csf_layer(s, head, T, coil)
    print("| target | |E| sphere | |E| BEM, same pose | angle between | best handle (normal) sphere / BEM | %MSO (100 V/m) sphere / BEM "
          "| |E| BEM without CSF, same pose | without / with CSF |")
    print("|---|---|---|---|---|---|---|---|")
    for name, st in sites:
        t3 = np.asarray(st.target().point_mm, float)
        r = {m: plan_efield(s, t3, coil, optimise=True, objective="normal", model=fm[m]) for m in fm}
        es, eb = r["sphere"].e_at_target, r["bem"].e_at_target
        # the same pose for both: the sphere's best, field from each model
        eb_same = fm["bem"].at(t3[None], r["sphere"].image_from_coil)[0]
        ang = np.degrees(np.arccos(np.clip(es @ eb_same / np.linalg.norm(es) / np.linalg.norm(eb_same), -1, 1)))
        e3 = head3.efield(t3[None], r["sphere"].image_from_coil, coil)[0]
        print(f"| {name} | {np.linalg.norm(es):.3f} | {np.linalg.norm(eb_same):.3f} | {ang:.1f} deg | "
              f"{r['sphere'].best_angle_deg:.0f} / {r['bem'].best_angle_deg:.0f} deg | "
              f"{mso_percent(np.linalg.norm(es), 100.0):.0f} / {mso_percent(np.linalg.norm(eb), 100.0):.0f} % | "
              f"{np.linalg.norm(e3):.3f} | {100 * (np.linalg.norm(e3) / np.linalg.norm(eb_same) - 1):+.1f} % |", flush=True)
    # the whole cortex for the hand-knob pose, three vs four compartments
    E4, E3 = head.efield(cx, T, coil), head3.efield(cx, T, coil)
    n4, n3 = np.linalg.norm(E4, axis=1), np.linalg.norm(E3, axis=1)
    big = n4 >= 0.5 * n4.max()
    print(f"hand-knob pose, cortex where |E| >= 50 % of the peak ({int(big.sum())} points): without / with CSF median "
          f"{np.median(n3[big] / n4[big]):.3f}, range {np.min(n3[big] / n4[big]):.3f}-{np.max(n3[big] / n4[big]):.3f}; "
          f"peak {n3.max():.3f} / {n4.max():.3f} V/m per A/us")


def csf_layer(s, head, T, coil) -> None:
    """What the CSF compartment shows under the coil: |E| along the line from the coil centre
    towards the head centre, through scalp, skull, CSF and brain (the normal component jumps by
    sigma_brain / sigma_csf at the envelope), and on the cortex crowns (nearest the envelope)
    against the sulcal walls and fundi (deeper under it)."""
    from stimnav.planning.dose.bem_envelope import _surface_distance
    from stimnav.planning.dose.bem_head import _winding_number

    if len(head.surfaces) < 4:
        return
    c = np.asarray(T)[:3, 3]
    z = np.asarray(T)[:3, 2]  # into the head
    depth = np.arange(0.0, 40.0, 0.5)
    line = c + depth[:, None] * z
    inside = [(_winding_number(line, v, f) > 0.5) for v, f in head.surfaces]
    comp = np.sum(inside, axis=0)  # 0 air, 1 scalp, 2 skull, 3 CSF, 4 brain
    E = head.efield(line[comp > 0], T, coil)
    names = {1: "scalp", 2: "skull", 3: "CSF", 4: "brain"}
    en = np.abs(E @ z)
    d = depth[comp > 0]
    k = comp[comp > 0]
    print("under the hand-knob coil, along its axis (depth from the coil face): " + "; ".join(
        f"{names[j]} {d[k == j].min():.1f}-{d[k == j].max():.1f} mm |E| {np.linalg.norm(E[k == j], axis=1).min():.3f}-"
        f"{np.linalg.norm(E[k == j], axis=1).max():.3f}, |E.z| {en[k == j].min():.3f}-{en[k == j].max():.3f}"
        for j in (1, 2, 3, 4) if (k == j).any()))
    cx = np.asarray(s.cortex.vertices)
    env = trimesh.Trimesh(*head.surfaces[3], process=False)
    near = np.linalg.norm(cx - c, axis=1) < 30.0
    dist = _surface_distance(env, cx[near])
    En = np.linalg.norm(head.efield(cx[near], T, coil), axis=1)
    crown, wall = dist < 3.0, dist > 6.0
    if crown.any() and wall.any():
        print(f"cortex within 30 mm of the coil: crowns (< 3 mm under the envelope, {int(crown.sum())} points) median |E| "
              f"{np.median(En[crown]):.3f}, walls and fundi (> 6 mm, {int(wall.sum())}) {np.median(En[wall]):.3f} V/m per A/us")


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--real-head", default=None)
    ap.add_argument("--skip-resolution", action="store_true")
    ap.add_argument("--only-resolution", action="store_true")
    a = ap.parse_args()
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores (shared machine)")
    if not a.skip_resolution:
        resolution_table()
    if not a.only_resolution:
        head_figures("colin27")
        head_figures("fsaverage")
        if a.real_head:
            head_figures(a.real_head)
