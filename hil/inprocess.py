"""The lockstep loop in one process: firmware_py.controller.Firmware and
plant_sim.node.PlantNode driven frame by frame, with the harness's frames in between.

No threads and no wall clock: time is the plant's tick clock, so the same scenario gives
the same frames, byte for byte, every run. Frames travel either through a plain FIFO
("direct") or through python-can's `virtual` interface, one bus object per node on one
channel, as separate nodes on a CAN segment would see them. Every frame is recorded in bus
order (and optionally written to python-can log files)."""
from __future__ import annotations

import collections
import itertools

import can

from firmware_py.controller import STATE_FAULT
from plant_sim.node import STATUS_PERIOD_S

from . import session as session_mod
from . import wire

_channels = itertools.count()


class DirectLink:
    """Frames delivered to every other node in send order."""

    def __init__(self, names):
        self.inbox = {n: collections.deque() for n in names}

    def send(self, src, msg: can.Message):
        for n, q in self.inbox.items():
            if n != src:
                q.append(msg)

    def recv(self, name):
        q = self.inbox[name]
        return q.popleft() if q else None

    def close(self):
        pass


class VirtualLink:
    """The same, through python-can virtual buses (one per node, one channel)."""

    def __init__(self, names):
        ch = f"hil-inprocess-{next(_channels)}"
        self.bus = {n: can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
                    for n in names}

    def send(self, src, msg):
        self.bus[src].send(msg)

    def recv(self, name):
        return self.bus[name].recv(timeout=0)

    def close(self):
        for b in self.bus.values():
            b.shutdown()


class FaultyLink(DirectLink):
    """DirectLink with the firmware <-> plant path through hil.faults.BusFaults, one per
    direction, released on simulated time. The harness's own frames and the recorder's view
    stay clean: the bus log holds what each node sent. A babbling node floods the firmware."""

    def __init__(self, names, spec, clock):
        import dataclasses

        from .faults import BusFaults
        super().__init__(names)
        self.clock = clock
        self.faults = {("fw", "plant"): BusFaults(dataclasses.replace(spec, babble=None)),
                       ("plant", "fw"): BusFaults(dataclasses.replace(spec, seed=spec.seed + 1))}

    def send(self, src, msg):
        for n, q in self.inbox.items():
            if n == src:
                continue
            f = self.faults.get((src, n))
            if f is None:
                q.append(msg)
            else:
                f.offer(self.clock(), msg.arbitration_id, bytes(msg.data))

    def recv(self, name):
        t = self.clock()
        for (_, dst), f in self.faults.items():
            if dst == name:
                for arb, data in f.due(t):
                    self.inbox[name].append(can.Message(arbitration_id=arb, data=data,
                                                        is_extended_id=False, timestamp=t))
        return super().recv(name)

    def counters(self) -> dict:
        return {f"{a}_to_{b}": vars(f.count) for (a, b), f in self.faults.items()}

    def next_release(self):
        """When the next held-back (delayed) frame comes out, or None."""
        ts = [t for t in (f.next_release() for f in self.faults.values()) if t is not None]
        return min(ts) if ts else None


class NeverStarted(RuntimeError):
    """The firmware faulted before the plant ever ran a tick (a lost start on a faulty bus)."""


