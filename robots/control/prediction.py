"""Where the head will be: a constant-velocity Kalman filter on the head marker's pose,
predicted over the known latency, with its uncertainty and a trust test.

Model (per axis, position and rotation alike): state (x, v), a white-noise acceleration of
spectral density q (Bar-Shalom's "continuous white noise acceleration" model, whose process
noise over dt is q [[dt^3/3, dt^2/2], [dt^2/2, dt]]), measurements x + N(0, r^2). The three
position axes share r and q, so they share one 2x2 covariance: the filter works on a
handful of floats per frame (a hand-written filter rather than filterpy: no extra
dependency, and a generic matrix filter would cost ten times as much at 335 frames/s). The
rotation is filtered multiplicatively: the estimate is a rotation matrix, the innovation
the rotation vector from the predicted to the measured rotation, the velocity an angular
velocity in the tracker frame.

Trust: an estimated speed above `max_speed_mm_s`, or a frame whose innovation is far outside what the model expects (normalised
innovation squared above `gate_sigmas`^2, and above a floor in mm / deg so a tracker whose
noise is smaller than configured cannot trip it) is a motion the model cannot predict, a
jump or a sneeze. The filter then restarts from that frame and stays untrusted until
`settle_s` of frames agree with it again. The supervisor stops on an untrusted frame; the
pulse gate refuses pulses while untrusted and tightens with the prediction's sigma.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from stimnav.robots.rigid import log_so3_floats


@dataclass(frozen=True)
class PredictorConfig:
    position_sigma_mm: float = 0.25 / math.sqrt(3.0)  # per axis: the tracker's 0.25 mm RMS
    rotation_sigma_rad: float = 0.005 / math.sqrt(3.0)  # per axis: 0.25 mm over a 50 mm marker
    # white acceleration, sqrt(q) = 100 mm/s^2 per sqrt(Hz): tuned on min-jerk moves of
    # 10 mm at 86 mm/s (peak ~1200 mm/s^2), 5 ms ahead at 335 Hz: max error 0.47 mm against
    # 0.74 for the raw frame, RMS 0.18 against 0.26 (300: 0.61 / 0.27; 30: 0.63 / 0.15)
    accel_density_mm2_s3: float = 100.0**2
    angular_density_rad2_s3: float = 1.0**2
    # faster than people move their heads in a session (Richter et al.: peaks 32-86 mm/s),
    # slower than a jump or a sneeze (a 15 mm jump in 50 ms peaks at 560 mm/s)
    max_speed_mm_s: float = 150.0
    gate_sigmas: float = 8.0  # chi2(3) beyond 64: ~1e-13 a frame for Gaussian noise
    gate_floor_mm: float = 1.0
    gate_floor_deg: float = 1.0
    settle_s: float = 0.1  # after a restart, this long of agreeing frames before it is trusted

    def __post_init__(self) -> None:
        for k, v in self.__dict__.items():
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"predictor {k} = {v!r} must be a positive number")


@dataclass(frozen=True)
class Innovation:
    """How far one frame was from the prediction for its sample time."""

    t: float
    position_mm: float
    rotation_deg: float
    nis: float  # normalised innovation squared (position), chi2 with 3 dof for the model
    trusted: bool  # the prediction is trusted after this frame (False: a jump, or still settling)
    alarm: str = ""  # why this frame made it untrusted: "" (it did not), "jump" or "speed"


class HeadPredictor:
    """Feed it head frames in sample-time order (`update`); ask where the head is at any
    later time (`predict`). Times in s on the tracker's clock, poses tracker_from_head."""

    def __init__(self, config: PredictorConfig | None = None) -> None:
        self.config = PredictorConfig() if config is None else config
        c = self.config
        # (the gates and noises as the compiled update takes them)
        self._k = (c.position_sigma_mm**2, c.rotation_sigma_rad**2, c.accel_density_mm2_s3,
                   c.angular_density_rad2_s3, c.gate_sigmas**2, c.gate_floor_mm, math.radians(c.gate_floor_deg))
        self.reset()

    def reset(self) -> None:
        self.t: float | None = None
        self.p = np.zeros(3)
        self.v = np.zeros(3)
        self.R = np.eye(3)
        self.w = np.zeros(3)
        self._P = np.zeros(3)  # position covariance per axis (x, x-v, v)
        self._Q = np.zeros(3)  # rotation
        self.trusted = False
        self._trusted_from: float | None = None
        self.last: Innovation | None = None
        self.restarts = 0

    def _start(self, t: float, pose: np.ndarray) -> None:
        c = self.config
        self.t = t
        self.p = pose[:3, 3].astype(float).copy()
        self.v = np.zeros(3)
        self.R = np.ascontiguousarray(pose[:3, :3], dtype=float).copy()
        self.w = np.zeros(3)
        # unknown velocity: a prior wide enough for any head speed people reach (~100 mm/s)
        self._P = np.array([c.position_sigma_mm**2, 0.0, 100.0**2])
        self._Q = np.array([c.rotation_sigma_rad**2, 0.0, 1.0**2])
        self._trusted_from = t + c.settle_s

    def update(self, t: float, pose: np.ndarray) -> Innovation | None:
        """One head frame sampled at t; returns its innovation (None for the first frame
        or a frame not newer than the last)."""
        c = self.config
        if self.t is None:
            self._start(t, pose)
            return None
        dt = t - self.t
        if dt <= 0.0:
            return None
        T = pose if type(pose) is np.ndarray and pose.dtype == np.float64 else np.asarray(pose, dtype=float)
        d_mm, d_rad, nis, off = _update_kernel(self.p, self.v, self.R, self.w, self._P, self._Q, dt, T, *self._k)
        if off:
            # a motion the model cannot follow: start again from this frame, untrusted
            self.restarts += 1
            self._start(t, pose)
            self.trusted = False
            self.last = Innovation(t, d_mm, math.degrees(d_rad), nis, False, "jump")
            return self.last
        self.t = t
        alarm = ""
        if self.speed_mm_s > c.max_speed_mm_s:
            alarm = "speed" if self.trusted else ""
            self.trusted = False
            self._trusted_from = t + c.settle_s
        elif not self.trusted and self._trusted_from is not None and t >= self._trusted_from:
            self.trusted = True
        self.last = Innovation(t, d_mm, math.degrees(d_rad), nis, self.trusted, alarm)
        return self.last

    def predict(self, t: float) -> tuple[np.ndarray, float] | None:
        """(tracker_from_head at t, the 3-D 1-sigma of its position in mm), None before the
        first frame. Extrapolates at constant velocity from the last update."""
        if self.t is None:
            return None
        out = np.empty((4, 4))
        P00 = _predict_kernel(self.p, self.v, self.R, self.w, self._P, max(t - self.t, 0.0), self._k[2], out)
        return out, math.sqrt(3.0 * P00)

    @property
    def speed_mm_s(self) -> float:
        """The estimated speed of the head marker."""
        return float(math.sqrt(self.v @ self.v))


