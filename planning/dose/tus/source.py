"""The bowl's field on the first plane of the march, by the Rayleigh integral over the bowl
(Rayleigh's first integral applied to the curved radiator as O'Neil 1949 does; Cobbold,
Foundations of Biomedical Ultrasound, 2007, Sec. 5.2):

    p(r) / p0 = -i k / (2 pi) * sum_e exp(i k |r - r_e|) / |r - r_e| dS_e

(time factor exp(-i omega t)), over a bowl cut into rings of equal polar step and, on each ring,
equal azimuthal steps of about `ds_mm` of arc. The bowl is axially symmetric, so the field on a
plane normal to its axis depends only on the distance from the axis: it is evaluated on a fine
radial line (half the azimuths, counted twice) and interpolated onto the plane's grid.
"""

from __future__ import annotations

import functools

import numba
import numpy as np
import scipy.fft
import scipy.interpolate

from stimnav.planning.dose.tus.transducers import Bowl


def bowl_elements(bowl: Bowl, ds_mm: float, half: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Element centres (E, 3: x, y, w with the apex at 0 and w along the axis) and areas (mm^2).
    `half`: only azimuths in (0, pi), areas doubled (for points on the y = 0, x >= 0 half-line)."""
    R = bowl.roc_mm
    # polar bands: the whole cap, or each ring of an annular array on its own (its edges on band
    # edges, the kerfs between rings left out: they do not radiate)
    edges = [(0.0, bowl.radius_mm)] if bowl.rings_mm is None else [(ri / 2, ro / 2) for ri, ro in bowl.rings_mm]
    bands = []
    for a0, a1 in edges:
        t0, t1 = np.arcsin(a0 / R), np.arcsin(min(a1, R) / R)
        n_th = max(8 if bowl.rings_mm is None else 2, int(np.ceil(R * (t1 - t0) / ds_mm)))
        d = (t1 - t0) / n_th
        bands += [(t0 + (j + 0.5) * d, d) for j in range(n_th)]
    pts, areas = [], []
    for th, dth in bands:
        rho = R * np.sin(th)
        n_phi = max(8, int(np.ceil(2 * np.pi * rho / ds_mm)))
        n_phi += n_phi % 2
        dphi = 2 * np.pi / n_phi
        phi = (np.arange(n_phi // 2 if half else n_phi) + 0.5) * dphi
        pts.append(np.c_[rho * np.cos(phi), rho * np.sin(phi), np.full(len(phi), R - R * np.cos(th))])
        areas.append(np.full(len(phi), R * R * np.sin(th) * dth * dphi * (2.0 if half else 1.0)))
    return np.concatenate(pts), np.concatenate(areas)


def rayleigh_radial(bowl: Bowl, w0_mm: float, rho_mm: np.ndarray, c_m_s: float = 1500.0,
                    ds_mm: float | None = None) -> np.ndarray:
    """p / p0 (complex) at distances `rho_mm` from the axis on the plane w = w0_mm (past the rim)."""
    if w0_mm <= bowl.depth_mm:
        raise ValueError(f"the source plane (w = {w0_mm:.2f} mm) must lie past the bowl's rim (w = {bowl.depth_mm:.2f} mm)")
    lam = bowl.wavelength_mm(c_m_s)
    k = 2 * np.pi / lam
    # elements a tenth of a wavelength, and at most a quarter of the rim's distance to the plane
    ds = ds_mm or min(lam / 10.0, 0.25 * (w0_mm - bowl.depth_mm))
    e, dS = bowl_elements(bowl, ds, half=True)
    dS = dS * bowl.ring_weights(np.hypot(e[:, 0], e[:, 1]))  # an annular array: its rings' drive, kerfs silent
    rho = np.ascontiguousarray(rho_mm, float)
    out = np.empty(len(rho), complex)
    # dS is complex: an annular array's rings may be driven with phases
    _rayleigh_sum(rho, np.ascontiguousarray(e[:, 0]), np.ascontiguousarray(e[:, 1] ** 2 + (w0_mm - e[:, 2]) ** 2),
                  np.ascontiguousarray(dS.real), np.ascontiguousarray(dS.imag), k, out)
    return -1j * k / (2 * np.pi) * out


@numba.njit(cache=True)
def _rayleigh_sum(rho, ex, rest2, dS_re, dS_im, k, out):
    """out[i] = sum_e exp(i k r) / r dS_e, r = |(rho_i, 0, w0) - r_e| (rest2 = y_e^2 + (w0 - w_e)^2),
    in float64 one point at a time: 2-3x faster than numpy's complex exponential over blocks."""
    for i in range(rho.shape[0]):
        re = 0.0
        im = 0.0
        for j in range(ex.shape[0]):
            dx = rho[i] - ex[j]
            r = np.sqrt(dx * dx + rest2[j])
            c = np.cos(k * r) / r
            s = np.sin(k * r) / r
            re += c * dS_re[j] - s * dS_im[j]
            im += c * dS_im[j] + s * dS_re[j]
        out[i] = complex(re, im)


def source_plane(bowl: Bowl, w0_mm: float, x_mm: np.ndarray, c_m_s: float = 1500.0, oversample: int = 3) -> np.ndarray:
    """p / p0 on the square grid x_mm x x_mm (read-only, complex64): `_source_plane`, kept. The
    plane depends on the bowl and the grid alone, not on the pose or the medium, and its Rayleigh
    integral was half of a head run's time (computed once for the head and again for water:
    2.9 of 7.8 s for the ITRUSST bowl at M1, measured)."""
    x = np.asarray(x_mm, float)
    return _kept_plane(bowl, float(w0_mm), len(x), float(x[1] - x[0]), float(c_m_s), int(oversample))


@functools.lru_cache(maxsize=8)
def _kept_plane(bowl: Bowl, w0_mm: float, n: int, dx_mm: float, c_m_s: float, oversample: int) -> np.ndarray:
    p = _source_plane(bowl, w0_mm, (np.arange(n) - (n - 1) / 2) * dx_mm, c_m_s, oversample)
    p.flags.writeable = False
    return p


def _source_plane(bowl: Bowl, w0_mm: float, x_mm: np.ndarray, c_m_s: float, oversample: int) -> np.ndarray:
    """p / p0 on the square grid x_mm x x_mm (rows y, columns x) of the plane w = w0_mm,
    band-limited to the propagating waves. Sampled straight onto the grid, the rim's evanescent
    near field (spatial frequencies above the grid's Nyquist) would alias into propagating waves
    and ripple the whole field by ~0.5 %; so it is sampled `oversample` (odd) times finer, its
    spectrum kept for |k_t| <= k on the grid's own frequencies, and brought back."""
    n = len(x_mm)
    q = int(oversample)
    if n % 2 == 0 or q % 2 == 0:
        raise ValueError("source_plane needs an odd number of columns and an odd oversampling")
    dx = float(x_mm[1] - x_mm[0])
    nf = q * n
    xf = (np.arange(nf) - (nf - 1) / 2) * (dx / q)
    r = np.hypot(xf[None, :], xf[:, None])
    line = np.arange(0.0, r.max() + dx, dx / 8.0)
    p = rayleigh_radial(bowl, w0_mm, line, c_m_s)
    # cubic: the phase turns by up to k dr per sample near the rim, too fast for linear interpolation
    fine = scipy.interpolate.CubicSpline(line, p)(r)
    F = scipy.fft.fft2(scipy.fft.ifftshift(fine))  # centre sample at index 0: both grids share it
    m = np.rint(scipy.fft.fftfreq(n) * n).astype(int) % nf  # the coarse grid's frequencies in F
    Fc = F[np.ix_(m, m)] / q**2
    k = 2 * np.pi / bowl.wavelength_mm(c_m_s)
    kx = 2 * np.pi * scipy.fft.fftfreq(n, dx)
    Fc[kx[:, None] ** 2 + kx[None, :] ** 2 > k**2] = 0.0
    return scipy.fft.fftshift(scipy.fft.ifft2(Fc)).astype(np.complex64)


__all__ = ["bowl_elements", "rayleigh_radial", "source_plane"]
