"""TMS coils as magnetic dipoles, computed from their winding geometry.

A flat spiral winding of `turns` turns between inner and outer radii is modelled as
`turns` concentric circular loops at evenly spaced radii. A loop of radius a carrying
current I has the magnetic moment of a uniform dipole sheet I over its disc (Ampere's
equivalence), so the whole winding is a dipole density n(rho) I over the disc of the outer
radius, n(rho) = the number of loops enclosing rho. stimnav samples that density on a
polar grid (rings across the winding and across its core, cells of about equal arc length);
each cell becomes one dipole at its area centroid carrying the cell's integral of n(rho), in
A m^2 per ampere (the dipole-grid idea of Thielscher & Kammer 2004, Sec. 2.1). The defaults
keep the primary field within 0.6 % of the peak of the real wire loops' field 15 mm from the
winding plane (tests/planning/dose/test_efield.py checks the sphere field against wire loops).

Published dimensions used (the parameters stay editable):

- `fig8-70`: Magstim 70 mm double coil: two wings of 9 turns, winding inner / outer
  diameters 56 / 87 mm (Thielscher & Kammer 2004, Clin Neurophysiol 115:1697, Sec. 2.1),
  wing centres one outer diameter apart; the windings' mid-plane `winding_depth_mm` above
  the casing's contact face (casing thickness is not published: 5 mm assumed).
- `round-90`: a 90 mm round coil: "90 mm" is its mean winding diameter (the product name);
  the winding spans 60-120 mm with 14 turns — these two are stimnav's assumption, not a
  published table: treat the round coil's absolute efficiency as approximate.

Tool frame (`planning.placement.coil`): origin at the centre of the contact face, z into the head,
x along the handle. The wings of the figure-of-eight sit side by side along y; the current
under the centre runs along x, so the induced field at the centre points along -x (away
from the handle) for a positive dI/dt — the handle-back orientation drives a
posterior-to-anterior current, as the usual M1 convention expects.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np


@dataclass(frozen=True)
class Winding:
    """One flat spiral winding in the tool's x-y plane; `sense` +1: moment along -z
    (out of the head), -1: into the head."""

    centre_mm: tuple[float, float]
    inner_radius_mm: float
    outer_radius_mm: float
    turns: int
    sense: int = 1


@dataclass(frozen=True)
class CoilModel:
    name: str
    description: str
    windings: tuple[Winding, ...]
    winding_depth_mm: float = 5.0  # windings' mid-plane above the contact face (tool -z)
    handle_length_mm: float = 110.0
    rings: int = 3  # cells across the winding
    sectors: int = 24  # cells around its outer edge (fewer on inner rings, same arc length)
    core_step_mm: float = 7.0  # ring width inside the inner radius

    def dipoles(self, rings: int | None = None, sectors: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(positions_mm (K, 3), moments_A_m2_per_A (K, 3)) in the tool frame."""
        return _dipoles(self, rings or self.rings, sectors or self.sectors)

    def outline_mm(self, n: int = 96) -> list[np.ndarray]:
        """Closed polylines (n, 3) of each winding's outer and inner edge, tool frame."""
        t = np.linspace(0.0, 2.0 * np.pi, n)
        out = []
        for w in self.windings:
            for r in (w.outer_radius_mm, w.inner_radius_mm):
                out.append(np.c_[w.centre_mm[0] + r * np.cos(t), w.centre_mm[1] + r * np.sin(t),
                                 np.full(n, -self.winding_depth_mm)])
        return out

    @property
    def extent_mm(self) -> float:
        """Radius of the circle (about the tool axis) that holds every winding."""
        return max(np.hypot(*w.centre_mm) + w.outer_radius_mm for w in self.windings)


