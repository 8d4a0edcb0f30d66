"""The bilateral tele-operation loop: hand-controller -> link -> wrist -> scalp -> back.

Najafi 2009, Sec. 4.2, Fig. 4-4: the wrist's PD servos track the hand-controller's joints
one-to-one; the probe's contact force, measured by the load cell, is reflected to the
operator's hand along the grip's axis, scaled by n (n = 1 in the thesis), at 1 kHz.

Delay-robust scheme (the thesis left delay, stability and transparency open, Sec. 4.2):
stale-packet hold and rate limiting on the commands, model-mediated force reflection.

* Yaw, pitch and roll carry no force back (Sec. 3.5: force reflection only along the grip),
  so they are a one-way position servo: a delay cannot make them unstable, only late.
* Every datagram carries a sequence number and a timestamp. The slave keeps the newest
  command (an older sequence number is stale and dropped: jitter reorders datagrams), holds
  the wrist where it is when no fresh command has arrived for `hold_after_s` (a lost link,
  a long burst of loss), and resumes when commands return; the supervisor limits every
  joint's speed, so a jump in the command after a gap becomes a ramp.
* The palpation axis is where a force loop would cross the network twice. Reflected
  directly (`reflection="direct"`, the thesis' open-loop force feedback, Fig. 4-4), its loop
  gain is n x the scalp's stiffness over the operator's hand stiffness: with n = 1, a soft
  scalp and the load cell's 1 Hz low-pass it stays stable through 200 ms and 20 % loss, but
  with n = 3 at 200 ms (or n = 6 at 100 ms) it settles into a limit cycle. The default,
  `reflection="model"` (model-mediated teleoperation, Mitra & Niemeyer 2008), renders the
  scalp locally on the hand-controller at 1 kHz - a spring from where contact begins (with
  the RCM on the entry point, at palpation 0) with Sec. 3.7's damping, the virtual surface
  of the thesis - and uses the slave's delayed force only to tune the spring's stiffness.
  The force loop then never crosses the network: delay and loss cost accuracy (a stiffness
  estimate one round trip old), not stability, as long as n x stiffness stays within the
  device's stable 5 N/mm (Sec. 3.7), which the rendering enforces. Measured here: stable
  for n = 6 at 200 ms and n = 3 at 400 ms, and at steady state the felt force is n times the
  contact force.
* A two-port time-domain passivity observer (Ryu & Preusche 2007; `passivity.py`) always
  runs: each side counts the energy at its port and sends its input energy with every
  datagram, so the master knows whether the channel has ever given the operator more
  energy than the patient's side took in (`max_channel_excess_mj`: > 0 means the delay made
  the channel active). Its controllers (`passivity=True`: a variable damper on the
  displayed force, a hold on the palpation reference) are opt-in, because measured here
  they do not pay: the slave's hold makes the palpation drift behind the master (the
  well-known TDPA position drift), the master's damper chatters, and with n >= 3 at 200 ms
  they do not remove the limit cycle - the device cannot render enough damping (Sec. 3.7:
  0.1 Ns/mm). Wave variables (Niemeyer & Slotine 1998) were not chosen: they turn the
  thesis' one-to-one position mapping into velocity-force, drift under packet loss and echo
  unless impedance-matched.
* The optional extra virtual surface (`virtual_surface=True`, Sec. 3.7's 5 N/mm and
  0.06 Ns/mm at the scalp) adds a stiff local wall where contact begins, to help keep light
  contact; it is passive on its own.
* Limits - joint range, speed, the contact-force limit - are the supervisor's
  (`robots.control.supervisor`): every joint target goes through `Supervisor.command`, every force
  reading through `observe_force`.

`run_simulated` steps both sides on one simulated clock (faster than real time);
`robots.teleop.udp` runs them as two processes over real UDP on loopback.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from stimnav.robots.control.supervisor import SafetyLimits, Supervisor, check_safe
from stimnav.robots.sim.hardware import ForceSensor, JointServos
from stimnav.robots.teleop.contact import ScalpContact, VirtualSurface
from stimnav.robots.teleop.link import COMMAND, FEEDBACK, LinkImpairment, Packet, Receiver, SimLink
from stimnav.robots.teleop.master import DOF_NAMES, SLIDE, HandController, OperatorHand, Script, script
from stimnav.robots.teleop.passivity import MasterPassivityController, SlavePassivityController


@dataclass
class TeleopConfig:
    """Everything that sets up a session; lengths mm, times s (delays in ms, as on the CLI)."""

    delay_ms: float = 0.0  # round trip, split evenly between the two directions
    jitter_ms: float = 0.0  # round trip; each direction adds uniform [0, jitter/2]
    loss: float = 0.0
    force_scale: float = 1.0  # n of Fig. 4-4
    passivity: bool = False  # the two-port passivity controllers (the observer always runs)
    virtual_surface: bool = False
    reflection: str = "model"  # "model": model-mediated (delay-robust); "direct": the measured force (thesis)
    vs_stiffness_n_mm: float = 5.0
    vs_damping_ns_mm: float = 0.06
    max_force_n: float = 7.0  # the supervisor's hard limit
    hold_after_s: float = 0.1  # no fresh command for this long: hold the wrist
    dt: float = 1e-3  # 1 kHz, Sec. 4.2
    seed: int = 0
    sensor_noise_n: float = 0.1
    sensor_cutoff_hz: float = 1.0
    scalp_radius_mm: float = 85.0
    hand_stiffness_n_mm: float = 0.6
    hand_damping_ns_mm: float = 0.006

    def __post_init__(self) -> None:
        if not (isinstance(self.force_scale, (int, float)) and math.isfinite(self.force_scale) and 0 <= self.force_scale <= 10):
            raise ValueError(f"force scale n = {self.force_scale!r} must be between 0 and 10")
        if not (math.isfinite(self.hold_after_s) and self.hold_after_s > 0):
            raise ValueError("hold_after_s must be a positive number of seconds")
        if not (0 < self.dt <= 0.01):
            raise ValueError("dt must be in (0, 0.01] s")
        if self.reflection not in ("direct", "model"):
            raise ValueError(f"reflection {self.reflection!r}: use 'direct' (the measured force) or 'model' (model-mediated)")
        # validated where they are used: delays/loss (LinkImpairment), surface (VirtualSurface)
        self.impairments()
        VirtualSurface(self.vs_stiffness_n_mm, self.vs_damping_ns_mm)
        SafetyLimits(max_force_n=self.max_force_n)

    def impairments(self) -> tuple[LinkImpairment, LinkImpairment]:
        return LinkImpairment.from_round_trip(self.delay_ms, self.jitter_ms, self.loss, self.seed)


def wrist_from_master(qm: np.ndarray, wrist) -> np.ndarray:
    """One-to-one joint mapping (Sec. 4.2): angles equal; slide 0..32 mm onto the wrist's
    palpation stroke from its lower end (najafi2009: -16..16 mm, 0 = tip on the RCM)."""
    return np.array([qm[0], qm[1], qm[2], qm[3] + wrist.lower[3]])


def master_from_wrist(qw: np.ndarray, wrist) -> np.ndarray:
    return np.array([qw[0], qw[1], qw[2], qw[3] - wrist.lower[3]])


def rcm_miss_mm(robot_from_tool: np.ndarray, rcm_mm: np.ndarray) -> float:
    """Distance from the remote centre to the probe's axis line."""
    p, z = robot_from_tool[:3, 3], robot_from_tool[:3, 2]
    d = np.asarray(rcm_mm, float) - p
    return float(np.linalg.norm(d - np.dot(d, z) * z))


