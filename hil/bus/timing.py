"""A CAN segment with bit time and arbitration, for the in-process runs (hil.run.clocked).

    frame_bits(0x110, data)        # bits on the wire of one classic data frame, exact
    bus = TimedBus(1_000_000)      # or InstantBus(): today's delivery at the send instant
    bus.queue(src, msg, t_ns)      # a node hands a frame to its controller
    bus.start(t_ns)                # bus idle at t_ns: the winner of arbitration, if any
    bus.next_ns()                  # when the frame on the bus completes (None: idle)
    bus.complete(t_ns)             # that frame, with its start and end; the bus is idle

Both are hil.bus.link.Links: built with the nodes' names and the run's clock in ns, `send`
queues a frame at the clock's time and `receive` gives each node but the sender the frames
completed on the bus (the run drives arbitration with start/complete, the steps a medium
with bit time has beyond the Link).

Frame length: SOF, the identifier field, control field, data and the 15-bit CRC (computed
from the frame's own bits) are stuffed (a complement bit after five equal bits, the stuff
bit counting towards the next run), then the CRC delimiter, ACK slot, ACK delimiter, 7 EOF
bits and the 3-bit intermission: 47 + 8 n bits plus stuff bits for an 11-bit id. This is
the count can-utils' canframelen.c gives in its exact mode (`canbusload -e`).

Timing: a frame occupies the bus from its SOF for frame_bits bit times; receivers have it
at the end of its EOF (before the intermission), which is the timestamp the recorder
gives it. When the bus goes idle, every pending frame competes and the lowest id wins
(same id: the one queued first); a frame queued while another is on the bus waits for the
end of that frame's intermission."""
from __future__ import annotations

import collections
import heapq

from .link import Link

_CRC15_POLY = 0x4599
IFS_BITS = 3


def _crc15(bits) -> int:
    crc = 0
    for b in bits:
        top = (crc >> 14) & 1
        crc = (crc << 1) & 0x7FFF
        if top ^ b:
            crc ^= _CRC15_POLY
    return crc


def _field(value: int, width: int) -> list[int]:
    return [(value >> (width - 1 - i)) & 1 for i in range(width)]


def stuffed_region(arb_id: int, data: bytes, extended: bool = False,
                   remote: bool = False, dlc: int | None = None) -> list[int]:
    """The bits from SOF to the end of the CRC sequence, unstuffed."""
    n = len(data) if dlc is None else dlc
    if not 0 <= n <= 8:
        raise ValueError(f"classic CAN DLC must be 0..8, got {n}")
    rtr = 1 if remote else 0
    if extended:
        bits = [0] + _field(arb_id >> 18, 11) + [1, 1] + _field(arb_id & 0x3FFFF, 18) \
            + [rtr, 0, 0] + _field(n, 4)
    else:
        bits = [0] + _field(arb_id, 11) + [rtr, 0, 0] + _field(n, 4)
    if not remote:
        for byte in bytes(data)[:n]:
            bits += _field(byte, 8)
    return bits + _field(_crc15(bits), 15)


def stuff_bits(bits) -> int:
    """How many stuff bits a transmitter inserts into `bits` (the stuff bit starts the
    next run)."""
    return _stuff_state(bits)[0]


def _stuff_state(bits, last=None, run=0) -> tuple[int, int | None, int]:
    """stuff_bits from a given state (the last bit and the length of its run): (stuff bits,
    last, run) after `bits`."""
    n = 0
    for b in bits:
        if b == last:
            run += 1
        else:
            run, last = 1, b
        if run == 5:
            n += 1
            run, last = 1, 1 - b
    return n, last, run


def _tables():
    """CRC-15 a byte at a time, and stuffing a byte at a time from each of the 9 states
    (none yet, or bit 0/1 in a run of 1..4): index 1 + 4 * last + run - 1."""
    crc = tuple(_crc15(_field(byte, 8)) for byte in range(256))
    states = [(None, 0)] + [(last, run) for last in (0, 1) for run in (1, 2, 3, 4)]
    index = {st: i for i, st in enumerate(states)}
    stuff = []
    for last, run in states:
        row = []
        for byte in range(256):
            n, l2, r2 = _stuff_state(_field(byte, 8), last, run)
            row.append((n, index[(l2, r2)]))
        stuff.append(tuple(row))
    return crc, tuple(stuff), index