def _winding_dipoles(w: Winding, rings: int, sectors: int, core_step_mm: float) -> tuple[np.ndarray, np.ndarray]:
    """Polar cells over the winding's disc: `rings` across the winding, the core inside the
    inner radius (uniform density: `turns`) in rings about `core_step_mm` wide; each ring
    holds cells about as long as they are wide at the outer edge's `sectors` count."""
    loops = w.inner_radius_mm + (np.arange(w.turns) + 0.5) * (w.outer_radius_mm - w.inner_radius_mm) / w.turns
    k_core = max(1, int(np.ceil(w.inner_radius_mm / core_step_mm)))
    edges = np.r_[np.linspace(0.0, w.inner_radius_mm, k_core + 1)[:-1], np.linspace(w.inner_radius_mm, w.outer_radius_mm, rings + 1)]
    pos, mom = [], []
    for r0, r1 in zip(edges[:-1], edges[1:]):
        # integral of n(rho) rho d(rho) over [r0, r1]: each loop of radius a covers rho < a
        lo = np.clip(loops, r0, r1)
        n_int = float(np.sum(0.5 * (lo**2 - r0**2)))
        if n_int <= 0:
            continue
        # area centroid radius of the annulus, then of its sectors
        rm = (2.0 / 3.0) * (r1**3 - r0**3) / (r1**2 - r0**2)
        ring_sectors = max(6, int(round(sectors * rm / w.outer_radius_mm)))
        half = np.pi / ring_sectors
        rc = rm * np.sin(half) / half
        phi = (np.arange(ring_sectors) + 0.5) * 2.0 * np.pi / ring_sectors
        moment_mm2 = n_int * (2.0 * np.pi / ring_sectors)  # sum over loops of covered area, mm^2
        pos.append(np.c_[w.centre_mm[0] + rc * np.cos(phi), w.centre_mm[1] + rc * np.sin(phi), np.zeros(ring_sectors)])
        mom.append(np.full(ring_sectors, moment_mm2))
    p = np.vstack(pos)
    m = np.concatenate(mom) * 1e-6  # mm^2 -> m^2 (per ampere)
    return p, np.c_[np.zeros_like(m), np.zeros_like(m), -w.sense * m]


@lru_cache(maxsize=32)
def _dipoles_cached(model: CoilModel, rings: int, sectors: int) -> tuple[bytes, bytes, int]:
    ps, ms = zip(*(_winding_dipoles(w, rings, sectors, model.core_step_mm) for w in model.windings))
    p = np.vstack(ps)
    p[:, 2] = -model.winding_depth_mm
    m = np.vstack(ms)
    return p.tobytes(), m.tobytes(), len(p)


def _dipoles(model: CoilModel, rings: int, sectors: int) -> tuple[np.ndarray, np.ndarray]:
    pb, mb, k = _dipoles_cached(model, rings, sectors)
    return np.frombuffer(pb).reshape(k, 3).copy(), np.frombuffer(mb).reshape(k, 3).copy()


def figure_of_eight_70() -> CoilModel:
    r_in, r_out = 28.0, 43.5  # Thielscher & Kammer 2004: diameters 56 / 87 mm, 9 turns per wing
    # opposite senses: the two wings' currents run the same way under the centre (test_efield
    # checks the field there points along -x, away from the handle)
    return CoilModel(
        name="fig8-70",
        description="Magstim 70 mm double coil: 2 x 9 turns, winding diameters 56/87 mm (Thielscher & Kammer 2004)",
        windings=(
            Winding((0.0, -r_out), r_in, r_out, 9, sense=+1),
            Winding((0.0, r_out), r_in, r_out, 9, sense=-1),
        ),
    )


def round_90() -> CoilModel:
    return CoilModel(
        name="round-90",
        description="90 mm round coil: 14 turns, winding diameters 60/120 mm (mean 90 mm; turns and width assumed)",
        windings=(Winding((0.0, 0.0), 30.0, 60.0, 14, sense=+1),),
        rings=4,
        sectors=48,
        core_step_mm=6.0,
    )


COILS = {"fig8-70": figure_of_eight_70, "round-90": round_90}


def get_coil(name: str) -> CoilModel:
    if name not in COILS:
        raise ValueError(f"unknown coil {name!r}: use one of {', '.join(COILS)}")
    return COILS[name]()


__all__ = ["COILS", "CoilModel", "Winding", "figure_of_eight_70", "get_coil", "round_90"]
