"""The link between the operator's site and the patient's: datagrams with sequence numbers
and timestamps, and the network's delay, jitter and loss injected at the sender.

Najafi 2009 (Sec. 4.2) ran UDP between the two computers at 1 kHz, with round trips under
1 ms on the campus network, and left delays open. Here a `LinkImpairment` delays each
datagram by half the round trip plus a uniform jitter, and drops it with probability
`loss`; datagrams may therefore arrive late or out of order. Receivers keep only the
newest sequence number (an older one is stale and dropped) and note the arrival time, so the
slave can hold the wrist when commands stop coming.

Two transports carry the same bytes: `SimLink` on a simulated clock (a headless run goes
faster than real time) and `UdpEndpoint`, a real socket on 127.0.0.1 (port 0 = ephemeral).
"""

from __future__ import annotations

import heapq
import math
import socket
import struct
from dataclasses import dataclass, field

import numpy as np

MAGIC = 0x54454C45  # "TELE"
COMMAND, FEEDBACK, BYE = 1, 2, 3
_HEADER = struct.Struct("!IBIdH")  # magic, kind, seq, t_send, n values
MAX_VALUES = 32


@dataclass(frozen=True)
class Packet:
    kind: int
    seq: int
    t_send: float
    values: tuple[float, ...]

    def encode(self) -> bytes:
        n = len(self.values)
        if n > MAX_VALUES:
            raise ValueError(f"a packet carries at most {MAX_VALUES} values")
        return _HEADER.pack(MAGIC, self.kind, self.seq, self.t_send, n) + struct.pack(f"!{n}d", *self.values)

    @staticmethod
    def decode(data: bytes) -> "Packet | None":
        """None for anything that is not one of our datagrams (never raises on the wire)."""
        if len(data) < _HEADER.size:
            return None
        magic, kind, seq, t_send, n = _HEADER.unpack_from(data)
        if magic != MAGIC or n > MAX_VALUES or len(data) != _HEADER.size + 8 * n:
            return None
        values = struct.unpack_from(f"!{n}d", data, _HEADER.size)
        return Packet(kind, seq, t_send, values)


@dataclass
class LinkImpairment:
    """One direction of the network: `delay_s` (one way), uniform jitter in [0, jitter_s],
    loss probability. Build both directions from a round trip with `from_round_trip`."""

    delay_s: float = 0.0
    jitter_s: float = 0.0
    loss: float = 0.0
    seed: int = 0
    _rng: np.random.Generator = field(init=False, repr=False)

    def __post_init__(self) -> None:
        for name in ("delay_s", "jitter_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0 <= v <= 5.0):
                raise ValueError(f"{name} = {v!r}: a delay must be between 0 and 5 s")
        if not (math.isfinite(self.loss) and 0 <= self.loss < 1):
            raise ValueError(f"loss = {self.loss!r}: a packet-loss probability must be in [0, 1)")
        self._rng = np.random.default_rng(self.seed)

    @staticmethod
    def from_round_trip(delay_ms: float, jitter_ms: float = 0.0, loss: float = 0.0, seed: int = 0):
        """(master->slave, slave->master) impairments for a round trip of `delay_ms`."""
        for name, v in (("delay-ms", delay_ms), ("jitter-ms", jitter_ms)):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and 0 <= v <= 5000):
                raise ValueError(f"--{name} {v!r}: give a round-trip time in ms between 0 and 5000")
        half = delay_ms / 2000.0
        j = jitter_ms / 2000.0
        return (LinkImpairment(half, j, loss, seed), LinkImpairment(half, j, loss, seed + 1))

    def schedule(self, t: float) -> float | None:
        """Delivery time of a datagram sent at `t`, or None if the network drops it."""
        if self.loss > 0 and self._rng.random() < self.loss:
            return None
        jitter = self.jitter_s * self._rng.random() if self.jitter_s > 0 else 0.0
        return t + self.delay_s + jitter