class SlaveSide:
    """The patient's site: newest-command receiver with stale hold, supervisor, PD servos,
    scalp contact and force sensor. `step` runs one 1 kHz period."""

    def __init__(self, wrist, config: TeleopConfig, q0: np.ndarray | None = None,
                 scalp_inward: np.ndarray | None = None) -> None:
        self.wrist = wrist
        self.cfg = config
        self.rcm = np.zeros(3)  # the robot frame's origin is the remote centre (najafi2009)
        inward = wrist.fk(np.zeros(4))[:3, 2] if scalp_inward is None else scalp_inward
        self.scalp = ScalpContact(self.rcm, inward, radius_mm=config.scalp_radius_mm)
        q0 = wrist.home() if q0 is None else np.asarray(q0, float)
        q0 = np.array(q0, float)
        # the wrist's own servos (`Najafi2009.servo_gains`): the simulated room's model
        self.servo = JointServos(wrist.servo_gains(), q0, dt=config.dt)
        self.sensor = ForceSensor(config.sensor_noise_n, config.sensor_cutoff_hz, seed=config.seed + 7, dt=config.dt)
        # the palpation command (the master's slide, as received) through the same 1 Hz filter,
        # so the force and the depth the operator asked for line up in time
        self.palpation_filter = ForceSensor(0.0, config.sensor_cutoff_hz, dt=config.dt)
        self.palpation_filter.filtered = float(q0[3])
        self.supervisor = Supervisor(wrist, SafetyLimits(max_force_n=config.max_force_n), required=())
        self.receiver = Receiver()
        self.pc = SlavePassivityController(config.dt, enabled=config.passivity)
        self.q_desired = q0.copy()
        self.holding = True  # until the first command arrives
        self.hold_events: list[tuple[float, str]] = []
        self.force_n = 0.0
        self.depth_mm = 0.0
        self.rcm_miss_mm = 0.0
        self.seq = 0
        self._t_started: float | None = None

    def step(self, t: float, packets: list[Packet]) -> Packet:
        if self._t_started is None:
            self._t_started = t
            self.supervisor.start(t, self.servo.q)
        for p in packets:
            if p.kind == COMMAND and len(p.values) == 5 and self.receiver.accept(p, t):
                self.q_desired = wrist_from_master(np.array(p.values[:4]), self.wrist)
                self.pc.port.e_in_other = p.values[4]
                if self.holding:
                    self.holding = False
                    self.hold_events.append((t, "resume"))
        t_last = self.receiver.t_arrival.get(COMMAND, self._t_started)
        if not self.holding and t - t_last > self.cfg.hold_after_s:
            # stale link: hold where the joints are now, not where the last command pointed
            self.holding = True
            self.q_desired = self.servo.q.copy()
            self.hold_events.append((t, "hold"))
        q_des = self.q_desired
        measured_prev = self.sensor.filtered
        if self.pc.must_hold(measured_prev, q_des[3] > self.servo.q[3]):
            q_des = q_des.copy()
            q_des[3] = self.servo.q[3]
        safe = self.supervisor.command(t, q_des, self.servo.q)
        target = check_safe(safe)

        T = self.wrist.fk(self.servo.q)
        self.rcm_miss_mm = rcm_miss_mm(T, self.rcm)
        depth = self.scalp.indentation(T[:3, 3])
        rate = (depth - self.depth_mm) / self.cfg.dt
        self.depth_mm = depth
        self.force_n = self.scalp.force(depth, rate)
        # the force acts along the probe axis, which is the palpation joint's axis
        load = np.array([0.0, 0.0, 0.0, self.force_n])
        self.servo.step(target, load)
        measured = self.sensor.sample(self.force_n)
        self.supervisor.observe_force(t, self.sensor.raw)
        # the channel carries the filtered force: that is what its energy is counted with
        self.pc.account(measured, self.servo.v[3])
        r_filtered = self.palpation_filter.sample(float(self.q_desired[3]))

        self.seq += 1
        q = self.servo.q
        flags = (1.0 if self.holding else 0.0) + (2.0 if self.supervisor.stopped else 0.0)
        return Packet(FEEDBACK, self.seq, t, (measured, q[0], q[1], q[2], q[3], flags, self.pc.port.e_in, r_filtered))


