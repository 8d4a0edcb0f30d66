"""A simulated muscle: MEP amplitude (peak-to-peak, uV) from the effective E-field at its
cortical hotspot.

- Hotspot: a cortical point with a preferred current direction u (unit, image axes; for
  the hand area about 45 deg to the midline, posterior-to-anterior). The effective field is
  the component of the induced field along u at the hotspot, E_eff = E(h) . u (V/m); the
  caller computes E(h) (planning.dose.sphere: it carries the coil-to-cortex distance effect and
  the orientation effect). Only a positive component excites (monophasic PA pulses).
- Recruitment: a Boltzmann sigmoid of the field, the shape used for MEP input-output
  curves (Devanne, Lavoie & Capaday 1997, Exp Brain Res 114:329-338):
      A(E) = A_max / (1 + exp((E_50 - E) / k))   uV
- Variability, two sources as in Goetz, Luber, Lisanby & Peterchev 2014 (Brain Stimul
  7:541-552): one before the sigmoid (excitability: E' = E (1 + s_in z1), Gaussian) and one
  after it (log-normal: ln A' = ln A(E') + s_out z2), plus the EMG noise floor. The pulse-
  to-pulse spread of MEP size at rest is large (Kiers, Cros, Chiappa & Fang 1993,
  Electroenceph Clin Neurophysiol 89:415-423, report amplitudes varying several-fold
  between consecutive pulses); s_out = 0.45 (ln units, CV ~ 50 %) and s_in = 0.07 (the
  relative spread of the threshold's probability curve that the ML-PEST of Awiszus 2003
  assumes) are chosen within that range, not fitted to one data set.
- MEP criterion: 50 uV peak-to-peak (Rossini et al. 2015).
- Resting motor threshold (the model's truth): the field at which P(A' >= 50 uV) = 0.5,
  computed by Gauss-Hermite quadrature over both noise sources.

Seeded (`MepModel.sample(seed, ...)`); `params()` goes into the session record.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
from scipy.optimize import brentq
from scipy.special import ndtr

from stimnav.robots.stimulation.stimulator import MEP_CRITERION_UV

_GH_X, _GH_W = np.polynomial.hermite_e.hermegauss(48)  # probabilists' nodes: E[f(z)], z ~ N(0, 1)
_GH_W = _GH_W / _GH_W.sum()
_GH_X3, _GH_W3 = np.polynomial.hermite_e.hermegauss(12)
_GH_W3 = _GH_W3 / _GH_W3.sum()


@dataclass(frozen=True)
class MepParams:
    hotspot_mm: tuple[float, float, float]
    direction: tuple[float, float, float]  # preferred current direction (unit, image axes)
    e50_v_m: float  # sigmoid midpoint
    slope_v_m: float  # sigmoid slope k
    amax_uv: float
    sd_in: float = 0.07  # relative excitability variability (before the sigmoid)
    sd_out_ln: float = 0.45  # log-amplitude variability (after the sigmoid)
    floor_uv: float = 8.0  # EMG noise floor, peak-to-peak
    muscle: str = "FDI"


class MepModel:
    def __init__(self, params: MepParams, seed: int = 0) -> None:
        p = params
        if not (p.e50_v_m > 0 and p.slope_v_m > 0 and p.amax_uv > MEP_CRITERION_UV):
            raise ValueError("MEP model needs a positive E50 and slope and a maximum above the 50 uV criterion")
        u = np.asarray(p.direction, float)
        self.params = p
        self.hotspot_mm = np.asarray(p.hotspot_mm, float)
        self.direction = u / np.linalg.norm(u)
        self.rng = np.random.default_rng(seed)
        self.seed = seed

    @staticmethod
    def sample(seed: int, hotspot_mm, direction, threshold_v_m: float | None = None) -> "MepModel":
        """A subject: threshold field ~ U(55, 80) V/m, E50 = 1.3 x threshold-ish (IO curves
        reach half maximum at about 130 % RMT), A_max ~ U(1.5, 4) mV; k set so the noise-free
        curve crosses 50 uV at the drawn threshold."""
        rng = np.random.default_rng([seed, 18])
        thr = float(rng.uniform(55.0, 80.0)) if threshold_v_m is None else float(threshold_v_m)
        amax = float(rng.uniform(1500.0, 4000.0))
        e50 = 1.3 * thr
        k = (e50 - thr) / math.log(amax / MEP_CRITERION_UV - 1.0)
        p = MepParams(tuple(map(float, hotspot_mm)), tuple(map(float, direction)), e50, k, amax)
        return MepModel(p, seed=seed)

    def params_dict(self) -> dict:
        d = asdict(self.params)
        d.update(seed=self.seed, threshold_v_m=self.threshold_v_m(), criterion_uv=MEP_CRITERION_UV,
                 model="Boltzmann recruitment of E.u at the hotspot, two variability sources (Goetz 2014)")
        return d

    def effective_field(self, e_at_hotspot_v_m: np.ndarray) -> float:
        return float(np.asarray(e_at_hotspot_v_m, float) @ self.direction)

    def mean_curve(self, e_eff_v_m):
        p = self.params
        e = np.maximum(np.asarray(e_eff_v_m, float), 0.0)
        return p.amax_uv / (1.0 + np.exp((p.e50_v_m - e) / p.slope_v_m))

    def respond(self, e_eff_v_m: float) -> dict:
        """One pulse's response to an effective field (V/m)."""
        p = self.params
        z1, z2, z3 = self.rng.standard_normal(3)
        a = self.mean_curve(e_eff_v_m * (1.0 + p.sd_in * z1)) * math.exp(p.sd_out_ln * z2)
        a = float(a + p.floor_uv * math.exp(0.3 * z3))
        return {"amplitude_uv": a, "mep": a >= MEP_CRITERION_UV, "effective_field_v_m": float(e_eff_v_m),
                "source": "simulated"}

    def p_mep(self, e_eff_v_m: float) -> float:
        """P(amplitude >= 50 uV) at this effective field (quadrature over the excitability and
        the noise floor, the log-normal output noise in closed form)."""
        p = self.params
        a = self.mean_curve(e_eff_v_m * (1.0 + p.sd_in * _GH_X))[:, None]
        rest = MEP_CRITERION_UV - p.floor_uv * np.exp(0.3 * _GH_X3)[None, :]
        need = (np.log(rest) - np.log(np.maximum(a, 1e-300))) / p.sd_out_ln
        return float(_GH_W @ (1.0 - ndtr(need)) @ _GH_W3)

    def expected_amplitude(self, e_eff_v_m) -> np.ndarray:
        p = self.params
        e = np.atleast_1d(np.asarray(e_eff_v_m, float))
        a = self.mean_curve(e[:, None] * (1.0 + p.sd_in * _GH_X[None, :])) @ _GH_W
        return a * math.exp(0.5 * p.sd_out_ln ** 2) + p.floor_uv * math.exp(0.045)

    def threshold_v_m(self) -> float:
        """The effective field with P(MEP) = 0.5."""
        hi = self.params.e50_v_m
        while self.p_mep(hi) < 0.5:
            hi *= 1.5
        return float(brentq(lambda e: self.p_mep(e) - 0.5, 1e-6, hi, xtol=1e-6))
