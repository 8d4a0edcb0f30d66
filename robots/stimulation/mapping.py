"""Motor-map statistics from a grid of pulses at one intensity.

- Centre of gravity: the amplitude-weighted mean of the site positions,
      CoG = sum_i a_i x_i / sum_i a_i
  (Wassermann, McIlwain, Scoppa & Rothwell 1992, Electroenceph Clin Neurophysiol
  85:1-8; Wassermann et al. 1992 mapped on a 1 cm scalp grid), with a_i the mean MEP
  amplitude at site i and x_i the site's cortical point.
- Area: the interpolated map (linear interpolation of the site amplitudes on a 0.5 mm
  grid in the map's tangent plane, zero outside the sites' hull) counted where it exceeds
  10 % of its maximum, as van de Ruit, Perenboom & Grey 2015 (Brain Stimul 8:231-239) do
  for their maps; the count of sites at or above 50 uV times the cell area is reported as
  well (`responsive_area_mm2`).
"""

from __future__ import annotations

import numpy as np
from scipy.interpolate import griddata

from stimnav.robots.stimulation.stimulator import MEP_CRITERION_UV

CELL_MM = 0.5


def centre_of_gravity(points_mm: np.ndarray, amplitudes_uv: np.ndarray) -> np.ndarray:
    a = np.asarray(amplitudes_uv, float)
    if a.sum() <= 0:
        raise ValueError("no responses on the map: the centre of gravity is undefined (raise the intensity)")
    return (a[:, None] * np.asarray(points_mm, float)).sum(axis=0) / a.sum()


def interpolate(sites_uv: np.ndarray, amplitudes_uv: np.ndarray, query_uv: np.ndarray) -> np.ndarray:
    """Linear interpolation of site amplitudes at query points (tangent-plane mm); 0 outside."""
    return griddata(np.asarray(sites_uv, float), np.asarray(amplitudes_uv, float), np.asarray(query_uv, float),
                    method="linear", fill_value=0.0)


def map_area(sites_uv: np.ndarray, amplitudes_uv: np.ndarray, spacing_mm: float, fraction: float = 0.1) -> dict:
    s = np.asarray(sites_uv, float)
    a = np.asarray(amplitudes_uv, float)
    lo, hi = s.min(axis=0), s.max(axis=0)
    gu, gv = np.meshgrid(np.arange(lo[0], hi[0] + 1e-9, CELL_MM), np.arange(lo[1], hi[1] + 1e-9, CELL_MM))
    m = interpolate(s, a, np.c_[gu.ravel(), gv.ravel()])
    area = float((m > fraction * m.max()).sum() * CELL_MM ** 2) if m.max() > 0 else 0.0
    return {"area_mm2": area, "responsive_area_mm2": float((a >= MEP_CRITERION_UV).sum() * spacing_mm ** 2),
            "fraction_of_max": fraction}
