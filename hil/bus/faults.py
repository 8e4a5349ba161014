"""Bus-level fault injection: what a real CAN segment does to frames between two nodes.

One `BusFaults` instance sits on the path between firmware and plant (the `hil gateway`
forwarding vcan0 <-> vcan1, or the in-process lockstep runner) and decides, per frame, what
arrives and when. Seeded, so a faulty run is as reproducible as a clean one.

The faults (scenario `[faults]` fields, or `hil run --fault NAME=VALUE`) and their ranges are
specfmt.bus_faults'. A babble (ID:HZ[:T0]) acts in the runs with the plant on its own clock
(hil.run.clocked); with a bus bitrate it takes bus time and wins arbitration against every
higher id.
Faults that belong to a node (encoder jump, pose outliers, torque-limit drop, a killed
fw-node or plant-sim) are scenario fields of the plant and the runner; see docs/safety.md.
"""
from __future__ import annotations

import dataclasses
import heapq
import random

from specfmt.bus_faults import BUS_FAULTS, BusFaultError, BusFaultSpec  # noqa: F401 (re-exported)
from specfmt.bus_faults import parse as _parse

from ..errors import UserError


def parse_bus_faults(items: dict, seed: int = 0) -> BusFaultSpec:
    """From a scenario [faults] table or parsed --fault NAME=VALUE pairs (specfmt.bus_faults,
    a bad value as a UserError)."""
    try:
        return _parse(items, seed=seed)
    except BusFaultError as exc:
        raise UserError(str(exc)) from None


def check_names(items: dict, others: tuple = (), hint: str = "") -> None:
    """An unknown fault name is a user error before anything starts (a typo, not a fault
    silently left out)."""
    unknown = set(items) - set(BUS_FAULTS) - {"seed"} - set(others)
    if unknown:
        raise UserError(f"unknown fault {sorted(unknown)[0]!r} (bus faults: "
                        f"{', '.join(BUS_FAULTS)}, seed{hint})")


def parse_fault_args(args: list[str]) -> dict:
    """`--fault drop=0.01 --fault silence=3:0.2` -> {"drop": "0.01", "silence": "3:0.2"}."""
    out = {}
    for a in args or []:
        name, sep, val = a.partition("=")
        if not sep or not name:
            raise UserError(f"--fault {a!r}: expected NAME=VALUE (names: {', '.join(BUS_FAULTS)}, "
                            "or a plant/runner fault, see docs/safety.md)")
        out[name.strip()] = val.strip()
    return out


@dataclasses.dataclass
class FaultCounters:
    passed: int = 0
    dropped: int = 0
    delayed: int = 0
    duplicated: int = 0
    reordered: int = 0
    corrupted: int = 0
    silenced: int = 0
    babbled: int = 0


class BusFaults:
    """Decides the fate of each frame; frames come out of `due(t)` at their release time."""

    def __init__(self, spec: BusFaultSpec):
        self.spec = spec
        self.rng = random.Random(spec.seed)
        self.count = FaultCounters()
        self._queue: list = []          # (release_s, order, arb_id, data)
        self._order = 0
        self._held: dict[int, tuple] = {}   # per id: a frame waiting to be overtaken
        self._babble_t = spec.babble_from_s

    def _push(self, t: float, arb_id: int, data: bytes) -> None:
        heapq.heappush(self._queue, (t, self._order, arb_id, data))
        self._order += 1

    def offer(self, t: float, arb_id: int, data: bytes) -> None:
        """A node sent (arb_id, data) at time t (s)."""
        s = self.spec
        if s.silence and s.silence[0] <= t < s.silence[0] + s.silence[1]:
            self.count.silenced += 1
            return
        targeted = s.ids is None or arb_id in s.ids
        if not targeted:
            self.count.passed += 1
            self._push(t, arb_id, data)
            return
        if s.drop and self.rng.random() < s.drop:
            self.count.dropped += 1
            return
        if s.corrupt and data and self.rng.random() < s.corrupt:
            bit = self.rng.randrange(len(data) * 8)
            buf = bytearray(data)
            buf[bit // 8] ^= 1 << (bit % 8)
            data = bytes(buf)
            self.count.corrupted += 1
        release = t + s.delay_ms / 1000.0
        if s.delay_ms:
            self.count.delayed += 1
        held = self._held.pop(arb_id, None)
        if held is None and s.reorder and self.rng.random() < s.reorder:
            self._held[arb_id] = (release, data)
            self.count.reordered += 1
            return
        self.count.passed += 1
        self._push(release, arb_id, data)
        if held is not None:
            self._push(release, arb_id, held[1])   # the held frame now arrives after this one
        if s.dup and self.rng.random() < s.dup:
            self.count.duplicated += 1
            self._push(release, arb_id, data)

    def due(self, t: float) -> list[tuple[int, bytes]]:
        """Frames whose release time has come by t, in release order; babble included."""
        out = []
        s = self.spec
        if s.babble:
            bid, hz = s.babble
            if hz > 0:
                period = 1.0 / hz
                while self._babble_t <= t:
                    in_silence = s.silence and s.silence[0] <= self._babble_t < s.silence[0] + s.silence[1]
                    if not in_silence:
                        self._push(self._babble_t, bid, bytes(self.rng.randrange(256) for _ in range(8)))
                        self.count.babbled += 1
                    self._babble_t += period
        while self._queue and self._queue[0][0] <= t:
            _, _, arb_id, data = heapq.heappop(self._queue)
            out.append((arb_id, data))
        return out

    def next_release(self) -> float | None:
        return self._queue[0][0] if self._queue else None