class InProcessRun:
    """One lockstep run. `run()` returns when the plant reports FINISHED."""

    def __init__(self, scenario, firmware, mode: str, *, link: str = "direct",
                 listeners=(), max_steps: int | None = None, faults=None, key=None):
        """faults: a hil.faults.BusFaultSpec for the firmware <-> plant path (direct link).
        key: the harness authenticates its secured frames (the firmware must have the key)."""
        from plant_sim.node import PlantNode
        self.sc = scenario
        self.fw = firmware
        self.mode = wire.MODES[mode]
        self.plant_rows = []
        self.fw_rows = []
        self.plant = PlantNode(scenario, mode="lockstep", trace=self.plant_rows.append)
        names = ("hil", "fw", "plant", "rec")
        if faults is not None and faults.active:
            self.link = FaultyLink(names, faults, self._now_s)
        else:
            self.link = (VirtualLink if link == "virtual" else DirectLink)(names)
        self.listeners = list(listeners)
        self.messages: list[can.Message] = []
        self.enc = wire.Encoder()
        self.signer = None
        if key is not None:
            from .secoc import SECURED, Signer
            self.signer = Signer(key)
            self._secured = {wire.frame_id(n) for n in SECURED}
        self.segments = list(scenario.segments)
        self.next_seg = 0
        self.free = 0
        self.in_flight = False
        self.streaming = False        # segments go only after our RESET_REF cleared the queue
        self.dt = scenario.control_period_s
        self._poll_t = 0.0
        self._wait_t = 0.0
        self.max_steps = max_steps if max_steps is not None else 50 * (scenario.n_ticks + 1000)

    def _now_s(self) -> float:
        # the plant's tick clock, plus time spent waiting for delayed frames (faults only)
        return self.plant.plant.tick * self.dt + self._wait_t

    def _emit(self, src: str, frames) -> None:
        t = self._now_s()
        for can_id, data in frames:
            msg = can.Message(arbitration_id=can_id, data=bytes(data), is_extended_id=False,
                              timestamp=t, channel="virtual")
            self._put(src, msg)

    def _put(self, src: str, msg: can.Message) -> None:
        msg.timestamp = self._now_s()   # simulated time: the log shows the control rate
        msg.channel = "virtual"
        self.messages.append(msg)
        for li in self.listeners:
            li.on_message_received(msg)
        self.link.send(src, msg)

    def _harness_send(self, msg) -> None:
        self._put("hil", msg)
        if self.signer is not None and msg.arbitration_id in self._secured:
            self._put("hil", self.signer.authenticator(self.enc, msg))

    def _deliver_all(self) -> bool:
        """Hand every pending frame to its node; True if anything moved."""
        moved = False
        while True:
            progressed = False
            m = self.link.recv("fw")
            if m is not None:
                progressed = True
                now_us = int(round(self._now_s() * 1e6))    # the plant's clock moves on
                self._emit("fw", self.fw.on_frame(m.arbitration_id, bytes(m.data), now_us))
                row = self.fw.trace_row()
                if row is not None:
                    self.fw_rows.append(row)
            m = self.link.recv("plant")
            if m is not None:
                progressed = True
                self._emit("plant", self.plant.handle(m.arbitration_id, bytes(m.data), self._now_s()))
            m = self.link.recv("hil")
            if m is not None:
                progressed = True
                self._harness_rx(m)
            while self.link.recv("rec") is not None:
                pass
            if not progressed:
                return moved
            moved = True

    def _harness_rx(self, m) -> None:
        if not self.streaming or m.arbitration_id != wire.frame_id(wire.REF_ACK):
            return
        _, sig = wire.decode(m)
        self.free = int(sig["FREE"])
        if self.in_flight and int(sig["NEXT_SEQ"]) == self.next_seg & 0xF:
            self.in_flight = False
        # top up, one segment at a time: the next goes when the last one's ack is back
        if not self.in_flight and self.free > 0 and self.next_seg < len(self.segments):
            self.in_flight = True
            for f in session_mod.segment_frames(self.enc, self.next_seg & 0xF,
                                                self.segments[self.next_seg]):
                self._harness_send(f)
            self.next_seg += 1

    def run(self) -> None:
        self._emit("plant", self.plant.start(0.0))
        self._emit("fw", self.fw.on_timer(0))
        self._deliver_all()
        self.streaming = True
        self._harness_send(self.enc.encode(wire.FW_CMD, CMD=wire.CMD_RESET_REF, MODE=self.mode))
        self._harness_send(session_mod.origin_frame(self.enc, self.sc.reference_origin()))
        self._deliver_all()           # RESET_REF's ack starts the segment stream
        self._harness_send(self.enc.encode(wire.FW_CMD, CMD=wire.CMD_ARM, MODE=self.mode))
        steps = 0
        while not self.plant.done:
            if not self._deliver_all():
                if self._wait_for_held_frame():
                    continue
                # nothing in flight: the firmware did not answer; let the plant time out,
                # and let the firmware's own timer see that time pass (stale encoders)
                # (a clock of its own: the plant stamps the next tick with the poll time, so
                # the next timeout must be measured from there, not from the tick clock)
                if self.plant.state == wire.PLANT_IDLE:
                    # the firmware's ARMED status was lost: time passes before the run too,
                    # and the firmware repeats that status (10 Hz) until the plant starts,
                    # or its stale guard trips first (armed, no tick 0: docs/safety.md)
                    if self.fw.state == STATE_FAULT:
                        raise NeverStarted(
                            "the run never started: the plant did not see the firmware armed "
                            "(its ARMED status lost on the faulty bus) before the firmware "
                            f"faulted ({self.fw.summary()})")
                    self._wait_t += STATUS_PERIOD_S
                self._poll_t = max(self._poll_t, self._now_s()) + self.plant.timeout
                self._emit("plant", self.plant.poll(self._poll_t))
                self._emit("fw", self.fw.on_timer(int(round(self._now_s() * 1e6))))
                if not self._deliver_all() and self.plant.state == wire.PLANT_IDLE:
                    raise RuntimeError(f"the firmware did not arm: {self.fw.summary()}")
            steps += 1
            if steps > self.max_steps:
                raise RuntimeError("in-process run did not finish")
        self._harness_send(self.enc.encode(wire.FW_CMD, CMD=wire.CMD_DISARM, MODE=self.mode))
        self._deliver_all()
        self.link.close()

    def _wait_for_held_frame(self) -> bool:
        """A delayed frame is on its way: let time pass until it arrives, unless the plant's
        lockstep timeout comes first (then the plant gives up on this tick, as it would)."""
        nxt = getattr(self.link, "next_release", lambda: None)()
        if nxt is None:
            return False
        if self.plant.state == wire.PLANT_RUNNING and \
                nxt >= self.plant.tick_sent_at + self.plant.timeout:
            return False
        self._wait_t += max(nxt - self._now_s(), 0.0)
        return True

    def torque_frames(self) -> list[bytes]:
        tid = wire.frame_id(wire.TORQUE_CMD)
        return [bytes(m.data) for m in self.messages if m.arbitration_id == tid]

