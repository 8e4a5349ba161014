"""The lockstep clock of an in-process run (hil.run.core.Run): the plant waits for each
tick's torque, so time is the plant's tick clock (plus, with delay faults, the time spent
waiting for a held-back frame), and the frames between two ticks all arrive before the
next one. Frames travel over a hil.bus.link Link: a plain FIFO ("direct"), python-can's
`virtual` interface (one bus object per node on one channel, as separate nodes on a CAN
segment would see them), or the FIFO with bus faults on the firmware <-> plant path.

    lockstep_run(sc, fw, "fuzzy", link="virtual").run()
"""
from __future__ import annotations

from firmware_py.controller import STATE_FAULT
from plant_sim.node import STATUS_PERIOD_S

from ..bus import wire
from ..bus.link import DirectLink, FaultyLink, VirtualLink
from .core import NODES, NeverStarted, Run  # noqa: F401 (NeverStarted: raised here)


class Lockstep:
    """The plant as the clock, waiting for each tick's torque."""

    plant_role = "lockstep"

    def __init__(self, link: str = "direct", faults=None, max_steps: int | None = None):
        """link "direct" or "virtual"; faults: a hil.bus.faults.BusFaultSpec for the firmware
        <-> plant path (then the direct FIFO carries them)."""
        self.kind, self.faults, self.max_steps = link, faults, max_steps
        self._poll_t = 0.0
        self._wait_t = 0.0
        self.r = None

    def bind(self, run: Run):
        self.r = run
        if self.max_steps is None:
            self.max_steps = 50 * (run.sc.n_ticks + 1000)
        if self.faults is not None and self.faults.active:
            return FaultyLink(NODES, self.faults, self.now_s, run.record)
        return (VirtualLink if self.kind == "virtual" else DirectLink)(NODES, self.now_s, run.record)

    # --- time ---------------------------------------------------------------------------

    def now_s(self) -> float:
        # the plant's tick clock, plus time spent waiting for delayed frames (faults only)
        return self.r.plant.plant.tick * self.r.dt + self._wait_t

    def now_us(self) -> int:
        return int(round(self.now_s() * 1e6))

    def now_ns(self) -> int:
        return int(round(self.now_s() * 1e9))

    def plant_started(self) -> None:
        pass

    # --- the loop -----------------------------------------------------------------------

    def _deliver_all(self) -> bool:
        """Hand every pending frame to its node; True if anything moved."""
        r, link = self.r, self.r.link
        moved = False
        while True:
            progressed = False
            for dst in ("fw", "plant", "hil"):
                m = link.receive(dst)
                if m is not None:
                    progressed = True
                    r.deliver(dst, m)
            if not progressed:
                return moved
            moved = True

    def run(self, r: Run) -> None:
        r.emit("plant", r.plant.start(0.0))
        r.fw_timer()
        self._deliver_all()
        r.streaming = True
        r.command(wire.CMD_RESET_REF)
        r.origin()
        self._deliver_all()           # RESET_REF's ack starts the segment stream
        r.command(wire.CMD_ARM)
        steps = 0
        while not r.plant.done:
            if not self._deliver_all():
                if self._wait_for_held_frame():
                    continue
                # nothing in flight: the firmware did not answer; let the plant time out,
                # and let the firmware's own timer see that time pass (stale encoders)
                # (a clock of its own: the plant stamps the next tick with the poll time, so
                # the next timeout must be measured from there, not from the tick clock)
                if r.plant.state == wire.PLANT_IDLE:
                    # the firmware's ARMED status was lost: time passes before the run too,
                    # and the firmware repeats that status (10 Hz) until the plant starts,
                    # or its stale guard trips first (armed, no tick 0: docs/safety.md)
                    if r.fw.state == STATE_FAULT:
                        raise NeverStarted(
                            "the run never started: the plant did not see the firmware armed "
                            "(its ARMED status lost on the faulty bus) before the firmware "
                            f"faulted ({r.fw.summary()})")
                    self._wait_t += STATUS_PERIOD_S
                self._poll_t = max(self._poll_t, self.now_s()) + r.plant.timeout
                r.emit("plant", r.plant.poll(self._poll_t))
                r.fw_timer()
                if not self._deliver_all() and r.plant.state == wire.PLANT_IDLE:
                    raise RuntimeError(f"the firmware did not arm: {r.fw.summary()}")
            steps += 1
            if steps > self.max_steps:
                raise RuntimeError("in-process run did not finish")
        r.command(wire.CMD_DISARM)
        self._deliver_all()
        r.link.close()

    def _wait_for_held_frame(self) -> bool:
        """A delayed frame is on its way: let time pass until it arrives, unless the plant's
        lockstep timeout comes first (then the plant gives up on this tick, as it would)."""
        nxt = self.r.link.next_release()
        plant = self.r.plant
        if nxt is None:
            return False
        if plant.state == wire.PLANT_RUNNING and nxt >= plant.tick_sent_at + plant.timeout:
            return False
        self._wait_t += max(nxt - self.now_s(), 0.0)
        return True

    # --- results ------------------------------------------------------------------------

    def counters(self) -> dict:
        return self.r.link.counters()

    def bus_report(self) -> dict:
        return {}


def lockstep_run(scenario, firmware, mode: str, *, link: str = "direct", listeners=(),
                 max_steps: int | None = None, faults=None, key=None) -> Run:
    """One lockstep run (see Lockstep and hil.run.core.Run)."""
    return Run(scenario, firmware, mode, Lockstep(link, faults, max_steps),
               listeners=listeners, key=key)