class MasterSide:
    """The operator's site: the hand (scripted or live) on the hand-controller, the force
    display with its passivity controller and optional virtual surface."""

    def __init__(self, wrist, config: TeleopConfig, device: HandController | None = None,
                 q0: np.ndarray | None = None) -> None:
        self.wrist = wrist
        self.cfg = config
        self.device = device or HandController()
        self.hand = OperatorHand(config.hand_stiffness_n_mm, config.hand_damping_ns_mm)
        self.pc = MasterPassivityController(config.dt, enabled=config.passivity)
        self.surface = VirtualSurface(config.vs_stiffness_n_mm, config.vs_damping_ns_mm) if config.virtual_surface else None
        self.stiffness_estimate_n_mm = 0.0  # model-mediated reflection: the scalp as the slave sees it
        self.contact_slide_mm = -wrist.lower[3]  # slide at which the wrist's tip is on the RCM
        self.receiver = Receiver()
        self.q = self.device.clamp(np.zeros(4) if q0 is None else q0)
        self.v_slide = 0.0
        self._intent_prev: np.ndarray | None = None
        self.force_remote_n = 0.0  # n x the latest reflected measurement
        self.force_display_n = 0.0
        self.slave_q = master_from_wrist(wrist.home(), wrist)
        self.slave_flags = 1
        self.seq = 0

    # --- model-mediated reflection (Mitra & Niemeyer 2008) ---------------------------------
    # The hand feels a local model of the scalp - a spring from where contact begins, with
    # Sec. 3.7's damping - rendered at 1 kHz without the round trip; the slave's (delayed,
    # filtered) force and indentation only tune the model's stiffness. The force loop then
    # never crosses the network, so delay and loss cost accuracy, not stability, as long as
    # n times the stiffness stays within the device's stable 5 N/mm (Sec. 3.7).
    def _update_model(self, force_n: float, palpation_mm: float) -> None:
        depth = palpation_mm - (self.contact_slide_mm + self.wrist.lower[3])
        # secant stiffness of tissue and wrist servo in series, as the hand-controller sees it
        if depth > 0.3 and force_n > 0.05:
            k = force_n / depth
            self.stiffness_estimate_n_mm += 0.02 * (k - self.stiffness_estimate_n_mm)

    def _model_force(self, x: float, v: float) -> float:
        depth = x - self.contact_slide_mm
        if depth <= 0.0:
            return 0.0
        k = min(self.cfg.force_scale * self.stiffness_estimate_n_mm, self.cfg.vs_stiffness_n_mm)
        b = self.cfg.vs_damping_ns_mm if v > 0.0 else 0.0  # beta of Sec. 3.7
        return k * depth + b * v

    def step(self, t: float, intent: np.ndarray, packets: list[Packet]) -> Packet:
        """`intent`: where the operator's hand wants the grip (4 DOF, clamped to the device)."""
        dt = self.cfg.dt
        for p in packets:
            if p.kind == FEEDBACK and len(p.values) == 8 and self.receiver.accept(p, t):
                self._update_model(p.values[0], p.values[7])
                self.force_remote_n = self.cfg.force_scale * p.values[0]
                self.slave_q = master_from_wrist(np.array(p.values[1:5]), self.wrist)
                self.slave_flags = int(p.values[5])
                self.pc.port.e_in_other = p.values[6]
        intent = self.device.clamp(intent)
        v_intent = 0.0 if self._intent_prev is None else (intent[SLIDE] - self._intent_prev[SLIDE]) / dt
        self._intent_prev = intent

        x, v = self.q[SLIDE], self.v_slide
        if self.cfg.reflection == "model":
            f_remote = self._model_force(x, v)
            self.pc.port.add(f_remote, v)
        else:
            f_remote = self.pc.apply(max(self.force_remote_n, 0.0), v)
        f_local = self.surface.force(x, v, self.contact_slide_mm) if self.surface else 0.0
        self.force_display_n = f_remote + f_local
        f_hand = self.hand.force(intent[SLIDE], v_intent, x, v)
        acc = 1000.0 * (f_hand - self.force_display_n - self.device.slide_damping_ns_mm * v) / self.device.slide_mass_kg
        v = v + dt * acc
        x = x + dt * v
        if x <= 0.0 or x >= self.device.slide_mm:  # the slide's end stops
            x, v = min(max(x, 0.0), self.device.slide_mm), 0.0
        q = intent.copy()
        q[SLIDE] = x
        self.q, self.v_slide = self.device.clamp(q), v

        self.seq += 1
        return Packet(COMMAND, self.seq, t, (*(float(a) for a in self.q), self.pc.port.e_in))


