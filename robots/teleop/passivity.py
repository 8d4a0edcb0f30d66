"""Time-domain passivity control of the delayed force channel, as a two-port.

After Ryu & Preusche 2007 (IEEE ICRA, "Stable bilateral control of teleoperators under
time-varying communication delay: time domain passivity approach") and Artigas et al. 2007
(position-force architectures): the communication channel, with whatever delay, jitter and
loss it has, sits between two ports -

    master port: P_m = F_m v_m   (displayed force x slide velocity; > 0: the hand puts
                                  energy into the channel, < 0: the channel gives it back)
    slave port:  P_s = F_s v_s   (measured force x palpation velocity; > 0: the channel
                                  pushes energy into the tissue, < 0: the tissue returns it)

Each side sums its input energy (E_in = sum of max(P, 0) dt) and output energy
(E_out = sum of max(-P, 0) dt at the master, max(P, 0) dt at the slave) and sends its E_in
with every datagram. The channel is passive if neither side ever outputs more than the
other side has put in, as far as it knows (the received value is old, which is only more
conservative):

    E_out_master(t) <= E_in_slave(t - T_sm),   E_out_slave(t) <= E_in_master(t - T_ms).

Master passivity controller: a variable damper on the displayed force (impedance form) that
dissipates exactly the excess. Slave passivity controller: the palpation reference stops
advancing into the tissue for that tick (admittance form: the wrist is position-servoed).
A delayed stiff spring - what a delayed force reflection is - is held passive without
knowing the delay, and a passive loop does not notice the controller (it never acts).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class EnergyPort:
    """Energy bookkeeping of one side, N mm = mJ. `sign` +1 at the master (input when
    F v > 0), -1 at the slave (output when F v > 0)."""

    dt: float = 1e-3
    sign: int = 1
    e_in: float = 0.0
    e_out: float = 0.0
    e_in_other: float = 0.0  # the other side's input energy, as last received

    def add(self, force_n: float, v_mm_s: float) -> float:
        """Account one tick's power; returns the energy that went out this tick."""
        p = self.sign * force_n * v_mm_s * self.dt
        if p >= 0.0:
            self.e_in += p
            return 0.0
        self.e_out -= p
        return -p

    @property
    def excess(self) -> float:
        """Energy output beyond what the other side has put in (> 0: the channel is active)."""
        return self.e_out - self.e_in_other


@dataclass
class MasterPassivityController:
    """The displayed force with just enough damping to keep E_out_master <= E_in_slave."""

    dt: float = 1e-3
    enabled: bool = True
    max_damping_ns_mm: float = 0.1  # Sec. 3.7: the device stayed stable up to 0.1 Ns/mm
    port: EnergyPort = None  # type: ignore[assignment]
    dissipated_mj: float = 0.0
    alpha: float = 0.0

    def __post_init__(self) -> None:
        if self.port is None:
            self.port = EnergyPort(self.dt, +1)

    def apply(self, force_n: float, v_mm_s: float) -> float:
        out = self.port.add(force_n, v_mm_s)
        self.alpha = 0.0
        excess = self.port.excess
        if self.enabled and out > 0.0 and excess > 0.0 and abs(v_mm_s) > 1e-6:
            # a damper alpha v on the displayed force removes alpha v^2 dt from this tick's output
            self.alpha = min(min(excess, out) / (v_mm_s * v_mm_s * self.dt), self.max_damping_ns_mm)
            extra = self.alpha * v_mm_s
            self.port.e_out -= extra * v_mm_s * self.dt
            self.dissipated_mj += extra * v_mm_s * self.dt
            force_n += extra
        return force_n


@dataclass
class SlavePassivityController:
    """Decides whether the palpation reference may advance this tick."""

    dt: float = 1e-3
    enabled: bool = True
    port: EnergyPort = None  # type: ignore[assignment]
    interventions: int = 0

    def __post_init__(self) -> None:
        if self.port is None:
            self.port = EnergyPort(self.dt, -1)

    def account(self, force_n: float, v_mm_s: float) -> None:
        self.port.add(force_n, v_mm_s)

    def must_hold(self, force_n: float, advancing: bool) -> bool:
        """True when pushing further into the tissue would output energy the master has not
        put in: the reference is then held at the measured position."""
        hold = self.enabled and advancing and force_n > 0.0 and self.port.excess > 0.0
        self.interventions += int(hold)
        return hold
