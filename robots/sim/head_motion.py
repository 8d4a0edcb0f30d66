"""How the subject's head moves during a session: `tracker_from_head(t)`.

A `HeadMotion` starts from the head's pose at t = 0 and applies the sum of its components,
each a translation and a rotation (about a pivot, by default the head frame's origin)
expressed in the tracker frame:

- `SeatedDrift`: the slow wander of a seated subject, "the position of the subject can
  slowly vary of a few centimeters during a session" (Zorn 2012, Sec. III):
  a smooth Gaussian-like random process (random-phase sum of slow sinusoids with a
  random-walk spectrum), order 1-2 cm over 30 min, with rotations of about a degree.
- `Shift`: a slow deliberate displacement, e.g. Zorn's 15 mm (Sec. VI-A) at a few mm/s,
  with a minimum-jerk profile.
- `Jump`: a sudden motion, e.g. 12 mm within 50 ms (what the supervisor must stop on).
- `Oscillation`: a periodic displacement, e.g. the vertical seat motion of Zorn's
  compensation experiment (Fig. 18).
- `Movements`: quick deliberate head movements, as people make them in a session: seeded
  minimum-jerk moves to random places near the rest position, at a given peak speed.
- `Recorded`: a motion recorded as (time, pose) and replayed (`head_motion_file.py` reads
  the CSV).

`scenario_motion` builds the literature's scenarios on top of these (still, free, fast,
sneeze); Richter et al. measured head motion in 30-minute robotic TMS sessions: 18 mm
(still) to 63 mm (free) of displacement, with peak speeds of 32-86 mm/s.

Every model is deterministic given its seed and can be evaluated at any t.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from typing import Iterable

import numpy as np

from stimnav.registration.frames import exp_so3, exp_so3_many, is_rigid
from stimnav.robots.rigid import log_so3_floats


def _unit(v: Iterable[float], what: str) -> np.ndarray:
    v = np.asarray(v, float)
    n = float(np.linalg.norm(v)) if v.shape == (3,) else 0.0
    if not math.isfinite(n) or n < 1e-12:
        raise ValueError(f"{what} must be a non-zero 3-vector")
    return v / n


def minimum_jerk(s: float) -> float:
    """Minimum-jerk profile 0 -> 1 for s in [0, 1] (clamped outside); peak rate 1.875."""
    s = min(max(s, 0.0), 1.0)
    return s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)


class Component(ABC):
    @abstractmethod
    def at(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(translation in mm, rotation vector in rad), both in the tracker frame."""

    def at_many(self, ts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """`at` at each of the times `ts` (m,): two (m, 3) arrays. Override to vectorise."""
        return _at_many(self, ts)


def _at_many(c, ts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Any component's `at_many` (its own if it has one, else `at` time by time)."""
    f = getattr(c, "at_many", None)
    if f is not None and not (isinstance(c, Component) and type(c).at_many is Component.at_many):
        return f(ts)
    ts = np.asarray(ts, float)
    d = np.empty((len(ts), 3))
    r = np.empty((len(ts), 3))
    for i, t in enumerate(ts.tolist()):
        d[i], r[i] = c.at(t)
    return d, r


class Delayed:
    """A head-motion component shifted in time (its t = 0 at `offset`)."""

    def __init__(self, inner, offset: float) -> None:
        self.inner = inner
        self.offset = offset

    def at(self, t):
        return self.inner.at(t - self.offset)

    def at_many(self, ts):
        return _at_many(self.inner, np.asarray(ts, float) - self.offset)


def _frozen_zeros() -> np.ndarray:
    z = np.zeros(3)
    z.flags.writeable = False  # shared by every call: a caller must not add into it
    return z


_ZERO = _frozen_zeros()


class Still(Component):
    def at(self, t):
        return _ZERO, _ZERO

    def at_many(self, ts):
        z = np.zeros((len(ts), 3))
        return z, z.copy()


class SeatedDrift(Component):
    """Slow smooth wander. Per axis, x(t) = sum_k a_k (cos(w_k t + phi_k) - cos(phi_k)), with
    periods log-spaced in [shortest, longest] and a_k ~ f_k^-1/2 (a random walk's 1/f^2
    power spectrum sampled on a log grid), scaled so that each axis has standard deviation
    `position_sd_mm` about its mean. The displacement from t = 0 then has an RMS of about
    sqrt(6) * sd in 3-D once t exceeds half the longest period (12 mm for the default 5 mm).
    """

    def __init__(
        self,
        seed: int | np.random.Generator = 0,
        position_sd_mm: float = 5.0,
        rotation_sd_deg: float = 0.7,
        shortest_period_s: float = 60.0,
        longest_period_s: float = 3600.0,
        n_components: int = 16,
    ) -> None:
        if not (position_sd_mm >= 0 and rotation_sd_deg >= 0):
            raise ValueError("drift standard deviations must be >= 0")
        if not (0 < shortest_period_s < longest_period_s and n_components >= 1):
            raise ValueError("drift needs 0 < shortest_period_s < longest_period_s and n_components >= 1")
        rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
        f = np.geomspace(1.0 / longest_period_s, 1.0 / shortest_period_s, n_components)
        a = f**-0.5
        a *= math.sqrt(2.0) / math.sqrt(np.sum(a**2))  # sum a^2 / 2 = 1: unit variance per axis
        self.omega = 2.0 * math.pi * f
        self.weights = a
        # columns: x, y, z translation then x, y, z rotation; one phase per component and axis
        self.phase = rng.uniform(0.0, 2.0 * math.pi, (n_components, 6))
        self.scale = np.array([position_sd_mm] * 3 + [math.radians(rotation_sd_deg)] * 3)
        self._at_zero = self.weights @ np.cos(self.phase)
        # cos(w t + phi) = cos(w t) cos(phi) - sin(w t) sin(phi): one cosine of the 2k angles
        # (w t, w t - pi/2) against a fixed (2k, 6) matrix, instead of k x 6 cosines per call
        k = n_components
        self._omega2 = np.concatenate([self.omega, self.omega])
        self._shift2 = np.concatenate([np.zeros(k), np.full(k, 0.5 * math.pi)])
        self._K = np.concatenate([self.weights[:, None] * np.cos(self.phase),
                                  -self.weights[:, None] * np.sin(self.phase)]) * self.scale
        self._b = self.scale * self._at_zero

    def at(self, t):
        x = self._omega2 * t
        x -= self._shift2
        v = np.cos(x, out=x) @ self._K
        v -= self._b
        return v[:3], v[3:]

    def at_many(self, ts):
        x = np.multiply.outer(np.asarray(ts, float), self._omega2)
        x -= self._shift2
        v = np.cos(x, out=x) @ self._K
        v -= self._b
        return v[:, :3], v[:, 3:]


class _Ramp(Component):
    """A displacement (and rotation) reached from `start_s` over `duration_s` by minimum jerk."""

    def __init__(self, start_s: float, displacement_mm, rotation_deg: float, rotation_axis, duration_s: float):
        if not (duration_s > 0 and math.isfinite(start_s)):
            raise ValueError("a head motion needs a finite start and a positive duration")
        self.start_s = float(start_s)
        self.duration_s = float(duration_s)
        self.displacement = np.asarray(displacement_mm, float)
        if self.displacement.shape != (3,) or not np.all(np.isfinite(self.displacement)):
            raise ValueError("displacement_mm must be a finite 3-vector (tracker frame, mm)")
        self.rotation = math.radians(rotation_deg) * _unit(rotation_axis, "rotation_axis")

    @property
    def end_s(self) -> float:
        return self.start_s + self.duration_s

    def at(self, t):
        s = minimum_jerk((t - self.start_s) / self.duration_s)
        return s * self.displacement, s * self.rotation

    def at_many(self, ts):
        s = np.minimum(np.maximum((np.asarray(ts, float) - self.start_s) / self.duration_s, 0.0), 1.0)
        s = s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)  # minimum_jerk, elementwise
        return np.multiply.outer(s, self.displacement), np.multiply.outer(s, self.rotation)


class Shift(_Ramp):
    """A slow deliberate displacement: `distance_mm` along `direction` at an average
    `speed_mm_s` (minimum jerk: the peak speed is 1.875 x the average)."""

    def __init__(self, start_s: float = 5.0, distance_mm: float = 15.0, direction=(1.0, 0.0, 0.0),
                 speed_mm_s: float = 3.0, rotation_deg: float = 0.0, rotation_axis=(0.0, 0.0, 1.0)):
        if not speed_mm_s > 0:
            raise ValueError("shift speed_mm_s must be > 0")
        super().__init__(start_s, distance_mm * _unit(direction, "direction"), rotation_deg, rotation_axis,
                         max(abs(distance_mm), 1e-9) / speed_mm_s)


class Jump(_Ramp):
    """A sudden motion: `distance_mm` along `direction` (and `rotation_deg`) within `duration_s`."""

    def __init__(self, start_s: float = 5.0, distance_mm: float = 12.0, direction=(1.0, 0.0, 0.0),
                 duration_s: float = 0.05, rotation_deg: float = 0.0, rotation_axis=(0.0, 0.0, 1.0)):
        super().__init__(start_s, distance_mm * _unit(direction, "direction"), rotation_deg, rotation_axis, duration_s)


class Oscillation(Component):
    """Back-and-forth displacement along `direction`: x = A (1 - cos(2 pi (t - start) / T)) / 2,
    from rest, peak displacement `amplitude_mm`, for `cycles` periods (None: forever)."""

    def __init__(self, amplitude_mm: float = 10.0, period_s: float = 20.0, direction=(0.0, 0.0, 1.0),
                 start_s: float = 0.0, cycles: float | None = None):
        if not period_s > 0:
            raise ValueError("oscillation period_s must be > 0")
        self.amplitude_mm = float(amplitude_mm)
        self.period_s = float(period_s)
        self.direction = _unit(direction, "direction")
        self.start_s = float(start_s)
        self.cycles = cycles

    def at(self, t):
        tau = t - self.start_s
        if tau <= 0 or (self.cycles is not None and tau >= self.cycles * self.period_s):
            return np.zeros(3), np.zeros(3)
        x = 0.5 * self.amplitude_mm * (1.0 - math.cos(2.0 * math.pi * tau / self.period_s))
        return x * self.direction, np.zeros(3)

    def at_many(self, ts):
        tau = np.asarray(ts, float) - self.start_s
        on = tau > 0
        if self.cycles is not None:
            on &= tau < self.cycles * self.period_s
        x = np.where(on, 0.5 * self.amplitude_mm * (1.0 - np.cos(2.0 * math.pi * tau / self.period_s)), 0.0)
        return np.multiply.outer(x, self.direction), np.zeros((len(tau), 3))


class HeadMotion:
    """tracker_from_head(t) = motion(t) @ tracker_from_head0, where motion(t) rotates about the
    pivot (`pivot_head_mm`, in the head frame, fixed at its t = 0 place) then translates."""

    def __init__(self, tracker_from_head0: np.ndarray, *components: Component, pivot_head_mm=(0.0, 0.0, 0.0)):
        T0 = np.asarray(tracker_from_head0, float)
        if not is_rigid(T0):
            raise ValueError("tracker_from_head0 must be a rigid 4x4 transform (mm)")
        self.tracker_from_head0 = T0
        self.components = list(components) or [Still()]
        self.pivot_tracker = (T0 @ np.append(np.asarray(pivot_head_mm, float), 1.0))[:3]
        self._p0_from_pivot = T0[:3, 3] - self.pivot_tracker

    def _sum(self, t: float) -> tuple[np.ndarray | None, np.ndarray | None]:
        """(sum of the translations, product of the rotations), None for none (a still head
        or no rotation: the common cases skip the matrix work)."""
        d = R = None
        for c in self.components:
            if type(c) is Still:
                continue
            dc, rc = c.at(t)
            d = dc if d is None else d + dc
            x, y, z = rc.tolist()
            if x or y or z:
                R = exp_so3((x, y, z)) if R is None else exp_so3((x, y, z)) @ R
        return d, R

    def motion(self, t: float) -> np.ndarray:
        """The rigid motion (tracker frame) that takes the head from its t = 0 pose to t."""
        d, R = self._sum(t)
        M = np.eye(4)
        if R is not None:
            M[:3, :3] = R
            M[:3, 3] = self.pivot_tracker - R @ self.pivot_tracker
        if d is not None:
            M[:3, 3] += d
        return M

    def tracker_from_head(self, t: float) -> np.ndarray:
        # motion(t) @ tracker_from_head0 written out: [R R0, R (p0 - c) + c + d]
        d, R = self._sum(t)
        T0 = self.tracker_from_head0
        out = T0.copy()
        if R is not None:
            out[:3, :3] = R @ T0[:3, :3]
            out[:3, 3] = R @ self._p0_from_pivot + self.pivot_tracker
        if d is not None:
            out[:3, 3] += d
        return out

    __call__ = tracker_from_head

    def tracker_from_head_many(self, ts) -> np.ndarray:
        """`tracker_from_head` at each of the times `ts`: (m, 4, 4), in one vectorised pass
        (equal to the one-by-one poses to rounding)."""
        ts = np.asarray(ts, float)
        m = len(ts)
        T0 = self.tracker_from_head0
        out = np.broadcast_to(T0, (m, 4, 4)).copy()
        d = np.zeros((m, 3))
        R = None
        for c in self.components:
            if type(c) is Still:
                continue
            dc, rc = _at_many(c, ts)
            d += dc
            if np.count_nonzero(rc):
                Rc = exp_so3_many(rc, vectorised=True)
                R = Rc if R is None else Rc @ R
        if R is not None:
            out[:, :3, :3] = R @ T0[:3, :3]
            out[:, :3, 3] = R @ self._p0_from_pivot + self.pivot_tracker
        out[:, :3, 3] += d
        return out

    def speed_mm_s(self, t: float, point_head_mm=(0.0, 0.0, 0.0), dt: float = 1e-3) -> float:
        """Speed of a head point (central difference), for checks and plots."""
        p = np.append(np.asarray(point_head_mm, float), 1.0)
        a = self.tracker_from_head(t - dt / 2) @ p
        b = self.tracker_from_head(t + dt / 2) @ p
        return float(np.linalg.norm(b[:3] - a[:3]) / dt)


class Movements(Component):
    """Quick deliberate head moves (seeded): from `start_s` on, minimum-jerk moves from where
    the head is to a random point within `radius_mm` of its rest position (a uniform ball),
    each at a peak speed of `peak_mm_s` times U(0.5, 1) (the first at the full peak, so a
    short run has it), separated by pauses of U(pause_s). Moves are drawn for `horizon_s`;
    after that the head rests where the last one ended. Translations only: every head
    point moves at the same speed (rotations come from the components beside it)."""

    def __init__(self, seed: int | np.random.Generator = 0, peak_mm_s: float = 86.0, radius_mm: float = 10.0,
                 pause_s: tuple[float, float] = (0.3, 1.5), start_s: float = 0.0, horizon_s: float = 3600.0):
        if not (math.isfinite(peak_mm_s) and 0 < peak_mm_s <= 1000):
            raise ValueError(f"head movement peak speed {peak_mm_s!r} mm/s: use (0, 1000] mm/s")
        if not (radius_mm > 0 and 0 <= pause_s[0] <= pause_s[1] and horizon_s > 0):
            raise ValueError("head movements need radius_mm > 0, 0 <= pause_s[0] <= pause_s[1], horizon_s > 0")
        rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
        self.peak_mm_s = float(peak_mm_s)
        t, here = float(start_s), np.zeros(3)
        starts, durations, frm, to = [], [], [], []
        while t < start_s + horizon_s:
            u = rng.normal(size=3)
            there = radius_mm * rng.random() ** (1.0 / 3.0) * u / np.linalg.norm(u)
            d = float(np.linalg.norm(there - here))
            v = self.peak_mm_s * (1.0 if not starts else rng.uniform(0.5, 1.0))
            T = max(1.875 * d / v, 0.02)  # a minimum-jerk move peaks at 1.875 x its mean speed
            starts.append(t)
            durations.append(T)
            frm.append(here)
            to.append(there)
            here = there
            t += T + rng.uniform(*pause_s)
        self.starts = np.array(starts)
        self.durations = np.array(durations)
        self.frm = np.array(frm)
        self.step = np.array(to) - self.frm

    def at(self, t):
        d, r = self.at_many(np.array([t]))
        return d[0], r[0]

    def at_many(self, ts):
        ts = np.asarray(ts, float)
        i = np.searchsorted(self.starts, ts, side="right") - 1
        before = i < 0
        i = np.maximum(i, 0)
        s = np.clip((ts - self.starts[i]) / self.durations[i], 0.0, 1.0)
        s = s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)
        d = self.frm[i] + s[:, None] * self.step[i]
        d[before] = 0.0
        return d, np.zeros((len(ts), 3))