class Receiver:
    """Keeps the newest datagram of each kind; counts stale (out-of-order) ones."""

    def __init__(self) -> None:
        self.last_seq: dict[int, int] = {}
        self.latest: dict[int, Packet] = {}
        self.t_arrival: dict[int, float] = {}
        self.stale = 0
        self.ages: list[float] = []  # arrival - send time of each datagram (one clock on loopback)

    @property
    def received(self) -> int:
        return len(self.ages)

    @property
    def mean_age_s(self) -> float:
        return float(np.mean(self.ages)) if self.ages else 0.0

    @property
    def median_age_s(self) -> float:
        # a loop that stalls and catches up gives a run of old datagrams; the median ignores it
        return float(np.median(self.ages)) if self.ages else 0.0

    @property
    def age_max(self) -> float:
        return max(self.ages, default=0.0)

    def accept(self, p: Packet, t_arrival: float) -> bool:
        self.ages.append(t_arrival - p.t_send)
        if p.seq <= self.last_seq.get(p.kind, -1):
            self.stale += 1
            return False
        self.last_seq[p.kind] = p.seq
        self.latest[p.kind] = p
        self.t_arrival[p.kind] = t_arrival
        return True


class SimLink:
    """Both directions on a simulated clock. Endpoint 0 is the master, 1 the slave."""

    def __init__(self, to_slave: LinkImpairment, to_master: LinkImpairment) -> None:
        self._imp = (to_slave, to_master)
        self._queues: tuple[list, list] = ([], [])  # heaps of (t_deliver, n, bytes), per destination
        self._n = 0
        self.sent = [0, 0]
        self.dropped = [0, 0]

    def set_impairment(self, to_slave: LinkImpairment, to_master: LinkImpairment) -> None:
        """New network conditions; datagrams in flight keep their schedule."""
        self._imp = (to_slave, to_master)

    def send(self, src: int, packet: Packet, t: float) -> None:
        dst = 1 - src
        self.sent[src] += 1
        t_deliver = self._imp[src].schedule(t)
        if t_deliver is None:
            self.dropped[src] += 1
            return
        self._n += 1
        heapq.heappush(self._queues[dst], (t_deliver, self._n, packet.encode()))

    def receive(self, dst: int, t: float) -> list[Packet]:
        q = self._queues[dst]
        out = []
        while q and q[0][0] <= t:
            out.append(Packet.decode(heapq.heappop(q)[2]))
        return [p for p in out if p is not None]


class UdpEndpoint:
    """A UDP socket on loopback; impairment applied on the sending side (datagrams wait in
    a local queue until their delivery time, then go out through the socket)."""

    def __init__(self, impairment: LinkImpairment | None = None, host: str = "127.0.0.1") -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, 0))
        self.sock.setblocking(False)
        self.impairment = impairment or LinkImpairment()
        self.peer: tuple[str, int] | None = None
        self._pending: list = []
        self._n = 0
        self.sent = 0
        self.dropped = 0

    @property
    def port(self) -> int:
        return self.sock.getsockname()[1]

    def connect(self, port: int, host: str = "127.0.0.1") -> None:
        self.peer = (host, int(port))

    def send(self, packet: Packet, t: float) -> None:
        self.sent += 1
        t_deliver = self.impairment.schedule(t)
        if t_deliver is None:
            self.dropped += 1
            return
        self._n += 1
        heapq.heappush(self._pending, (t_deliver, self._n, packet.encode()))
        self.flush(t)

    def flush(self, t: float) -> None:
        if self.peer is None:
            raise RuntimeError("UdpEndpoint.connect(port) before sending")
        while self._pending and self._pending[0][0] <= t:
            data = heapq.heappop(self._pending)[2]
            try:
                self.sock.sendto(data, self.peer)
            except (BlockingIOError, ConnectionRefusedError):
                pass  # a full buffer or a peer not up yet: the datagram is lost, as on a network

    def receive(self) -> list[Packet]:
        out = []
        while True:
            try:
                data, _ = self.sock.recvfrom(2048)
            except (BlockingIOError, ConnectionRefusedError):
                break
            p = Packet.decode(data)
            if p is not None:
                out.append(p)
        return out

    def close(self) -> None:
        self.sock.close()
