"""One in-process run: firmware_py's (or firmware_c's) core and plant_sim's PlantNode driven
frame by frame over a hil.bus.link.Link, with the harness's part of the session in between
(the reference stream under REF_ACK flow control, ARM, DISARM), every frame recorded in
bus order. How time passes is the run's clock's:

    Run(sc, fw, "fuzzy", Lockstep(link="direct"))     hil.run.inprocess: the plant waits for
                                                      each tick's torque
    Run(sc, fw, "fuzzy", PlantClock(bitrate=500e3))   hil.run.clocked: the plant ticks on its
                                                      own clock, over a timed bus

A clock builds the run's Link (bind), gives the time (now_s, now_us) and runs the loop
(run). No threads and no wall clock: the same scenario gives the same frames, byte for
byte, every run."""
from __future__ import annotations

import can

from . import session as session_mod
from ..bus import wire

NODES = ("hil", "fw", "plant")


class NeverStarted(RuntimeError):
    """The firmware faulted before the plant ever ran a tick (a lost start on a faulty bus)."""


class Run:
    """One run. `run()` returns when the plant reports FINISHED (and the DISARM is through).

    key: the harness authenticates its secured frames (the firmware must have the key)."""

    def __init__(self, scenario, firmware, mode: str, clock, *, listeners=(), key=None):
        from plant_sim.node import PlantNode
        self.sc = scenario
        self.fw = firmware
        self.mode = wire.MODES[mode]
        self.dt = scenario.control_period_s
        self.plant_rows = []
        self.fw_rows = []
        self.plant = PlantNode(scenario, mode=clock.plant_role, trace=self.plant_rows.append)
        self.listeners = list(listeners)
        self.messages: list[can.Message] = []
        self.fault_events: list[tuple[int, int]] = []   # (ns, code) as the firmware entered FAULT
        self.run_start_ns = None                        # the plant's tick 0
        self.enc = wire.Encoder()
        self.signer = None
        if key is not None:
            from ..bus.secoc import SECURED, Signer
            self.signer = Signer(key)
            self._secured = {wire.frame_id(n) for n in SECURED}
        self.segments = list(scenario.segments)
        self.next_seg = 0
        self.free = 0
        self.in_flight = False
        self.streaming = False        # segments go only after our RESET_REF cleared the queue
        self.clock = clock
        self.link = clock.bind(self)
        self.interrupted = False

    # --- frames -------------------------------------------------------------------------

    def emit(self, src: str, frames) -> None:
        for can_id, data in frames:
            self.link.send(src, can.Message(arbitration_id=can_id, data=bytes(data),
                                            is_extended_id=False, timestamp=self.clock.now_s(),
                                            channel="virtual"))

    def record(self, msg: can.Message, t: float) -> None:
        """A frame on the wire at t (the Link's on_wire): the bus log, in bus order."""
        msg.timestamp = t             # simulated time: the log shows the control rate
        msg.channel = "virtual"
        self.messages.append(msg)
        for li in self.listeners:
            li.on_message_received(msg)

    def harness_send(self, msg) -> None:
        self.link.send("hil", msg)
        if self.signer is not None and msg.arbitration_id in self._secured:
            self.link.send("hil", self.signer.authenticator(self.enc, msg))

    # --- the nodes ----------------------------------------------------------------------

    def to_fw(self, arb: int, data: bytes) -> None:
        before = len(self.fw.fault_history)
        self.emit("fw", self.fw.on_frame(arb, data, self.clock.now_us()))
        self._note_faults(before)
        row = self.fw.trace_row()
        if row is not None:
            self.fw_rows.append(row)

    def fw_timer(self) -> None:
        before = len(self.fw.fault_history)
        self.emit("fw", self.fw.on_timer(self.clock.now_us()))
        self._note_faults(before)

    def _note_faults(self, before: int) -> None:
        for code in self.fw.fault_history[before:]:
            self.fault_events.append((self.clock.now_ns(), code))

    def to_plant(self, arb: int, data: bytes) -> None:
        was_running = self.plant.state == wire.PLANT_RUNNING
        self.emit("plant", self.plant.handle(arb, data, self.clock.now_s()))
        if not was_running and self.plant.state == wire.PLANT_RUNNING:
            self.run_start_ns = self.clock.now_ns()
            self.clock.plant_started()

    def to_harness(self, m) -> None:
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
                self.harness_send(f)
            self.next_seg += 1

    def deliver(self, dst: str, m) -> None:
        if dst == "fw":
            self.to_fw(m.arbitration_id, bytes(m.data))
        elif dst == "plant":
            self.to_plant(m.arbitration_id, bytes(m.data))
        else:
            self.to_harness(m)

    # --- the session --------------------------------------------------------------------

    def command(self, cmd: int) -> None:
        self.harness_send(self.enc.encode(wire.FW_CMD, CMD=cmd, MODE=self.mode))

    def origin(self) -> None:
        self.harness_send(session_mod.origin_frame(self.enc, self.sc.reference_origin()))

    def run(self) -> None:
        self.clock.run(self)

    # --- results ------------------------------------------------------------------------

    @property
    def own_clock(self) -> bool:
        """The plant on its own clock (hil.run.clocked), not in lockstep."""
        return self.clock.plant_role == "realtime"

    def torque_frames(self) -> list[bytes]:
        tid = wire.frame_id(wire.TORQUE_CMD)
        return [bytes(m.data) for m in self.messages if m.arbitration_id == tid]

    def counters(self) -> dict:
        """What the bus faults did, per path ({} on a clean bus)."""
        return self.clock.counters()

    def bus_report(self) -> dict:
        """The timed bus's load over the run ({} without a bitrate)."""
        return self.clock.bus_report()