class Recorded(Component):
    """A recorded head motion replayed: times `t_s` (increasing, replayed from the first),
    poses tracker_from_head (m, 4, 4) of the recording. The component is the change from the
    first pose: the head marker's displacement and the rotation R(t) R(0)^T, both in the
    recording tracker's axes (taken as the room's); between samples positions are linear
    and rotation vectors (relative to the first sample) too, which equals the slerp to
    1e-6 rad for samples a few degrees apart; after the last sample the pose holds. With
    `HeadMotion`'s default pivot (the head marker) the marker follows the recorded path."""

    def __init__(self, t_s, poses) -> None:
        t = np.asarray(t_s, float)
        P = np.asarray(poses, float)
        if t.ndim != 1 or len(t) < 2 or P.shape != (len(t), 4, 4):
            raise ValueError("a recorded head motion needs at least 2 samples: times (m,) and poses (m, 4, 4)")
        if not (np.all(np.isfinite(t)) and np.all(np.diff(t) > 0)):
            raise ValueError("recorded head motion times must be finite and strictly increasing")
        self.t = t - t[0]
        self.d = P[:, :3, 3] - P[0, :3, 3]
        R0t = P[0, :3, :3].T
        self.r = np.array([log_so3_floats(np.ascontiguousarray(R @ R0t)) for R in P[:, :3, :3]])

    @property
    def duration_s(self) -> float:
        return float(self.t[-1])

    def at(self, t):
        d, r = self.at_many(np.array([t]))
        return d[0], r[0]

    def at_many(self, ts):
        ts = np.asarray(ts, float)
        d = np.stack([np.interp(ts, self.t, self.d[:, k]) for k in range(3)], axis=1)
        r = np.stack([np.interp(ts, self.t, self.r[:, k]) for k in range(3)], axis=1)
        return d, r