# --- the filter on floats, compiled (per frame at up to 335 Hz, twice: the supervisor's and
# the controller's; numpy's small-array calls cost ~18 us a frame, these ~2) ---------------
@njit(cache=True)
def _rotate_into(wx, wy, wz, R, out):
    """out = exp([w]x) @ R (Rodrigues), 3x3."""
    th = math.sqrt(wx * wx + wy * wy + wz * wz)
    if th < 1e-12:
        for i in range(3):
            for j in range(3):
                out[i, j] = R[i, j]
        return
    s, c = math.sin(th) / th, (1.0 - math.cos(th)) / (th * th)
    E = np.empty((3, 3))
    E[0, 0] = 1.0 - c * (wy * wy + wz * wz)
    E[1, 1] = 1.0 - c * (wx * wx + wz * wz)
    E[2, 2] = 1.0 - c * (wx * wx + wy * wy)
    E[0, 1] = -s * wz + c * wx * wy
    E[1, 0] = s * wz + c * wx * wy
    E[0, 2] = s * wy + c * wx * wz
    E[2, 0] = -s * wy + c * wx * wz
    E[1, 2] = -s * wx + c * wy * wz
    E[2, 1] = s * wx + c * wy * wz
    for i in range(3):
        for j in range(3):
            out[i, j] = E[i, 0] * R[0, j] + E[i, 1] * R[1, j] + E[i, 2] * R[2, j]