@dataclass
class TeleopRun:
    """Logged at every tick; joints in master units (rad, slide mm)."""

    config: TeleopConfig
    script: str
    hold_s: float
    t: np.ndarray
    intent: np.ndarray  # (N, 4) the hand's intention
    master: np.ndarray  # (N, 4) the hand-controller
    wrist: np.ndarray  # (N, 4) the wrist's measured joints (master units)
    force_true_n: np.ndarray
    force_measured_n: np.ndarray  # filtered, at the slave
    force_display_n: np.ndarray  # felt by the operator
    holding: np.ndarray
    rcm_miss_mm: np.ndarray
    stop_reason: str | None
    hold_events: list = field(default_factory=list)
    link: dict = field(default_factory=dict)
    dissipated_mj: float = 0.0
    max_channel_excess_mj: float = 0.0  # the passivity observer: > 0 = the channel made energy

    def metrics(self) -> dict:
        return teleop_metrics(self)


def run_simulated(master_script: str | Script, config: TeleopConfig | None = None, *, wrist=None,
                  speed: float = 1.0, duration_s: float | None = None) -> TeleopRun:
    """Both sides on one simulated clock through a `SimLink` (delay, jitter, loss)."""
    cfg = config or TeleopConfig()
    if wrist is None:
        from stimnav.robots.models.najafi2009 import Najafi2009

        wrist = Najafi2009()
    master = MasterSide(wrist, cfg)
    scr = master_script if isinstance(master_script, Script) else script(master_script, master.contact_slide_mm, speed)
    q_start = master.device.clamp(scr(0.0))
    master.q = q_start.copy()
    slave = SlaveSide(wrist, cfg, q0=wrist_from_master(q_start, wrist))
    link = SimLink(*cfg.impairments())
    T = scr.duration_s if duration_s is None else duration_s
    n = int(round(T / cfg.dt)) + 1
    log = {k: np.zeros((n, 4)) for k in ("intent", "master", "wrist")}
    f_true, f_meas, f_disp = np.zeros(n), np.zeros(n), np.zeros(n)
    holding, miss, ts = np.zeros(n, bool), np.zeros(n), np.arange(n) * cfg.dt
    excess = 0.0
    for k in range(n):
        t = ts[k]
        intent = scr(t)
        link.send(0, master.step(t, intent, link.receive(0, t)), t)
        fb = slave.step(t, link.receive(1, t))
        link.send(1, fb, t)
        log["intent"][k] = master.device.clamp(intent)
        log["master"][k] = master.q
        log["wrist"][k] = master_from_wrist(slave.servo.q, wrist)
        f_true[k], f_meas[k], f_disp[k] = slave.force_n, fb.values[0], master.force_display_n
        holding[k], miss[k] = slave.holding, slave.rcm_miss_mm
        excess = max(excess, master.pc.port.excess)
    sup = slave.supervisor
    return TeleopRun(cfg, scr.name, scr.hold_s, ts, log["intent"], log["master"], log["wrist"], f_true, f_meas, f_disp,
                     holding, miss, sup.stop_reason.value if sup.stop_reason else None, slave.hold_events,
                     {"sent": link.sent, "dropped": link.dropped, "stale": [master.receiver.stale, slave.receiver.stale]},
                     master.pc.dissipated_mj, excess)