MOTIONS = ("none", "drift", "shift", "jump", "oscillation")
SCENARIOS = ("still", "free", "fast", "sneeze")  # and "file:PATH" (a recorded motion)
SNEEZE_AFTER_S = 10.0  # the sneeze's jump, this long into the scenario
SNEEZE_MM = 15.0


def scenario_motion(name: str, seed: int = 0, *, start_s: float = 0.0, peak_mm_s: float | None = None,
                    forward=(1.0, 0.0, 0.0), up=(0.0, 0.0, 1.0)) -> list[Component]:
    """The components of a literature scenario, starting at `start_s` (tracker frame):

    - still: a seated subject asked to keep still: the seated drift (5.5 mm sd per axis)
      and a small quick move (within 3 mm, peak 35 mm/s) every 10-60 s; over 30 min at
      least Richter's 18 mm and 32 mm/s;
    - free: free to move: drift (16 mm sd) and moves within 12 mm at up to 90 mm/s
      every 2-10 s; over 30 min at least Richter's 63 mm and 86 mm/s;
    - fast: quick moves one after another (within 10 mm, pauses 0.3-1.5 s) at a peak of
      `peak_mm_s` (default 86 mm/s, Richter's highest), over a 5 mm drift;
    - sneeze: free, then after 10 s a sudden jump forward and down of 15 mm and 5 deg in
      60 ms (the issue's 10-20 mm; peak 470 mm/s), which no prediction follows.
    """
    rng = np.random.default_rng((seed, 25))
    fwd, upv = _unit(forward, "forward"), _unit(up, "up")
    if name == "still":
        comps: list[Component] = [SeatedDrift(rng, position_sd_mm=5.5, rotation_sd_deg=0.5),
                                  Movements(rng, peak_mm_s or 35.0, 3.0, (10.0, 60.0))]
    elif name in ("free", "sneeze"):
        comps = [SeatedDrift(rng, position_sd_mm=16.0, rotation_sd_deg=1.5),
                 Movements(rng, peak_mm_s or 90.0, 12.0, (2.0, 10.0))]
        if name == "sneeze":
            down = fwd - upv
            comps.append(Jump(SNEEZE_AFTER_S, SNEEZE_MM, down, 0.06, 5.0, np.cross(upv, fwd)))
    elif name == "fast":
        comps = [SeatedDrift(rng, position_sd_mm=2.0, rotation_sd_deg=0.3),
                 Movements(rng, peak_mm_s or 86.0, 10.0, (0.3, 1.5))]
    else:
        raise ValueError(f"unknown head motion scenario {name!r}: choose one of {', '.join(SCENARIOS)} or file:PATH")
    return [Delayed(c, start_s) for c in comps] if start_s else comps


