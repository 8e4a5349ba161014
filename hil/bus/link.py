"""The in-process runs' CAN segment behind one interface, as python-can's BusABC is one node's
view of a bus: `send` a frame from a node, `receive` the next frame that reached a node
(None when there is none yet), on the link's `time` (seconds, the run's simulated clock).
Where a frame is held back (a delay fault, a frame still on a timed bus), `next_release`
says when the next one comes out, so that the run's clock can go there.

A frame is "on the wire" when every node can see it: the link then calls `on_wire(msg, t)`
once per frame, in bus order, which is where the run records it (the bus log, the
listeners). On an instant medium that is the send; on a timed bus (hil.bus.timing) the end
of the frame.

    DirectLink     a FIFO per node: every frame reaches every other node in send order
    VirtualLink    the same through python-can's virtual interface (one bus per node)
    FaultyLink     DirectLink with the firmware <-> plant path through hil.bus.faults.BusFaults
    InstantBus, TimedBus (hil.bus.timing)   the medium of the runs on the plant's own clock
"""
from __future__ import annotations

import abc
import collections
import itertools

import can

_channels = itertools.count()


class Link(abc.ABC):
    """Nodes by name on one segment; `clock()` is the run's time in seconds."""

    def __init__(self, names, clock, on_wire=None):
        self.names = tuple(names)
        self._clock = clock
        self._on_wire = on_wire

    def time(self) -> float:
        return self._clock()

    def on_wire(self, msg: can.Message, t: float) -> None:
        if self._on_wire is not None:
            self._on_wire(msg, t)

    @abc.abstractmethod
    def send(self, src: str, msg: can.Message) -> None:
        """Put a frame of node `src` on the segment."""

    @abc.abstractmethod
    def receive(self, name: str) -> can.Message | None:
        """The next frame that reached node `name` by now, or None."""

    def next_release(self) -> float | None:
        """When the next held-back frame comes out (seconds), or None."""
        return None

    def counters(self) -> dict:
        """What the link did to frames (faults), {} for a clean link."""
        return {}

    def close(self) -> None:
        pass


class DirectLink(Link):
    """Frames delivered to every other node in send order."""

    def __init__(self, names, clock, on_wire=None):
        super().__init__(names, clock, on_wire)
        self.inbox = {n: collections.deque() for n in self.names}

    def send(self, src, msg):
        self.on_wire(msg, self.time())
        self._deliver(src, msg)

    def _deliver(self, src, msg):
        for n, q in self.inbox.items():
            if n != src:
                q.append(msg)

    def receive(self, name):
        q = self.inbox[name]
        return q.popleft() if q else None


class VirtualLink(Link):
    """The same, through python-can virtual buses (one per node, one channel)."""

    def __init__(self, names, clock, on_wire=None):
        super().__init__(names, clock, on_wire)
        ch = f"hil-inprocess-{next(_channels)}"
        self.bus = {n: can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
                    for n in self.names}

    def send(self, src, msg):
        self.on_wire(msg, self.time())
        self.bus[src].send(msg)

    def receive(self, name):
        return self.bus[name].recv(timeout=0)

    def close(self):
        for b in self.bus.values():
            b.shutdown()


class FaultyLink(DirectLink):
    """DirectLink with the firmware <-> plant path through hil.bus.faults.BusFaults, one per
    direction, released on the link's time. The harness's own frames and the recorder's view
    stay clean: the bus log holds what each node sent. A babbling node floods the firmware."""

    def __init__(self, names, spec, clock, on_wire=None):
        import dataclasses

        from .faults import BusFaults
        super().__init__(names, clock, on_wire)
        self.faults = {("fw", "plant"): BusFaults(dataclasses.replace(spec, babble=None)),
                       ("plant", "fw"): BusFaults(dataclasses.replace(spec, seed=spec.seed + 1))}

    def _deliver(self, src, msg):
        for n, q in self.inbox.items():
            if n == src:
                continue
            f = self.faults.get((src, n))
            if f is None:
                q.append(msg)
            else:
                f.offer(self.time(), msg.arbitration_id, bytes(msg.data))

    def receive(self, name):
        t = self.time()
        for (_, dst), f in self.faults.items():
            if dst == name:
                for arb, data in f.due(t):
                    self.inbox[name].append(can.Message(arbitration_id=arb, data=data,
                                                        is_extended_id=False, timestamp=t))
        return super().receive(name)

    def counters(self) -> dict:
        return {f"{a}_to_{b}": vars(f.count) for (a, b), f in self.faults.items()}

    def next_release(self):
        ts = [t for t in (f.next_release() for f in self.faults.values()) if t is not None]
        return min(ts) if ts else None
