"""The harness's part of the lockstep sequence (docs/contracts.md), on any python-can bus:
wait for both nodes, send REF_ORIGIN and the reference segments under REF_ACK flow control,
arm, keep the firmware's queue topped up while the plant runs, wait for FINISHED, disarm.

It only talks the wire; who the nodes are (processes over vcan0, threads on a virtual bus,
a real robot on can0) is the caller's business."""
from __future__ import annotations

import dataclasses
import math
import time

import can

from ..bus import wire
from ..errors import UserError
from .stall import Patience, StallClock

Q12 = 4096.0


def segment_frames(enc: wire.Encoder, seq: int, seg) -> tuple[can.Message, can.Message]:
    """REF_SEG_A + REF_SEG_B of one specfmt.reference.Segment (durations are whole ms)."""
    s = segment_as_sent(seg)
    a = enc.encode(wire.REF_SEG_A, SEQ=seq & 0xF, DUR=int(round(s.duration_s * 1000)),
                   V_R=s.v_r, W_R=s.omega_r)
    b = enc.encode(wire.REF_SEG_B, SEQ=seq & 0xF, A_R=s.a_r, ALPHA_R=s.alpha_r)
    return a, b


def _q12(v: float) -> float:
    """The value the wire will carry (cantools rounds; do it here so encode is exact)."""
    return round(v * Q12) / Q12


def segment_as_sent(seg):
    """The segment as REF_SEG_A/B carry it, the reference the firmware integrates: whole
    milliseconds, velocities and accelerations in 1/4096 (a figure eight's 1/3 rad/s is
    1365/4096 on the wire)."""
    return dataclasses.replace(seg, duration_s=round(seg.duration_s * 1000) / 1000,
                               v_r=_q12(seg.v_r), omega_r=_q12(seg.omega_r),
                               a_r=_q12(seg.a_r), alpha_r=_q12(seg.alpha_r))


def origin_as_sent(origin) -> tuple[float, float, float]:
    """The reference origin as REF_ORIGIN carries it: 1/4096 m, a 12-bit heading."""
    x, y, th = origin
    step = 2 * math.pi / 4096
    raw = int(round(math.remainder(th, 2 * math.pi) / step))
    if raw >= 2048:
        raw -= 4096
    return round(x * 4096) / 4096, round(y * 4096) / 4096, raw * step


def origin_frame(enc: wire.Encoder, origin) -> can.Message:
    x, y, th = origin_as_sent(origin)
    return enc.encode(wire.REF_ORIGIN, X=x, Y=y, TH=th)




