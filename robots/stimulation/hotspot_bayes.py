"""Hotspot search by Bayesian optimisation: few pulses, because on a real stimulator each costs 5 s.

The same coordinates as `hotspot.search` (the caller's (u, v) mm in the tangent plane and the
coil's self-rotation in degrees); `measure(u_mm, v_mm, angle_deg, intensity_pct) ->
amplitude_uv` fires one pulse (through the caller's gate and stimulator) and returns its MEP.

1. Intensity. MEPs grade with the field only above threshold (below it they are the EMG
   floor), so the search first finds the start site's threshold the way an operator does, one
   pulse a step: up in `step_pct` steps from `intensity_pct` until an MEP (>= `criterion_uv`)
   appears, or, when the first pulse already responds, down until none does; the threshold is
   taken halfway between the last intensity without an MEP and the first with one. The search
   then runs at `above_threshold` x that (default 1.2: the hotspot's field between threshold
   and the recruitment curve's half-maximum, where the log amplitude still rises with the field;
   Devanne et al. 1997's curves saturate above ~ 140 % RMT).
2. Initial design: the start site and a hexagon at `design_radius_mm` around it, the coil
   turned alternately by +- `design_angle_deg`. A design with no MEP at all raises the
   intensity by `step_pct` and is repeated (its pulses say nothing about where the peak is).
3. Bayesian optimisation (Jones, Schonlau & Welch 1998; Srinivas et al. 2010). A Gaussian process
   (scikit-learn's GaussianProcessRegressor: white noise, plus a constant times an anisotropic
   RBF, plus a quadratic trend, a squared dot-product kernel, on inputs scaled by 10 mm and 30 deg;
   hyperparameters by marginal likelihood within bounds that keep the field's millimetre-to-
   centimetre scale) models y = ln(max(amplitude, criterion / 2)): MEP sizes are log-normal
   (Goetz et al. 2014), and a pulse without an MEP is a censored value, clipped one level below
   the criterion. The next pulse goes where the posterior is least certain on a ring of
   `ring_mm` around the posterior mean's maximum (coil angles `ring_angles_deg`): the peak's
   flanks, where the log amplitude's slope says where the peak is (its top is flat: the
   field falls only ~ 2 % 3 mm from it, under one pulse's 7 % excitability noise); every
   `exploit_every`-th pulse goes to the upper confidence bound mean + `kappa` x sd over the
   candidate grid (the disc of `radius_mm`, the angle range), the classic BO step. When the
   posterior mean's maximum comes within `edge_mm` of the disc's edge, the disc moves to be
   centred on it (up to `max_shift_mm` from the start): a search started away from the hotspot
   (at C3, say) follows the larger MEPs.
4. Stop: once `min_pulses` have been spent at the search intensity, when the posterior mean's
   maximum has moved less than `stable_mm` and `stable_deg` over the last `patience` pulses;
   and always at `budget` pulses in all (the intensity steps included). The result is the
   posterior mean's maximum, refined on a finer grid around the best candidate.
"""

from __future__ import annotations

import math
import warnings
from typing import Callable

import numpy as np
from threadpoolctl import threadpool_limits

from stimnav.robots.stimulation.hotspot import HotspotResult
from stimnav.robots.stimulation.stimulator import MEP_CRITERION_UV

SCALE = np.array([10.0, 10.0, 30.0])  # mm, mm, deg: the GP's unit of input
LENGTH_MM = (4.0, 60.0)  # bounds of the RBF's length scales
LENGTH_DEG = (15.0, 200.0)


def _candidates(centre: np.ndarray, radius_mm: float, step_mm: float, angles: np.ndarray) -> np.ndarray:
    g = np.arange(-radius_mm, radius_mm + 1e-9, step_mm)
    uu, vv = np.meshgrid(g, g, indexing="ij")
    keep = uu ** 2 + vv ** 2 <= radius_mm ** 2 + 1e-9
    uv = np.c_[uu[keep], vv[keep]] + centre
    return np.c_[np.repeat(uv, len(angles), axis=0), np.tile(angles, len(uv))]


