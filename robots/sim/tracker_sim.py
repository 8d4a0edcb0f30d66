"""A simulated optical tracker (Polaris-like): noise, frame rate, latency, occlusion, drift.

Error model (defaults), after the papers (Zorn 2012, Kim & Lee 2016):
- position noise 0.25 mm RMS (3-D), white, per marker and frame: "The Polaris accuracy is
  in the order of 0.25 mm, with a measurement rate of 30 Hz and a time drift estimated to
  be equal to 0.3 mm in 30 min" (Zorn 2012, Sec. VI); Kim & Lee 2016 quote the
  same ~0.25 mm (Sec. III-E).
- rotation noise from the marker's size: fiducial noise of the same size as the position
  noise acting over a lever arm of the marker's size L gives an angle of about
  position_rms / L (3-D RMS, rad): 0.25 mm / 50 mm = 0.29 deg.
- drift: a common-mode offset of every reported position growing linearly at
  0.3 mm per 30 min (Zorn 2012, Sec. VI) in a seeded random direction (a camera that
  warms up moves every marker alike, so relative poses are nearly unaffected).
- frames at `rate_hz` (default 60 Hz; Zorn's Polaris ran at 30 Hz; a Polaris Spectra
  60 Hz, a Polaris Vega 250 Hz, an Atracsys fusionTrack about 335 Hz), each delivered
  `latency_s` after it was sampled (2-20 ms for those trackers), plus a random jitter of
  standard deviation `jitter_s` (never earlier than the latency), in order (a latency spike
  or a late frame delays the frames behind it too); a fraction `drop_fraction` of frames
  is lost on the way, at random (a whole frame: every marker of it).
- occlusion: per marker, a rule of its true pose (default: the tool marker, facing the
  tool's -z, is hidden when it turns more than 60 deg away from the camera), plus
  scheduled dropouts.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Callable, Iterable, Mapping

import numpy as np
from numba import njit

from stimnav.registration.frames import exp_so3_many
from stimnav.robots.control.tracking import TOOL, Measurement

OcclusionRule = Callable[[np.ndarray], bool]  # True: the marker is hidden at this true pose


class FacingAway:
    """Hidden when the marker's normal points more than `max_angle_deg` away from the camera
    (a passive marker's spheres merge or vanish when seen edge-on), or when the marker is
    nearer/further than the working volume allows.

    The camera sits at the tracker frame's origin. `normal` is the marker face's normal in
    the marker frame.
    """

    def __init__(
        self,
        max_angle_deg: float = 60.0,
        normal: Iterable[float] = (0.0, 0.0, 1.0),
        min_distance_mm: float | None = None,
        max_distance_mm: float | None = None,
    ) -> None:
        if not 0.0 < max_angle_deg <= 180.0:
            raise ValueError(f"max_angle_deg must be in (0, 180], got {max_angle_deg}")
        n = np.asarray(normal, float)
        if n.shape != (3,) or not np.all(np.isfinite(n)) or np.linalg.norm(n) < 1e-12:
            raise ValueError("normal must be a non-zero 3-vector in the marker frame")
        self.normal = n / np.linalg.norm(n)
        self.max_angle_deg = float(max_angle_deg)
        self._cos_max = math.cos(math.radians(max_angle_deg))
        self.min_distance_mm = min_distance_mm
        self.max_distance_mm = max_distance_mm

    def angle_deg(self, tracker_from_marker: np.ndarray) -> float:
        """Angle between the marker's normal and the direction from the marker to the camera."""
        p = tracker_from_marker[:3, 3]
        d = float(np.linalg.norm(p))
        if d < 1e-9:
            return 180.0
        n = tracker_from_marker[:3, :3] @ self.normal
        return math.degrees(math.acos(max(-1.0, min(1.0, float(-(n @ p)) / d))))

    def __call__(self, tracker_from_marker: np.ndarray) -> bool:
        # once per marker and frame: n = R @ normal, hidden if -n.p / |p| < cos
        T = tracker_from_marker
        if type(T) is not np.ndarray or T.dtype != np.float64:
            T = np.asarray(T, dtype=float)
        dist, c = _facing(T, self.normal)
        if self.min_distance_mm is not None and dist < self.min_distance_mm:
            return True
        if self.max_distance_mm is not None and dist > self.max_distance_mm:
            return True
        return dist < 1e-9 or c < self._cos_max


@njit(cache=True)
def _facing(T, normal):
    """(distance of the marker from the camera, cosine between its normal and the direction
    to the camera) for tracker_from_marker T."""
    x, y, z = T[0, 3], T[1, 3], T[2, 3]
    dist = math.sqrt(x * x + y * y + z * z)
    if dist < 1e-9:
        return dist, 1.0
    n0 = T[0, 0] * normal[0] + T[0, 1] * normal[1] + T[0, 2] * normal[2]
    n1 = T[1, 0] * normal[0] + T[1, 1] * normal[1] + T[1, 2] * normal[2]
    n2 = T[2, 0] * normal[0] + T[2, 1] * normal[1] + T[2, 2] * normal[2]
    return dist, -(n0 * x + n1 * y + n2 * z) / dist


@dataclass(frozen=True)
class Dropout:
    """The listed markers (all if None) are not reported for frames sampled in [start, end)."""

    start_s: float
    end_s: float
    markers: tuple[str, ...] | None = None

    def covers(self, t: float, name: str) -> bool:
        return self.start_s <= t < self.end_s and (self.markers is None or name in self.markers)


@dataclass(frozen=True)
class LatencySpike:
    """Frames sampled in [start, end) arrive `extra_s` later than usual."""

    start_s: float
    end_s: float
    extra_s: float


def _default_occlusion() -> dict[str, OcclusionRule]:
    # The tool's pose is taken to be tracker_from_tool (DESIGN.md: tool z points into the
    # head), with its marker on the back of the coil or transducer, facing -z. Pass your
    # own rule when the pose you give is a marker frame with its own normal.
    return {TOOL: FacingAway(60.0, normal=(0.0, 0.0, -1.0))}


@dataclass
class TrackerConfig:
    rate_hz: float = 60.0
    latency_s: float = 0.020
    position_rms_mm: float = 0.25  # 3-D RMS (Zorn 2012 Sec. VI; Kim & Lee 2016 Sec. III-E)
    marker_size_mm: float = 50.0
    rotation_rms_deg: float | None = None  # 3-D RMS; None: position_rms / marker_size (rad)
    drift_mm_per_30min: float = 0.3  # Zorn 2012, Sec. VI
    occlusion: dict[str, OcclusionRule] = field(default_factory=_default_occlusion)
    dropouts: tuple[Dropout, ...] = ()
    latency_spikes: tuple[LatencySpike, ...] = ()
    jitter_s: float = 0.0  # sd of the extra delay per frame (half-normal: never early)
    drop_fraction: float = 0.0  # frames lost on the way, at random

    def __post_init__(self) -> None:
        checks = [
            ("rate_hz", self.rate_hz, lambda v: 0 < v <= 1000, "a rate in (0, 1000] Hz"),
            ("latency_s", self.latency_s, lambda v: 0 <= v < 10, "a latency in [0, 10) s"),
            ("jitter_s", self.jitter_s, lambda v: 0 <= v < 1, "a jitter in [0, 1) s"),
            ("drop_fraction", self.drop_fraction, lambda v: 0 <= v < 1, "a fraction in [0, 1)"),
            ("position_rms_mm", self.position_rms_mm, lambda v: v >= 0, ">= 0"),
            ("marker_size_mm", self.marker_size_mm, lambda v: v > 0, "> 0"),
            ("drift_mm_per_30min", self.drift_mm_per_30min, lambda v: v >= 0, ">= 0"),
        ]
        if self.rotation_rms_deg is not None:
            checks.append(("rotation_rms_deg", self.rotation_rms_deg, lambda v: v >= 0, ">= 0"))
        for name, value, ok, want in checks:
            if not (isinstance(value, (int, float)) and math.isfinite(value) and ok(value)):
                raise ValueError(f"tracker {name} = {value!r} is not valid: use {want}")
        for d in self.dropouts:
            if not d.end_s >= d.start_s:
                raise ValueError(f"dropout ends ({d.end_s}) before it starts ({d.start_s}): swap them")
        for s in self.latency_spikes:
            if not (s.end_s >= s.start_s and s.extra_s >= 0):
                raise ValueError("latency spike needs end_s >= start_s and extra_s >= 0")

    @property
    def position_sigma_mm(self) -> float:
        """Per-axis standard deviation of the position noise."""
        return self.position_rms_mm / math.sqrt(3.0)

    @property
    def rotation_sigma_rad(self) -> float:
        """Per-axis standard deviation of the rotation noise (rotation vector)."""
        rms = (
            self.position_rms_mm / self.marker_size_mm
            if self.rotation_rms_deg is None
            else math.radians(self.rotation_rms_deg)
        )
        return rms / math.sqrt(3.0)


class SimulatedTracker:
    """Turns true marker poses into what a Polaris would report.

    `measure(t, truth)` is one frame sampled at t (noise, drift, occlusion, dropouts);
    `step(now, truth)` runs the camera: it samples a frame whenever one is due at the
    configured rate and returns the frames whose latency has elapsed by `now`. Call `step`
    at least at the tracker's rate (e.g. every control cycle).
    """

    def __init__(self, config: TrackerConfig | None = None, seed: int | np.random.Generator = 0) -> None:
        self.config = TrackerConfig() if config is None else config
        # A generator of our own is drawn from in blocks (the same stream as frame by frame); a
        # generator the caller shares with other models is drawn from per frame, so that the
        # interleaving with its other users stays what it was.
        self._own_rng = not isinstance(seed, np.random.Generator)
        self.rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
        u = self.rng.standard_normal(3)
        self._z = np.empty((0, 6))  # a block of standard normals, one row per marker and frame
        self._zi = 0
        self._zkey: tuple[float, float] | None = None  # the sigmas _zR, _zP were made with
        self._zR = np.empty((0, 3, 3))
        self._zP = np.empty((0, 3))
        self.drift_direction = u / np.linalg.norm(u)
        self._period = 1.0 / self.config.rate_hz
        self._next_sample: float | None = None
        # frames are sampled at t0 + i * period, computed, not accumulated: a sum of 1/60 s
        # periods drifts off the grid by more than any small tolerance within minutes
        self._t0 = 0.0
        self._i = 0
        self._pending: deque[tuple[float, list[Measurement]]] = deque()
        self._last_delivery = -math.inf
        self._latest: dict[str, Measurement] = {}
        # jitter and lost frames draw from a stream of their own (a seed of ours: its own
        # generator), so that turning them on leaves the noise of every frame what it was
        self._timing_rng = np.random.default_rng((int(seed), 0x71)) if self._own_rng else self.rng
        self.dropped = 0  # frames lost on the way so far

    # --- the error model --------------------------------------------------------------
    def drift_mm(self, t: float) -> np.ndarray:
        """Common-mode position offset at time t (s since the session's t = 0)."""
        return self.drift_direction * self._drift_length_mm(t)

    def _drift_length_mm(self, t: float) -> float:
        return self.config.drift_mm_per_30min / 1800.0 * max(t, 0.0)

    def latency_at(self, t: float) -> float:
        spikes = self.config.latency_spikes
        if not spikes:
            return self.config.latency_s
        extra = sum(s.extra_s for s in spikes if s.start_s <= t < s.end_s)
        return self.config.latency_s + extra

    def visible(self, t: float, name: str, tracker_from_marker: np.ndarray) -> bool:
        drops = self.config.dropouts
        if drops and any(d.covers(t, name) for d in drops):
            return False
        rule = self.config.occlusion.get(name)
        return rule is None or not rule(tracker_from_marker)

    _BLOCK = 512  # rows of noise drawn at once (256 frames of two markers)

    def _noise(self, n: int, sig_p: float, sig_r: float) -> tuple[np.ndarray, np.ndarray, int]:
        """The next n rows of noise: (rotations (m, 3, 3), position offsets (m, 3), first row)."""
        if not self._own_rng:
            z = self.rng.standard_normal((n, 6))
            return exp_so3_many(sig_r * z[:, 3:]), sig_p * z[:, :3], 0
        i = self._zi
        if i + n > len(self._z):
            self._z = np.concatenate([self._z[i:], self.rng.standard_normal((max(self._BLOCK, n), 6))])
            self._zkey = None
            i = 0
        if self._zkey != (sig_p, sig_r):
            # the rotations of the whole block in one vectorised pass
            self._zR = exp_so3_many(sig_r * self._z[:, 3:], vectorised=True)
            self._zP = sig_p * self._z[:, :3]
            self._zkey = (sig_p, sig_r)
        self._zi = i + n
        return self._zR, self._zP, i

    def measure(self, t: float, truth: Mapping[str, np.ndarray]) -> list[Measurement]:
        """One frame sampled at time t from the true poses `truth` (name -> tracker_from_marker)."""
        return _measurements(self._frame(t, truth), None)

    def _frame(self, t: float, truth: Mapping[str, np.ndarray]) -> tuple:
        """One frame, raw: (t, marker names, reported poses (4x4 each), visible flags)."""
        cfg = self.config
        names = list(truth)
        if not names:
            return t, names, [], []
        zR, zP, i = self._noise(len(names), cfg.position_sigma_mm, cfg.rotation_sigma_rad)
        drift = self._drift_length_mm(t)
        poses, seen = [], []
        for name in names:
            T = truth[name]
            if type(T) is not np.ndarray or T.dtype != np.float64 or T.shape != (4, 4):
                T = np.asarray(T, dtype=float)
                if T.shape != (4, 4):
                    raise ValueError(f"true pose of {name!r} must be a finite 4x4 matrix")
            M, ok = _reported(T, zR, zP, i, self.drift_direction, drift)
            if not ok:
                raise ValueError(f"true pose of {name!r} must be a finite 4x4 matrix")
            poses.append(M)
            seen.append(self.visible(t, name, T))
            i += 1
        return t, names, poses, seen

    # --- the camera running in time ---------------------------------------------------
    def step(
        self,
        now: float,
        truth: Mapping[str, np.ndarray] | Callable[[], Mapping[str, np.ndarray]],
    ) -> list[Measurement]:
        """Advance the camera to `now`. `truth` holds the true poses at `now` (or is a
        callable returning them, called only when a frame is sampled). Returns the frames
        delivered by `now`, oldest first, each stamped with its sample time and `received`."""
        if self._next_sample is None:
            self._next_sample = self._t0 = now
            self._i = 0
        if now >= self._next_sample - 1e-9:
            poses = truth() if callable(truth) else truth
            frame = self._frame(now, poses)  # Measurements are made when it is delivered
            cfg = self.config
            late = abs(self._timing_rng.normal(0.0, cfg.jitter_s)) if cfg.jitter_s > 0 else 0.0
            if cfg.drop_fraction > 0 and self._timing_rng.random() < cfg.drop_fraction:
                self.dropped += 1
            else:
                due = max(now + self.latency_at(now) + late, self._last_delivery)
                self._last_delivery = due
                self._pending.append((due, frame))
            # stay on the frame grid; if the caller stepped past several frames, skip them
            k = max(1, math.floor((now - self._next_sample) / self._period + 1e-9) + 1)
            self._i += k
            self._next_sample = self._t0 + self._i * self._period
        delivered: list[Measurement] = []
        pending = self._pending
        while pending and pending[0][0] <= now + 1e-9:
            _, frame = pending.popleft()
            for m in _measurements(frame, now):
                self._latest[m.name] = m
                delivered.append(m)
        return delivered

    def next_event_s(self) -> float | None:
        """When `step` next has work: the next frame to sample or to deliver (None before
        the first step). Lets a simulation loop skip the ticks in between."""
        if self._next_sample is None:
            return None
        return min(self._next_sample, self._pending[0][0]) if self._pending else self._next_sample

    def sample_times(self, until_s: float) -> list[float]:
        """When frames will be sampled from now until `until_s`, if `step` is called at
        least once per frame (lets a simulation prepare the true poses it will need)."""
        if self._next_sample is None:
            return []
        out = []
        i = self._i
        t = self._next_sample
        while t < until_s:
            out.append(t)
            i += 1
            t = self._t0 + i * self._period
        return out

    def latest(self, name: str) -> Measurement | None:
        """The most recent delivered measurement of `name` (valid or not)."""
        return self._latest.get(name)


def _measurements(frame: tuple, received: float | None) -> list[Measurement]:
    t, names, M, seen = frame
    return [Measurement(t, k, M[i], True, received) if seen[i] else Measurement(t, k, None, False, received)
            for i, k in enumerate(names)]


@njit(cache=True)
def _reported(T, zR, zP, row, drift_direction, drift_mm):
    """What the camera reports for a marker at true pose T: rotation noise zR[row] applied on
    the left, position noise zP[row] and the common drift added; (pose, T finite)."""
    M = np.empty((4, 4))
    finite = True
    for a in range(4):
        for b in range(4):
            if not math.isfinite(T[a, b]):
                finite = False
    for a in range(3):
        for b in range(3):
            M[a, b] = zR[row, a, 0] * T[0, b] + zR[row, a, 1] * T[1, b] + zR[row, a, 2] * T[2, b]
        M[a, 3] = T[a, 3] + zP[row, a] + drift_direction[a] * drift_mm
    M[3, 0] = 0.0
    M[3, 1] = 0.0
    M[3, 2] = 0.0
    M[3, 3] = 1.0
    return M, finite


def random_faults(
    rng: np.random.Generator,
    duration_s: float,
    *,
    dropouts_per_min: float = 2.0,
    mean_dropout_s: float = 0.3,
    spikes_per_min: float = 2.0,
    mean_spike_s: float = 0.5,
    mean_extra_latency_s: float = 0.15,
    markers: tuple[str, ...] | None = None,
) -> tuple[tuple[Dropout, ...], tuple[LatencySpike, ...]]:
    """Seeded random dropouts and latency spikes over [0, duration) for fault injection."""

    def events(rate_per_min: float) -> np.ndarray:
        n = rng.poisson(rate_per_min * duration_s / 60.0)
        return np.sort(rng.uniform(0.0, duration_s, n))

    drops = tuple(
        Dropout(float(t), float(t + rng.exponential(mean_dropout_s)),
                None if markers is None else (markers[int(rng.integers(len(markers)))],))
        for t in events(dropouts_per_min)
    )
    spikes = tuple(
        LatencySpike(float(t), float(t + rng.exponential(mean_spike_s)), float(rng.exponential(mean_extra_latency_s)))
        for t in events(spikes_per_min)
    )
    return drops, spikes