def standard_motion(name: str, tracker_from_head0: np.ndarray, seed: int = 0, *, start_s: float = 5.0,
                    direction=(1.0, 0.0, 0.0), up=(0.0, 0.0, 1.0), pivot_head_mm=(0.0, 0.0, 0.0),
                    peak_mm_s: float | None = None) -> HeadMotion:
    """The CLI's `--head-motion` choices. Drift runs throughout; shift/jump/oscillation
    happen on top of a still head from `start_s` (the oscillation is along `up`); the
    scenarios (`scenario_motion`: still, free, fast, sneeze; `direction` is forward) and a
    recorded motion (`file:PATH`, `robots.sim.head_motion_file`) start at `start_s`."""
    if name == "none":
        comps: list[Component] = [Still()]
    elif name == "drift":
        comps = [SeatedDrift(seed)]
    elif name == "shift":
        comps = [Shift(start_s, 15.0, direction, 3.0)]
    elif name == "jump":
        comps = [Jump(start_s, 12.0, direction, 0.05)]
    elif name == "oscillation":
        comps = [Oscillation(10.0, 20.0, up, start_s)]
    elif name in SCENARIOS:
        comps = scenario_motion(name, seed, start_s=start_s, peak_mm_s=peak_mm_s, forward=direction, up=up)
    elif name.startswith("file:"):
        from stimnav.robots.sim.head_motion_file import read_head_motion_csv

        t, poses = read_head_motion_csv(name[len("file:"):])
        comps = [Delayed(Recorded(t, poses), start_s)]
    else:
        raise ValueError(f"unknown head motion {name!r}: choose one of {', '.join(MOTIONS + SCENARIOS)} or file:PATH")
    return HeadMotion(tracker_from_head0, *comps, pivot_head_mm=pivot_head_mm)
