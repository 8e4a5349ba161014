"""The in-process run with the plant on its own clock: late frames are late.

In lockstep (hil.run.inprocess.Lockstep) the plant waits for each tick's torque, so a
delayed frame only stretches time. Here the plant ticks every control period whatever
arrived (plant_sim's real-time role, on a simulated clock): tick k sends its sensor frames
at t0 + k dt, and at t0 + (k+1) dt integrates with the newest valid TORQUE_CMD that reached
it during the period. A tick whose own command (ECHO = its counter) did not arrive by then
is a deadline miss; the drive then applies the last command it got, or zero once its
watchdog tripped. The firmware gets each frame when it arrives and runs its timer work
every POLL_MS, as fw-node does, on the same clock.

Frames go over hil.bus.timing: a TimedBus (bit time, arbitration by lowest id) with a
bitrate, else an InstantBus (received when sent). Bus faults (hil.bus.faults) act on the
firmware <-> plant deliveries from the plant's tick 0 on (their times are on its tick
clock): a delayed frame reaches its peer late without being sent twice, and a babbling node
is a node on the bus (with a bitrate it takes bus time and wins arbitration by its id).
No wall clock anywhere: the same scenario gives the same frames every run. Time is kept in
integer nanoseconds. The plant integrates a whole period with one torque (zero-order hold),
the newest command that arrived during it, as plant_sim's real-time role does: a command
drives the period in which it arrives, floor(round trip / dt) periods after the one it was
computed for (up to a period earlier than its arrival, never later). The plant's tick at
t0 + (k+1) dt comes before any frame that arrives at that very instant, so a round trip of
a whole period is a miss; with no delay and no bitrate the torque of tick k arrives at
t0 + k dt and drives period k, as in lockstep (the same torque bytes)."""
from __future__ import annotations

import dataclasses
import heapq
import random

import can

from ..bus import timing, wire
from .core import NODES, Run

POLL_NS = 2_000_000          # fw-node's timer work: every 2 ms at most (firmware_py.busio)