class Session:
    """Drives one run. `send(msg)` puts a frame on the bus; `recv(timeout)` returns the next
    frame seen on the bus (ours excluded or not: ours are ignored) or None."""

    def __init__(self, send, recv, segments, origin, mode: str, *, node_timeout_s: float = 5.0,
                 stall_timeout_s: float = 10.0, progress=None, n_ticks: int | None = None,
                 plant_done=lambda: False, startup_timeout_s: float | None = None,
                 alive=lambda: None, busy=lambda: False, key: bytes | None = None):
        """startup_timeout_s: how long to wait for each node's first status (default
        node_timeout_s). A node's start-up (imports, table check, bus) takes ~0.5 s on a
        host and many seconds in an emulated guest, so this wait is long; alive() raises
        when a node has died, so a dead one is reported at once, not after the wait; it is
        also called between frames while the run goes (a node dying mid-run, a stop asked
        for), so whatever it raises ends the run within one receive timeout (0.1 s).
        stall_timeout_s: seconds of hil.run.stall's clock without a plant tick (not of wall
        clock: a starved run is no stalled one); busy(): a node wants a CPU right now.
        key: the firmware's 128-bit key: every FW_CMD, REF_ORIGIN and segment frame is
        followed by its SEC_AUTH (hil.bus.secoc), the freshness counter going on above the floor
        the firmware announces in SEC_STATUS."""
        if mode not in wire.MODES:
            raise UserError(f"unknown mode {mode!r} (use fuzzy or classical)")
        self.send, self.recv = send, recv
        self.segments = list(segments)
        self.origin = origin
        self.mode = wire.MODES[mode]
        self.node_timeout_s = node_timeout_s
        self.startup_timeout_s = node_timeout_s if startup_timeout_s is None else startup_timeout_s
        self.alive = alive
        self.stall_timeout_s = stall_timeout_s
        self.busy = busy
        self.progress = progress
        self.n_ticks = n_ticks
        self.plant_done = plant_done
        self.enc = wire.Encoder()
        self.next_seg = 0          # index of the next segment to send
        self.free = None           # REF_ACK.FREE last seen
        self.acked_seq = None      # REF_ACK.NEXT_SEQ last seen
        self.fw_state = None
        self.fw_fault = 0
        self.fw_statuses = 0       # FW_STATUS frames seen
        self.plant_state = None
        self.plant_tick = 0
        self.faults_seen: list[int] = []
        self.t_armed = self.t_finished = None
        self._stop_frame = None    # the DISARM stop() sent, whose echo ends drain()
        self.signer = None
        if key is not None:
            from ..bus.secoc import Signer
            self.signer = Signer(key)
        self.sec_floor = None      # SEC_STATUS.FV last seen (the firmware has a key)
        self.sec_fails = 0         # SEC_STATUS.FAILS last seen
        self.sec_locked = False

    def send_secured(self, msg):
        """A secured frame, and its authenticator when the session has a key; returns the
        last frame sent."""
        self.send(msg)
        if self.signer is not None:
            msg = self.signer.authenticator(self.enc, msg)
            self.send(msg)
        return msg

    # -- frames in --------------------------------------------------------------------------
    def _handle(self, msg) -> None:
        name = wire.frame_name(msg.arbitration_id)
        if name == wire.WHEEL_ENC:
            # one per plant tick: the progress bar and the stall check count these
            self.plant_tick += 1
            if self.progress is not None:
                self.progress.update(1)
            return
        if name not in (wire.REF_ACK, wire.FW_STATUS, wire.PLANT_STATUS, "SEC_STATUS"):
            return
        try:
            _, sig = wire.decode(msg)
        except wire.BadFrame:
            return
        if name == wire.REF_ACK:
            self.free, self.acked_seq = int(sig["FREE"]), int(sig["NEXT_SEQ"])
        elif name == "SEC_STATUS":
            # the floor: a restarted firmware (or harness) is resynchronised here
            self.sec_floor, self.sec_fails = int(sig["FV"]), int(sig["FAILS"])
            self.sec_locked = bool(sig["LOCK"])
            if self.signer is not None:
                self.signer.resync(self.sec_floor)
        elif name == wire.FW_STATUS:
            self.fw_state, self.fw_fault = int(sig["STATE"]), int(sig["FAULT"])
            self.fw_statuses += 1
            # after FINISHED the encoders stop, and a still-armed firmware soon reports a
            # stale-encoder fault: that is the end of the run, not a fault in it
            running = self.plant_state != wire.PLANT_FINISHED
            if running and self.fw_fault and (not self.faults_seen or self.faults_seen[-1] != self.fw_fault):
                self.faults_seen.append(self.fw_fault)
        else:
            self.plant_state = int(sig["STATE"])
            tick = int(sig["TICK"])
            if tick > self.plant_tick:      # without WHEEL_ENC (filtered), count these
                if self.progress is not None:
                    self.progress.update(tick - self.plant_tick)
                self.plant_tick = tick

    def _pump(self, until, timeout_s: float, what: str, check=None) -> None:
        """Handle frames until until() is true; UserError naming `what` on timeout. check():
        called between frames, raises to end the wait early. The timeout counts as the
        stall watchdog does (hil.run.stall: not while a node wants a CPU or the harness was not
        scheduled), within stall.WAIT_WALL_FACTOR times it of wall clock whatever happens."""
        patience = Patience(timeout_s, self.busy)
        while not until():
            if check is not None:
                check()
            if patience.expired():
                raise UserError(f"timed out after {timeout_s:g} s waiting for {what} "
                                f"({patience.why()})")
            msg = self.recv(0.1)
            if msg is not None:
                self._handle(msg)

    # -- reference queue ----------------------------------------------------------------------
    def _send_segment(self) -> None:
        seq = self.next_seg & 0xF
        for m in segment_frames(self.enc, seq, self.segments[self.next_seg]):
            self.send_secured(m)
        self.next_seg += 1
        want = self.next_seg & 0xF
        self._pump(lambda: self.acked_seq == want, self.node_timeout_s,
                   f"REF_ACK of reference segment {self.next_seg - 1}", self.alive)

    def top_up(self) -> None:
        """Send segments while the firmware has room (each one waits for its ack)."""
        while self.next_seg < len(self.segments) and self.free is not None and self.free > 0:
            self._send_segment()

    # -- the run ------------------------------------------------------------------------------
    def start(self) -> None:
        self._pump(lambda: self.fw_state is not None and self.free is not None,
                   self.startup_timeout_s, "the firmware (FW_STATUS and REF_ACK from fw-node)",
                   self.alive)
        self._pump(lambda: self.plant_state is not None, self.startup_timeout_s,
                   "the plant (PLANT_STATUS from plant-sim)", self.alive)
        if self.signer is not None:
            self._pump(lambda: self.sec_floor is not None, self.startup_timeout_s,
                       "the firmware's freshness floor (SEC_STATUS: does the firmware have "
                       "the key, fw-node --key-file?)", self.alive)
        if self.fw_state != wire.FW_DISARMED:
            self.send_secured(self.enc.encode(wire.FW_CMD, CMD=wire.CMD_DISARM, MODE=self.mode))
        self.send_secured(self.enc.encode(wire.FW_CMD, CMD=wire.CMD_RESET_REF, MODE=self.mode))
        self.send_secured(origin_frame(self.enc, self.origin))
        self.top_up()
        self._arm()
        if self.fw_state == wire.FW_FAULT:
            raise UserError(f"the firmware refused to arm (fault code {self.fw_fault})")

    ARM_ATTEMPTS = 5

    def _arm(self) -> None:
        """ARM, and ARM again while the firmware answers DISARMED (at most ARM_ATTEMPTS in
        all): the segments are acknowledged, REF_ORIGIN is not, and a CAN controller that
        sends the lowest pending id first lets the ARM (0x010) overtake the origin (0x220)
        still queued behind the segments and their acks. The firmware refuses an ARM
        before the origin of a reset reference and says so at once; by then the origin,
        which outranks that answer (0x300), is through."""
        # ARMs sent; FW_STATUS frames and failed authentications seen at the last (a failed
        # one is answered with SEC_STATUS: the counter is resynchronised, the ARM goes again)
        sent = {"arms": 0, "statuses": 0, "fails": 0}

        def arm() -> None:
            self.send_secured(self.enc.encode(wire.FW_CMD, CMD=wire.CMD_ARM, MODE=self.mode))
            sent["arms"] += 1
            sent["statuses"] = self.fw_statuses
            sent["fails"] = self.sec_fails

        def arm_again() -> None:
            if (self.fw_state == wire.FW_DISARMED and sent["arms"] < self.ARM_ATTEMPTS
                    and (self.fw_statuses > sent["statuses"] or self.sec_fails > sent["fails"])):
                arm()

        arm()
        self._pump(lambda: self.fw_state in (wire.FW_ARMED, wire.FW_FAULT), self.node_timeout_s,
                   "the firmware to arm", arm_again)

    def loop_wall_s(self):
        """Wall seconds from ARMED to FINISHED as the harness saw them (None if unknown)."""
        if self.t_armed is None or self.t_finished is None:
            return None
        return self.t_finished - self.t_armed

    def wait_finished(self) -> None:
        """Keep the queue topped up until PLANT_STATUS(FINISHED); error on a stalled run."""
        self.t_armed = time.monotonic()
        last_tick, stall = self.plant_tick, StallClock(self.busy)
        last_rx = time.monotonic()
        ours = wire.sent_by("FW", "HIL")
        faults_in_run = len(self.faults_seen)
        while self.plant_state != wire.PLANT_FINISHED:
            # plant-sim exits right after FINISHED; the frames before it may still be queued
            # for us, seconds of them on a loaded one-CPU guest: read on while they come, and
            # take the plant's exit for FINISHED only after 2 s without a frame of the
            # plant's side (the FINISHED frame itself may be lost or corrupted on a faulty
            # bus, and a firmware left armed faults STALE_ENCODER and sends its status at
            # 10 Hz from then on). Such a fault, reported after the plant's last frame, is
            # the end of the run, as it is after a FINISHED seen (_handle).
            if self.plant_done() and time.monotonic() - last_rx > 2.0:
                self.plant_state = wire.PLANT_FINISHED
                del self.faults_seen[faults_in_run:]
                break
            self.alive()
            msg = self.recv(0.1)
            if msg is not None:
                self._handle(msg)
                if msg.arbitration_id not in ours:
                    last_rx = time.monotonic()
                    faults_in_run = len(self.faults_seen)
                self.top_up()
            if self.plant_tick != last_tick:
                last_tick = self.plant_tick
                stall.progress()
            elif stall.advance() > self.stall_timeout_s:
                raise UserError(f"the run stalled at plant tick {self.plant_tick} "
                                f"(no progress for {self.stall_timeout_s:g} s with the nodes "
                                f"idle and the harness on time; {stall.wall_s:.0f} s of wall "
                                "clock)")
        self.t_finished = time.monotonic()

    def stop(self) -> None:
        # with a key, the last frame is the DISARM's authenticator: its echo ends drain()
        self._stop_frame = self.send_secured(
            self.enc.encode(wire.FW_CMD, CMD=wire.CMD_DISARM, MODE=self.mode))

    def drain(self, *, echoed: bool, quiet_s: float = 0.5, timeout_s: float = 30.0) -> None:
        """After stop(): read what is still queued for us, so that a recorder fed by the same
        reader has every frame before it is closed. echoed: our own frames come back (socketcan
        with receive_own_messages), and the stop frame's echo, queued behind every frame
        before it, ends the wait. Otherwise (udp_multicast): the firmware's first FW_STATUS
        saying DISARMED after the stop (it sends one every 100 ms, so the bus never goes
        quiet while it lives: the frames it sent before that one came before it), or quiet_s
        without a frame (a firmware that is gone)."""
        stop = self._stop_frame
        deadline = time.monotonic() + timeout_s
        last_rx = time.monotonic()
        fw_status = wire.frame_id(wire.FW_STATUS)
        while time.monotonic() < deadline:
            msg = self.recv(0.05)
            if msg is None:
                if (not echoed or stop is None) and time.monotonic() - last_rx > quiet_s:
                    return
                continue
            last_rx = time.monotonic()
            if (echoed and stop is not None and msg.arbitration_id == stop.arbitration_id
                    and bytes(msg.data) == bytes(stop.data)):
                return
            self._handle(msg)
            if (not echoed and stop is not None and msg.arbitration_id == fw_status
                    and self.fw_state == wire.FW_DISARMED):
                return