_CRC15_TABLE, _STUFF_TABLE, _STUFF_INDEX = _tables()


def frame_bits(arb_id: int, data: bytes = b"", extended: bool = False,
               remote: bool = False, dlc: int | None = None) -> int:
    """Bits on the wire of one classic CAN frame, intermission included, exact stuffing:
    len(stuffed_region) + stuff_bits(stuffed_region) + 13, a byte at a time (a log of a
    30 s run has ~75000 frames): the CRC-15 over the region padded in front with zeros
    (which leave a zero register as it is), the stuff bits by a table of (stuff bits, next
    state) per run state and byte, after the region's first width % 8 bits one by one."""
    n = len(data) if dlc is None else dlc
    if not 0 <= n <= 8:
        raise ValueError(f"classic CAN DLC must be 0..8, got {n}")
    rtr = 1 if remote else 0
    if extended:
        bits = ((((arb_id >> 18) << 2 | 3) << 18 | (arb_id & 0x3FFFF)) << 3 | rtr << 2) << 4 | n
        width = 39
    else:
        bits = (arb_id << 3 | rtr << 2) << 4 | n
        width = 19
    if not remote:
        bits = bits << 8 * n | int.from_bytes(bytes(data)[:n], "big")
        width += 8 * n
    crc, t = 0, _CRC15_TABLE
    for byte in bits.to_bytes((width + 7) // 8, "big"):
        crc = ((crc << 8) & 0x7FFF) ^ t[((crc >> 7) ^ byte) & 0xFF]
    bits, width = bits << 15 | crc, width + 15
    lead = width % 8
    stuff, last, run = _stuff_state([(bits >> (width - 1 - i)) & 1 for i in range(lead)])
    state, table = _STUFF_INDEX[(last, run)], _STUFF_TABLE
    for byte in (bits & ((1 << (width - lead)) - 1)).to_bytes((width - lead) // 8, "big"):
        k, state = table[state][byte]
        stuff += k
    return width + stuff + 3 + 7 + IFS_BITS


def message_bits(msg) -> int:
    return frame_bits(msg.arbitration_id, bytes(msg.data), bool(msg.is_extended_id),
                      bool(msg.is_remote_frame), msg.dlc)


class _Medium(Link):
    """What the two buses share as Links: send at the clock's time, a receive queue per
    node, filled as each frame completes (by every node but its sender)."""

    def __init__(self, names=(), clock_ns=None, on_wire=None):
        super().__init__(names, lambda: clock_ns() / 1e9, on_wire)
        self._clock_ns = clock_ns
        self.inbox = {n: collections.deque() for n in self.names}

    def send(self, src, msg) -> None:
        self.queue(src, msg, self._clock_ns())

    def receive(self, name):
        q = self.inbox[name]
        return q.popleft() if q else None

    def next_release(self):
        ns = self.next_ns()
        return None if ns is None else ns / 1e9

    def _received(self, src, msg, rx_ns: int) -> None:
        self.on_wire(msg, rx_ns / 1e9)
        for n, q in self.inbox.items():
            if n != src:
                q.append(msg)


class InstantBus(_Medium):
    """No bit time: a frame is on the bus, and received, at the instant it is queued; frames
    go in the order they were queued (the in-process runs without a bitrate)."""

    bitrate = None

    def __init__(self, names=(), clock_ns=None, on_wire=None):
        super().__init__(names, clock_ns, on_wire)
        self._q = []
        self._current = None

    def queue(self, src: str, msg, t_ns: int) -> None:
        self._q.append((src, msg, t_ns))

    def pending(self) -> int:
        return len(self._q)

    def pending_from(self, src: str) -> int:
        return sum(1 for q in self._q if q[0] == src) + (
            self._current is not None and self._current[0] == src)

    def start(self, t_ns: int) -> bool:
        if self._current is not None or not self._q:
            return False
        self._current = self._q.pop(0)
        return True

    def next_ns(self):
        return None if self._current is None else self._current[2]

    def busy(self) -> bool:
        return self._current is not None

    def complete(self, t_ns: int):
        src, msg, _ = self._current
        self._current = None
        self._received(src, msg, t_ns)
        return src, msg, t_ns, t_ns

    def report(self, duration_ns: int) -> dict:
        return {}


class TimedBus(_Medium):
    """One segment at `bitrate` bit/s with arbitration by lowest id. Counts what a real bus
    analyser would: busy time, the bits offered, the longest queue and the longest wait
    per id."""

    def __init__(self, bitrate: float, names=(), clock_ns=None, on_wire=None):
        super().__init__(names, clock_ns, on_wire)
        if not bitrate > 0:
            raise ValueError("bitrate must be > 0")
        self.bitrate = float(bitrate)
        self._pending: list = []        # heap of (arb_id, order, src, msg, queued_ns, bits)
        self._order = 0
        self._current = None            # (src, msg, start_ns, rx_ns, free_ns)
        self.free_ns = 0
        self.busy_ns = 0
        self.offered_bits = 0
        self.sent = 0
        self.max_pending = 0
        self.max_wait_ns: dict[int, int] = {}

    def _ns(self, bits: int) -> int:
        return round(bits * 1e9 / self.bitrate)

    def queue(self, src: str, msg, t_ns: int) -> None:
        bits = message_bits(msg)
        self.offered_bits += bits
        heapq.heappush(self._pending, (msg.arbitration_id, self._order, src, msg, t_ns, bits))
        self._order += 1
        self.max_pending = max(self.max_pending, len(self._pending))

    def pending(self) -> int:
        return len(self._pending)

    def pending_from(self, src: str) -> int:
        """Frames of `src` not yet received (queued or on the bus)."""
        return sum(1 for p in self._pending if p[2] == src) + (
            self._current is not None and self._current[0] == src)

    def start(self, t_ns: int) -> bool:
        """At t_ns with the bus idle (after free_ns): arbitration among the pending frames."""
        if self._current is not None or not self._pending or t_ns < self.free_ns:
            return False
        arb, _, src, msg, queued, bits = heapq.heappop(self._pending)
        rx = t_ns + self._ns(bits - IFS_BITS)
        free = t_ns + self._ns(bits)
        self._current = (src, msg, t_ns, rx, free)
        self.busy_ns += free - t_ns
        self.sent += 1
        wait = t_ns - queued
        if wait > self.max_wait_ns.get(arb, -1):
            self.max_wait_ns[arb] = wait
        return True

    def next_ns(self):
        """When the frame on the bus is received, or, after that, when the bus is free."""
        if self._current is not None:
            return self._current[3]
        if self._pending and self.free_ns:
            return self.free_ns
        return None

    def busy(self) -> bool:
        return self._current is not None

    def complete(self, t_ns: int):
        """The frame on the bus is received: (src, msg, start_ns, rx_ns)."""
        src, msg, start, rx, free = self._current
        self._current = None
        self.free_ns = free
        self._received(src, msg, rx)
        return src, msg, start, rx

    def report(self, duration_ns: int) -> dict:
        """busy_fraction: time on the bus / duration; offered_load: bits queued / capacity
        (above 1 the bus cannot carry what the nodes send, and the queues grow)."""
        from . import wire
        duration_ns = max(duration_ns, self.free_ns,
                          self._current[4] if self._current is not None else 0)
        cap = duration_ns * 1e-9 * self.bitrate
        return {
            "bitrate": self.bitrate,
            "busy_fraction": self.busy_ns / duration_ns if duration_ns else None,
            "offered_load": self.offered_bits / cap if cap else None,
            "frames_sent": self.sent,
            "still_queued": len(self._pending),
            "max_queue": self.max_pending,
            "max_wait_us": {(wire.frame_name(a) or f"0x{a:X}"): w / 1e3
                            for a, w in sorted(self.max_wait_ns.items())},
            "overloaded": bool(cap and self.offered_bits > cap) or len(self._pending) > 0,
        }