class PlantClock:
    """The plant on its own clock, the run's events in integer ns. bitrate None: instant
    delivery (hil.bus.timing.InstantBus), else a TimedBus of that many bit/s."""

    plant_role = "realtime"

    def __init__(self, bitrate: float | None = None, faults=None, max_events: int | None = None):
        self.bitrate, self.faults, self.max_events = bitrate, faults, max_events
        self.now_ns_ = 0
        self._arrivals: list = []          # heap of (ns, order, dst, arb_id, data)
        self._order = 0
        self._fw_timer_ns = 0
        self.path_faults = {}
        self.babble = None
        faults = self.faults
        if faults is not None and faults.active:
            from ..bus.faults import BusFaults
            clean = dataclasses.replace(faults, babble=None)
            self.path_faults = {("fw", "plant"): BusFaults(clean),
                                ("plant", "fw"): BusFaults(dataclasses.replace(clean, seed=faults.seed + 1))}
            if faults.babble and faults.babble[1] > 0:
                bid, hz = faults.babble
                self.babble = {"id": bid, "period_ns": round(1e9 / hz),
                               "from_s": faults.babble_from_s, "next_ns": None,
                               "rng": random.Random(faults.seed + 2), "sent": 0,
                               "overflow": 0, "waiting": False, "owed": 0}
        self.r = None

    def bind(self, run: Run):
        self.r = run
        if self.max_events is None:
            self.max_events = 200 * (run.sc.n_ticks + 1000)
        if self.bitrate:
            return timing.TimedBus(self.bitrate, NODES, self.now_ns, run.record)
        return timing.InstantBus(NODES, self.now_ns, run.record)

    # --- time ---------------------------------------------------------------------------

    def now_ns(self) -> int:
        return self.now_ns_

    def now_s(self) -> float:
        return self.now_ns_ / 1e9

    def now_us(self) -> int:
        return self.now_ns_ // 1000

    def _tick_clock(self) -> float:
        """The plant's tick clock (s since tick 0), on which fault times are given."""
        return (self.now_ns_ - self.r.run_start_ns) / 1e9

    def plant_started(self) -> None:
        b = self.babble
        if b is not None:
            b["next_ns"] = self.r.run_start_ns + round(b["from_s"] * 1e9)

    # --- frames -------------------------------------------------------------------------

    def _on_bus(self, src, rx_ns) -> None:
        """A frame was received by every node at rx_ns (and recorded, hil.bus.timing): hand
        it on, through the path's faults from the plant's tick 0 on."""
        for dst in NODES:
            msg = self.r.link.receive(dst)
            if msg is None:
                continue
            arb, data = msg.arbitration_id, bytes(msg.data)
            f = self.path_faults.get((src, dst))
            if f is not None and self.r.run_start_ns is not None:
                f.offer(self._tick_clock(), arb, data)
            else:
                self._arrive(rx_ns, dst, arb, data)

    def _arrive(self, ns: int, dst: str, arb: int, data: bytes) -> None:
        heapq.heappush(self._arrivals, (ns, self._order, dst, arb, data))
        self._order += 1

    def _release_faulty(self) -> None:
        if self.r.run_start_ns is None:
            return
        t = self._tick_clock() + 0.5e-9     # times are whole ns: a release at now is due now
        for (_, dst), f in self.path_faults.items():
            for arb, data in f.due(t):
                self._arrive(self.now_ns_, dst, arb, data)

    def _next_fault_ns(self):
        if self.r.run_start_ns is None:
            return None
        ts = [f.next_release() for f in self.path_faults.values()]
        ts = [t for t in ts if t is not None]
        return self.r.run_start_ns + round(min(ts) * 1e9) if ts else None

    def _dispatch(self, dst: str, arb: int, data: bytes) -> None:
        if dst == "fw":
            self.r.to_fw(arb, data)
        elif dst == "plant":
            self.r.to_plant(arb, data)
        else:
            self.r.to_harness(can.Message(arbitration_id=arb, data=data, is_extended_id=False))

    def _babble_due(self) -> None:
        """The babbler: a frame every period from babble_from_s on; with a bitrate it has one
        mailbox, so a frame whose turn came while the last one still waits for the bus goes
        as soon as that one is sent (back to back at a rate the bus cannot carry), and any
        further one is lost (counted)."""
        b, bus = self.babble, self.r.link
        if b is None or b["next_ns"] is None:
            return
        while b["next_ns"] <= self.now_ns_:
            if self.r.plant.state == wire.PLANT_RUNNING and not self._silenced():
                if b["owed"] and bus.bitrate:
                    b["overflow"] += 1
                else:
                    b["owed"] += 1
            b["next_ns"] += b["period_ns"]
        if b["owed"] and not (b["waiting"] and bus.bitrate):
            b["owed"] -= 1
            data = bytes(b["rng"].randrange(256) for _ in range(8))
            msg = can.Message(arbitration_id=b["id"], data=data, is_extended_id=False,
                              channel="virtual")
            bus.send("babbler", msg)
            b["sent"] += 1
            b["waiting"] = True

    def _silenced(self) -> bool:
        f = next(iter(self.path_faults.values()), None)
        s = f.spec.silence if f is not None else None
        t = self._tick_clock()
        return bool(s) and s[0] <= t < s[0] + s[1]

    # --- the loop -----------------------------------------------------------------------

    def _settle(self) -> None:
        """Everything that happens at now_ns: the plant's tick, arrivals, the firmware's
        timer, then (the bus idle) the start of the next frame, until nothing is left."""
        r, bus = self.r, self.r.link
        while True:
            moved = False
            if self._plant_due():     # first: a frame arriving at the tick is late for it
                deadline = r.plant.next_deadline(self.now_s())
                r.emit("plant", r.plant.poll(max(deadline, self.now_s())))
                moved = True
            self._release_faulty()
            while self._arrivals and self._arrivals[0][0] <= self.now_ns_:
                _, _, dst, arb, data = heapq.heappop(self._arrivals)
                self._dispatch(dst, arb, data)
                moved = True
            if self._fw_timer_ns <= self.now_ns_:
                r.fw_timer()
                self._fw_timer_ns = self.now_ns_ + POLL_NS
                moved = True
            self._babble_due()
            if bus.next_ns() is not None and bus.next_ns() <= self.now_ns_ and bus.busy():
                src, _, _, rx = bus.complete(self.now_ns_)
                if src == "babbler":
                    self.babble["waiting"] = False
                self._on_bus(src, rx)
                moved = True
            if not bus.busy() and bus.start(self.now_ns_):
                moved = True
            if not moved:
                return

    def _plant_due(self) -> bool:
        d = self.r.plant.next_deadline(self.now_s())
        return round(d * 1e9) <= self.now_ns_

    def _next_ns(self) -> int:
        cands = [round(self.r.plant.next_deadline(self.now_s()) * 1e9), self._fw_timer_ns]
        if self._arrivals:
            cands.append(self._arrivals[0][0])
        b = self.r.link.next_ns()
        if b is not None:
            cands.append(b)
        f = self._next_fault_ns()
        if f is not None:
            cands.append(f)
        if self.babble is not None and self.babble["next_ns"] is not None:
            cands.append(self.babble["next_ns"])
        return max(self.now_ns_ + 1, min(cands))

    def _run_until(self, done, what: str) -> None:
        for _ in range(self.max_events):
            if done():
                return
            self.now_ns_ = self._next_ns()
            self._settle()
        raise RuntimeError(f"in-process run did not {what}")

    def run(self, r: Run) -> None:
        r.emit("plant", r.plant.start(0.0))
        self._settle()
        r.streaming = True
        r.command(wire.CMD_RESET_REF)
        r.origin()
        # arm once the first segments are queued (the harness's top-up is one at a time)
        # and every harness frame is through: with arbitration REF_ORIGIN (0x220) loses to
        # the segments and REF_ACK, and an ARM (0x010) sent meanwhile would overtake it
        self._run_until(lambda: r.next_seg > 0 and not r.in_flight
                        and (r.free == 0 or r.next_seg == len(r.segments))
                        and not r.link.pending_from("hil"),
                        "queue the reference")
        r.command(wire.CMD_ARM)
        self._run_until(lambda: r.plant.done, "finish")
        r.command(wire.CMD_DISARM)
        end = self.now_ns_ + 5_000_000
        self._run_until(lambda: self.now_ns_ >= end, "disarm")

    # --- results ------------------------------------------------------------------------

    def counters(self) -> dict:
        out = {f"{a}_to_{b}": vars(f.count) for (a, b), f in self.path_faults.items()}
        if self.babble is not None:
            out["babbler"] = {"sent": self.babble["sent"], "mailbox_full": self.babble["overflow"]}
        return out

    def bus_report(self) -> dict:
        """Over the whole run, from the first frame to the last."""
        bus = self.r.link
        return bus.report(max(self.now_ns_, 1)) if bus.bitrate else {}


def clocked_run(scenario, firmware, mode: str, *, bitrate: float | None = None, listeners=(),
                faults=None, max_events: int | None = None) -> Run:
    """One run with the plant on its own clock (see PlantClock and hil.run.core.Run)."""
    return Run(scenario, firmware, mode, PlantClock(bitrate, faults, max_events),
               listeners=listeners)