class _Model:
    """The GP on inputs centred on the start site and scaled, so that the quadratic trend's dot
    product weighs position and angle alike."""

    def __init__(self, X: np.ndarray, y: np.ndarray, origin: np.ndarray, seed: int,
                 previous: "_Model | None" = None) -> None:
        # scikit-learn on first use: importing it costs 0.5-0.7 s, which every `stimnav serve`
        # (the stimulation panel imports this module) paid before any hotspot search
        from sklearn.exceptions import ConvergenceWarning
        from sklearn.gaussian_process import GaussianProcessRegressor
        from sklearn.gaussian_process.kernels import RBF, ConstantKernel, DotProduct, WhiteKernel

        self.origin = origin
        if previous is not None:  # one pulse more: start from the last fit's hyperparameters
            kernel, restarts = previous.gp.kernel_, 0
        else:
            bounds = [tuple(np.array(LENGTH_MM) / SCALE[0])] * 2 + [tuple(np.array(LENGTH_DEG) / SCALE[2])]
            start = np.maximum(np.array([12.0, 12.0, 40.0]) / SCALE, [b[0] for b in bounds])
            kernel = (WhiteKernel(0.5, (0.02, 4.0))
                      + ConstantKernel(1.0, (0.05, 20.0)) * RBF(start, bounds)
                      + ConstantKernel(0.1, (1e-3, 10.0)) * DotProduct(1.0, (0.1, 10.0)) ** 2)
            restarts = 1
        self.gp = GaussianProcessRegressor(kernel, normalize_y=True, n_restarts_optimizer=restarts, random_state=seed)
        with warnings.catch_warnings():  # a bound reached is an answer here, not a fault
            warnings.simplefilter("ignore", ConvergenceWarning)
            self.gp.fit(self._x(X), y)

    def _x(self, X: np.ndarray) -> np.ndarray:
        return (X - self.origin) / SCALE

    def predict(self, X: np.ndarray, return_std: bool = False):
        return self.gp.predict(self._x(X), return_std=return_std)


def search(measure: Callable[[float, float, float, float], float], intensity_pct: float, *,
           centre_uv: tuple[float, float] = (0.0, 0.0), radius_mm: float = 15.0,
           angle_range_deg: tuple[float, float] = (-45.0, 45.0), budget: int = 60, min_pulses: int = 40,
           patience: int = 8, stable_mm: float = 1.0, stable_deg: float = 5.0, kappa: float = 1.5,
           step_pct: float = 4.0, above_threshold: float = 1.2, max_pct: float = 100.0, min_pct: float = 20.0,
           design_radius_mm: float = 8.0, design_angle_deg: float = 20.0, criterion_uv: float = MEP_CRITERION_UV,
           grid_step_mm: float = 1.5, grid_step_deg: float = 7.5, ring_mm: float = 12.0,
           ring_angles_deg=(-30.0, -15.0, 0.0, 15.0, 30.0), exploit_every: int = 6, edge_mm: float = 1.0,
           max_shift_mm: float = 30.0, seed: int = 0) -> HotspotResult:
    # the GP's matrices are at most 60 x 60: BLAS threads only contend (x2.5 slower on two busy cores)
    with threadpool_limits(limits=1):
        return _search(measure, intensity_pct, centre_uv, radius_mm, angle_range_deg, budget, min_pulses, patience,
                       stable_mm, stable_deg, kappa, step_pct, above_threshold, max_pct, min_pct, design_radius_mm,
                       design_angle_deg, criterion_uv, grid_step_mm, grid_step_deg, ring_mm, ring_angles_deg,
                       exploit_every, edge_mm, max_shift_mm, seed)