@njit(cache=True)
def _cv(P, dt, q):
    """The covariance (x, x-v, v) of one axis, a 3-array, after dt under the
    white-acceleration model."""
    return (P[0] + 2.0 * dt * P[1] + dt * dt * P[2] + q * dt ** 3 / 3.0,
            P[1] + dt * P[2] + q * dt * dt / 2.0,
            P[2] + q * dt)


@njit(cache=True)
def _update_kernel(p, v, R, w, P, Q, dt, T, r2, rr2, q, qr, gate2, floor_mm, floor_rad):
    """One frame T (4x4) dt after the last: the innovation (mm, rad, NIS) and whether it is
    off the gate; if not, the state (p, v, R, w, P, Q) updated in place."""
    P00, P01, P11 = _cv(P, dt, q)
    Q00, Q01, Q11 = _cv(Q, dt, qr)
    Rp = np.empty((3, 3))
    _rotate_into(dt * w[0], dt * w[1], dt * w[2], R, Rp)
    nu = np.empty(3)
    for a in range(3):
        nu[a] = T[a, 3] - (p[a] + dt * v[a])
    M = np.empty((3, 3))  # T's rotation @ Rp^T
    for i in range(3):
        for j in range(3):
            M[i, j] = T[i, 0] * Rp[j, 0] + T[i, 1] * Rp[j, 1] + T[i, 2] * Rp[j, 2]
    mx, my, mz = log_so3_floats(M)
    S, Sr = P00 + r2, Q00 + rr2
    d2 = nu[0] * nu[0] + nu[1] * nu[1] + nu[2] * nu[2]
    a2 = mx * mx + my * my + mz * mz
    d_mm, d_rad, nis = math.sqrt(d2), math.sqrt(a2), d2 / S
    off = (nis > gate2 and d_mm > floor_mm) or (a2 / Sr > gate2 and d_rad > floor_rad)
    if off:
        return d_mm, d_rad, nis, True
    k0, k1 = P00 / S, P01 / S
    for a in range(3):
        p[a] = p[a] + dt * v[a] + k0 * nu[a]
        v[a] = v[a] + k1 * nu[a]
    P[0], P[1], P[2] = (1.0 - k0) * P00, (1.0 - k0) * P01, P11 - k1 * P01
    g0, g1 = Q00 / Sr, Q01 / Sr
    _rotate_into(g0 * mx, g0 * my, g0 * mz, Rp, R)
    w[0], w[1], w[2] = w[0] + g1 * mx, w[1] + g1 * my, w[2] + g1 * mz
    Q[0], Q[1], Q[2] = (1.0 - g0) * Q00, (1.0 - g0) * Q01, Q11 - g1 * Q01
    return d_mm, d_rad, nis, False


@njit(cache=True)
def _predict_kernel(p, v, R, w, P, h, q, out):
    """The pose h after the last update into out (4x4); returns the position variance per axis."""
    Rh = np.empty((3, 3))
    _rotate_into(h * w[0], h * w[1], h * w[2], R, Rh)
    for i in range(3):
        for j in range(3):
            out[i, j] = Rh[i, j]
        out[i, 3] = p[i] + h * v[i]
        out[3, i] = 0.0
    out[3, 3] = 1.0
    return _cv(P, h, q)[0]