def teleop_metrics(run: TeleopRun) -> dict:
    """Tracking error per DOF (wrist vs hand-controller at the same instant: RMS, max, and
    steady state = mean |error| over the second half of the final hold), forces, stability.

    `stable`: every signal finite, the supervisor never stopped the wrist, and no sustained
    oscillation - over the second half of the final still hold the wrist's palpation, the
    hand-controller's slide and the displayed force each vary by less than 0.3 mm / 0.3 N
    peak to peak (an unstable delayed force loop keeps oscillating there; a stable one has
    settled)."""
    err = run.wrist - run.master
    units = [180.0 / math.pi] * 3 + [1.0]
    t_end = run.t[-1]
    ss = run.t >= t_end - 0.5 * run.hold_s
    te = {}
    for i, name in enumerate(DOF_NAMES):
        e = err[:, i] * units[i]
        unit = "deg" if i < 3 else "mm"
        te[name] = {f"rms_{unit}": float(np.sqrt(np.mean(e**2))), f"max_{unit}": float(np.max(np.abs(e))),
                    f"steady_state_{unit}": float(np.mean(np.abs(e[ss])))}
    finite = all(np.all(np.isfinite(a)) for a in (run.master, run.wrist, run.force_true_n, run.force_display_n))
    ptp = {
        "palpation_mm": float(np.ptp(run.wrist[ss, 3])),
        "slide_mm": float(np.ptp(run.master[ss, 3])),
        "force_n": float(np.ptp(run.force_display_n[ss])),
    }
    settled = ptp["palpation_mm"] < 0.3 and ptp["slide_mm"] < 0.3 and ptp["force_n"] < 0.3
    stable = bool(finite and run.stop_reason is None and settled)
    return {
        "script": run.script,
        "delay_ms": run.config.delay_ms,
        "jitter_ms": run.config.jitter_ms,
        "loss": run.config.loss,
        "force_scale": run.config.force_scale,
        "reflection": run.config.reflection,
        "duration_s": float(t_end),
        "tracking_error": te,
        "max_force_n": float(np.max(run.force_true_n)),
        "max_reflected_force_n": float(np.max(run.force_display_n)),
        "force_limit_n": run.config.max_force_n,
        "mean_contact_force_n": float(np.mean(run.force_true_n[run.force_true_n > 0])) if np.any(run.force_true_n > 0) else 0.0,
        "stable": stable,
        "stability": {"finite": bool(finite), "supervisor_stop": run.stop_reason, "final_hold_peak_to_peak": ptp,
                      "passivity_dissipated_mj": float(run.dissipated_mj),
                      "max_channel_excess_mj": float(run.max_channel_excess_mj)},
        "max_rcm_miss_mm": float(np.max(run.rcm_miss_mm)),
        "hold_events": len([e for e in run.hold_events if e[1] == "hold"]),
        "link": run.link,
    }