def _search(measure, intensity_pct, centre_uv, radius_mm, angle_range_deg, budget, min_pulses, patience, stable_mm,
            stable_deg, kappa, step_pct, above_threshold, max_pct, min_pct, design_radius_mm, design_angle_deg,
            criterion_uv, grid_step_mm, grid_step_deg, ring_mm, ring_angles_deg, exploit_every, edge_mm,
            max_shift_mm, seed) -> HotspotResult:
    if not (isinstance(budget, int) and budget >= 10):
        raise ValueError(f"a hotspot search budget of {budget} pulses is too small: give at least 10")
    centre = np.asarray(centre_uv, float)
    sites: list[dict] = []
    pulses = 0

    def fire(u, v, a, pct, stage) -> float:
        nonlocal pulses
        amp = float(measure(float(u), float(v), float(a), float(pct)))
        pulses += 1
        sites.append({"u_mm": float(u), "v_mm": float(v), "angle_deg": float(a), "amplitudes_uv": [amp],
                      "stage": stage, "intensity_pct": float(pct)})
        return amp

    def left() -> int:
        return budget - pulses

    # 1. the start site's threshold, one pulse a step
    pct = float(np.clip(intensity_pct, min_pct, max_pct))
    first = fire(centre[0], centre[1], 0.0, pct, "intensity") >= criterion_uv
    hit = pct if first else None
    while left() > 0:
        nxt = pct - step_pct if first else pct + step_pct
        if not (min_pct <= nxt <= max_pct):
            break
        pct = nxt
        r = fire(centre[0], centre[1], 0.0, pct, "intensity") >= criterion_uv
        if first and not r:
            break
        if r:
            hit = pct
            if not first:
                break
    # the threshold lies between the last intensity without an MEP and the first with one
    thr = max_pct if hit is None else hit - 0.5 * step_pct
    search_pct = float(min(max_pct, round(above_threshold * thr)))

    # 2. the initial design, at a higher intensity while nothing responds
    hexagon = [(design_radius_mm * math.cos(k * math.pi / 3), design_radius_mm * math.sin(k * math.pi / 3),
                design_angle_deg * (1 if k % 2 else -1)) for k in range(6)]
    design = [(0.0, 0.0, 0.0)] + hexagon
    while left() > 0:
        start = len(sites)
        for du, dv, a in design:
            if left() <= 0:
                break
            fire(centre[0] + du, centre[1] + dv, a, search_pct, "design")
        if max(s["amplitudes_uv"][0] for s in sites[start:]) >= criterion_uv or search_pct >= max_pct:
            break
        for s in sites[start:]:
            s["stage"] = "intensity"  # below threshold everywhere: no shape in them
        search_pct = min(max_pct, search_pct + step_pct)

    # 3. Bayesian optimisation at the search intensity
    angles = np.arange(angle_range_deg[0], angle_range_deg[1] + 1e-9, grid_step_deg)
    disc = centre.copy()  # the candidates' disc: around the start, following the maximum outwards
    cand = _candidates(disc, radius_mm, grid_step_mm, angles)
    floor = math.log(criterion_uv / 2.0)
    phi = np.linspace(0, 2 * np.pi, 24, endpoint=False)
    history: list[np.ndarray] = []
    gp = None

    def data():
        used = [s for s in sites if s["stage"] in ("design", "bayes") and s["intensity_pct"] == search_pct]
        X = np.array([[s["u_mm"], s["v_mm"], s["angle_deg"]] for s in used]).reshape(-1, 3)
        y = np.array([max(math.log(max(s["amplitudes_uv"][0], 1e-9)), floor) for s in used])
        return X, y

    stopped_by = "budget"
    while True:
        X, y = data()
        if len(X) < 3 or np.all(y <= floor):
            stopped_by = "no responses"
            break
        gp = _Model(X, y, np.array([centre[0], centre[1], 0.0]), seed, previous=gp)
        mean, sd = gp.predict(cand, return_std=True)
        best = cand[int(np.argmax(mean))]
        if (np.linalg.norm(best[:2] - disc) > radius_mm - edge_mm
                and np.linalg.norm(best[:2] - centre) + edge_mm <= max_shift_mm):
            # the maximum is at the disc's edge: the peak lies beyond it (a start far from the
            # hotspot); the disc follows, as an operator follows the larger MEPs
            disc = best[:2].copy()
            cand = _candidates(disc, radius_mm, grid_step_mm, angles)
            mean, sd = gp.predict(cand, return_std=True)
            best = cand[int(np.argmax(mean))]
        history.append(best)
        if len(X) >= min_pulses and len(history) > patience:
            recent = np.array(history[-patience - 1:])
            if (np.max(np.linalg.norm(recent[:, :2] - recent[-1, :2], axis=1)) < stable_mm
                    and np.max(np.abs(recent[:, 2] - recent[-1, 2])) < stable_deg):
                stopped_by = "stable"
                break
        if left() <= 0:
            break
        nxt = None
        if len(X) % exploit_every:
            # the least certain point on a ring around the current maximum: the peak's flanks
            ring = history[-1][:2] + ring_mm * np.c_[np.cos(phi), np.sin(phi)]
            ring = ring[np.linalg.norm(ring - disc, axis=1) <= radius_mm + ring_mm / 2]
            if len(ring):
                rc = np.c_[np.repeat(ring, len(ring_angles_deg), axis=0), np.tile(ring_angles_deg, len(ring))]
                nxt = rc[int(np.argmax(gp.predict(rc, return_std=True)[1]))]
        if nxt is None:
            nxt = cand[int(np.argmax(mean + kappa * sd))]
        fire(*nxt, search_pct, "bayes")

    # the result: the posterior mean's maximum, on a finer grid around the best candidate
    if gp is None or stopped_by == "no responses":
        best = np.array([centre[0], centre[1], 0.0])
    else:
        best = history[-1]
        fine = _candidates(best[:2], grid_step_mm, 0.25, np.arange(-grid_step_deg, grid_step_deg + 1e-9, 1.0) + best[2])
        fine = fine[(np.linalg.norm(fine[:, :2] - disc, axis=1) <= radius_mm)
                    & (fine[:, 2] >= angle_range_deg[0]) & (fine[:, 2] <= angle_range_deg[1])]
        if len(fine):
            best = fine[int(np.argmax(gp.predict(fine)))]
    return HotspotResult(float(best[0]), float(best[1]), float(best[2]), pulses, float(search_pct), sites,
                         method="bayes", stopped_by=stopped_by)
