"""The march through flat layers against closed forms (issue 27, point 5): a plane wave through a
lossy bone plate loses exactly the single-pass plane-wave transmission (what the method models),
at normal and at oblique incidence (the angle-dependent coefficient, the loss along the refracted
ray), and the ITRUSST flat-bone geometry (BM2) shifts the focus towards the bowl and costs what
its rays' oblique transmission, averaged over the bowl, predicts."""

from __future__ import annotations

import numpy as np
import pytest

from stimnav.planning.dose.tus.angular_spectrum import march
from stimnav.planning.dose.tus.beam_grid import BeamGrid
from stimnav.planning.dose.tus.field import simulate
from stimnav.planning.dose.tus.layer_check import (bowl_average, transmission_oblique, transmission_single_pass,
                                                     transmission_with_reflections)
from stimnav.planning.dose.tus.media import BRAIN, CORTICAL, SKIN, WATER, FlatLayers
from stimnav.planning.dose.tus.transducers import get_transducer


@pytest.mark.parametrize("layer,thickness", [(CORTICAL, 6.5), pytest.param(CORTICAL, 3.0, marks=pytest.mark.slow),
                                             pytest.param(SKIN, 4.0, marks=pytest.mark.slow)])
def test_plane_wave_through_a_layer_loses_the_single_pass_transmission(layer, thickness):
    # a wide Gaussian beam (waist 24 mm, Rayleigh range 600 mm in water: locally a plane wave)
    # through the layer, over the same beam through water: the ratio on the axis is the layer's
    # transmission (a narrower beam diffracts differently in the faster bone: 12 mm costs 0.9 %)
    n, dx = 257, 0.5
    x = (np.arange(n) - n // 2) * dx
    beam = np.exp(-(x[None, :] ** 2 + x[:, None] ** 2) / 24.0**2).astype(np.complex64)
    w = dx * np.arange(60)
    med = FlatLayers(w, n, [(10.0, layer), (10.0 + thickness, WATER)], 500.0)
    through = march(beam, dx, dx, len(w), 500e3, med, band_mm=8.0)[-1, n // 2, n // 2]
    free = march(beam, dx, dx, len(w), 500e3, None, band_mm=8.0)[-1, n // 2, n // 2]
    want = abs(transmission_single_pass(WATER, layer, thickness, 500.0))
    assert through / free == pytest.approx(want, rel=5e-3)


def test_reverberation_factor_in_closed_form():
    # the two closed forms differ by 1 / (1 - r^2 exp(2 i k d)): check one against the other
    t1 = transmission_single_pass(WATER, CORTICAL, 6.5, 500.0)
    t2 = transmission_with_reflections(WATER, CORTICAL, 6.5, 500.0)
    z1, z2 = 1.5e6, 2800 * 1850.0
    r = (z2 - z1) / (z2 + z1)
    k2 = 2 * np.pi * 500e3 / 2.8e6 + 1j * CORTICAL.alpha_np_mm(500.0)
    assert abs(t2) == pytest.approx(abs(t1 / (1 - r**2 * np.exp(2j * k2 * 6.5))), rel=1e-9)
    # lossless, half-wave thick: a resonant layer is transparent
    lossless = type(CORTICAL)("b", 2800.0, 1850.0, 0.0)
    assert abs(transmission_with_reflections(WATER, lossless, 2.8, 500.0)) == pytest.approx(1.0, abs=1e-9)


@pytest.mark.slow
def test_flat_bone_benchmark_geometry_moves_the_focus_towards_the_bowl():
    b = get_transducer("itrusst-bowl")
    g = BeamGrid.for_bowl(b, 0.75)
    water = simulate(b, np.eye(4), g).figures()
    bone = simulate(b, np.eye(4), g, FlatLayers(g.w_mm, g.n, [(30.0, CORTICAL), (36.5, WATER)], 500.0)).figures()
    shift = bone["focus_mm"][2] - water["focus_mm"][2]
    # a faster plate shortens the focal distance: paraxially by d (1 - c_bone / c_water) = -5.6 mm
    # (the converging rays at up to 30 deg move it further)
    assert -9.0 < shift < -5.0
    ratio = bone["p_over_p0"] / water["p_over_p0"]
    # each ray crosses the plate at its own angle (0-30 deg; up to 69 deg in the bone): the
    # single-pass plane-wave transmission averaged over the bowl, 0.386, not the normal-incidence
    # 0.516 (j-Wave on the same problem: 0.375 at 0.5 mm, benchmarks/bench_tus_bm2_jwave.py)
    oblique = bowl_average(WATER, CORTICAL, 6.5, 500.0, np.arcsin(b.aperture_mm / 2 / b.roc_mm))
    assert oblique == pytest.approx(0.386, abs=1e-3)
    assert 0.9 * oblique < ratio < 1.05 * oblique
    assert ratio < 0.85 * abs(transmission_single_pass(WATER, CORTICAL, 6.5, 500.0))


def _tilted_beam(n: int, dx: float, theta_deg: float) -> np.ndarray:
    # a wide Gaussian beam (waist 20 mm) tilted by theta in x-z: locally a plane wave at theta
    x = (np.arange(n) - n // 2) * dx
    kt = 2 * np.pi * 500e3 / 1.5e6 * np.sin(np.radians(theta_deg))
    return (np.exp(-(x[None, :] ** 2 + x[:, None] ** 2) / 20.0**2) * np.exp(1j * kt * x[None, :])).astype(np.complex64)


@pytest.mark.parametrize("oblique", ["regions", "local"])
@pytest.mark.parametrize("theta", [0.0, 10.0, 20.0])
def test_tilted_plane_wave_into_bone_takes_the_oblique_transmission(theta, oblique):
    # water -> lossless bone (a half-space from 4 mm): just past the interface the pressure over
    # the incident one is the closed form T(theta) = 2 Z2 cos t1 / (Z2 cos t1 + Z1 cos t2), Snell's
    # t2 (1.551 at 0 deg, 1.617 at 20 deg); the normal-incidence coefficient stays 1.551 at any angle
    from stimnav.planning.dose.tus.angular_spectrum import transmission_cos

    n, dx = 256, 0.5
    bone = type(CORTICAL)("b", 2800.0, 1850.0, 0.0)
    beam = _tilted_beam(n, dx, theta)
    w = dx * np.arange(10)
    med = FlatLayers(w, n, [(4.0, bone)], 500.0)
    k = int(np.argmax(w >= 4.0))
    through = march(beam, dx, dx, len(w), 500e3, med, band_mm=8.0, oblique=oblique)[k].max()
    free = march(beam, dx, dx, len(w), 500e3, None, band_mm=8.0)[k].max()
    want = float(transmission_cos(1500.0, 1000.0, 2800.0, 1850.0, np.cos(np.radians(theta))))
    assert through / free == pytest.approx(want, rel=3e-3)
    normal = march(beam, dx, dx, len(w), 500e3, med, band_mm=8.0, oblique="normal")[k].max()
    assert normal / free == pytest.approx(2 * 2800 * 1850 / (1.5e6 + 2800 * 1850), rel=3e-3)


def test_tilted_plane_wave_through_a_plate_loses_the_oblique_single_pass():
    # 15 deg in water (28.9 deg in bone) through 3 mm of lossy cortical bone: T12(t1) T21(t2)
    # exp(-alpha d / cos t2) (the loss along the refracted ray): 0.563, against 0.607 at 0 deg
    from stimnav.planning.dose.tus.angular_spectrum import transmission_cos

    n, dx, d = 256, 0.5, 3.0
    beam = _tilted_beam(n, dx, 15.0)
    w = dx * np.arange(24)
    med = FlatLayers(w, n, [(4.0, CORTICAL), (4.0 + d, WATER)], 500.0)
    through = march(beam, dx, dx, len(w), 500e3, med, band_mm=8.0)[-1].max()
    free = march(beam, dx, dx, len(w), 500e3, None, band_mm=8.0)[-1].max()
    c1, s1 = np.cos(np.radians(15.0)), np.sin(np.radians(15.0))
    c2 = np.sqrt(1 - (2800 / 1500 * s1) ** 2)
    want = (transmission_cos(1500.0, 1000.0, 2800.0, 1850.0, c1) * transmission_cos(2800.0, 1850.0, 1500.0, 1000.0, c2)
            * np.exp(-CORTICAL.alpha_np_mm(500.0) * d / c2))
    assert through / free == pytest.approx(float(want), rel=5e-3)
    assert float(want) == pytest.approx(abs(transmission_oblique(WATER, CORTICAL, d, 500.0, np.radians(15.0))), rel=1e-6)
    assert float(want) < 0.95 * abs(transmission_single_pass(WATER, CORTICAL, d, 500.0))


def test_continuous_maps_are_binned_and_keep_the_oblique_transmission():
    # a CT's maps: the bone's c and rho vary voxel by voxel (here +-1 m/s, +-1 kg/m^3), so an
    # interface plane holds thousands of medium pairs; binned into at most MAX_REGIONS, each
    # pixel scaled by its own normal-incidence coefficient, the tilted wave still takes T(theta)
    from stimnav.planning.dose.tus import angular_spectrum
    from stimnav.planning.dose.tus.angular_spectrum import transmission_cos
    from stimnav.planning.dose.tus.media import MapMedium

    n, dx = 256, 0.5
    beam = _tilted_beam(n, dx, 20.0)
    w = dx * np.arange(10)
    bone = np.broadcast_to((w >= 4.0)[:, None, None], (len(w), n, n))
    rng = np.random.default_rng(1)
    c = np.where(bone, 2800.0 + rng.uniform(-1, 1, bone.shape), 1500.0).astype(np.float32)
    rho = np.where(bone, 1850.0 + rng.uniform(-1, 1, bone.shape), 1000.0).astype(np.float32)
    med = MapMedium(c, rho, np.zeros_like(c), bone.astype(np.uint8))
    rows = np.stack([c[7][bone[8]], rho[7][bone[8]], c[8][bone[8]], rho[8][bone[8]]], 1).astype(np.float64)
    assert len(np.unique(rows, axis=0)) > angular_spectrum.MAX_REGIONS
    k = int(np.argmax(w >= 4.0))
    through = march(beam, dx, dx, len(w), 500e3, med, band_mm=8.0)[k].max()
    free = march(beam, dx, dx, len(w), 500e3, None, band_mm=8.0)[k].max()
    want = float(transmission_cos(1500.0, 1000.0, 2800.0, 1850.0, np.cos(np.radians(20.0))))
    assert through / free == pytest.approx(want, rel=3e-3)
