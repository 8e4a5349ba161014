"""The bus-agnostic controller node: frames in, frames out, integers only, no I/O, no clock.

`Firmware.on_frame(arb_id, data, now_us)` handles one received CAN frame and returns the
frames to send; `Firmware.on_timer(now_us)` does what depends on time alone (stale-encoder
fault, the 10 Hz status while not armed). Time only enters as `now_us`; the control tick
itself uses the calibrated control period, so a lockstep run is deterministic whatever the
wall clock does. The state, the frames and the rules are documented in docs/protocol.md.

This module is the node's state machine (DISARMED, ARMED, FAULT and the FW_CMD commands)
and the dispatch of frames to the rooms that hold the rest, one module each:
  config     FirmwareConfig, CONFIG_BOUNDS, Calibration (the table's vehicle constants)
  codes      states, modes, faults, commands (the DBC's value tables)
  intake     the end-to-end checks of received frames and their counters
  reference  the segment queue, the origin, the reference pose
  pose       encoders, speed window, odometry, the pose-fix fusion and its gate
  tick       the control tick: error, gains, laws, torque, supervision
  stop       entering FAULT, the controlled stop
  output     the frames sent, their counters, the trace row
  secoc      the authenticated commands when the node has a key (cmac: AES-128-CMAC)
  supervision, laws, fx, wire   thresholds, the control laws, fixed point, the wire format

Internal units (docs/contracts.md): Q16 of SI units for everything the laws use (int32);
the pose and the reference accumulate in Q32 metres (an int64 in C) and 48-bit binary
angles, so that rounding per tick does not add up over a long run. Every product the tick
forms fits an int64 for inputs inside the wire's ranges (the constants are chosen for it);
only the derived constants of Calibration, computed once, use wider integers.
"""
from __future__ import annotations

from . import fx
from . import output
from . import secoc
from . import stop
from . import supervision
from . import wire
from .codes import (  # noqa: F401 (the node's public names)
    CMD_ARM, CMD_DISARM, CMD_REARM, CMD_RESET_REF, FAULT_BAD_TABLE, FAULT_DRIVE,
    FAULT_ENCODER_JUMP, FAULT_ENCODER_LAG, FAULT_NAMES, FAULT_NONE, FAULT_OVERFLOW,
    FAULT_OVERSPEED, FAULT_POSE_LOST, FAULT_REF_UNDERRUN, FAULT_STALE_ENCODER, FAULT_STOPPED,
    FAULT_TRACKING_LOST, MODE_CLASSICAL, MODE_FUZZY, MODE_NAMES, STATE_ARMED, STATE_DISARMED,
    STATE_FAULT, STATE_NAMES,
)
from .config import (  # noqa: F401
    CALIBRATION_OPTIONAL, CALIBRATION_Q, CLASSICAL_GAINS, CONFIG_BOUNDS, REF_END_POLICIES, Calibration,
    CalibrationError, FirmwareConfig,
)
from .intake import Intake, wheel_enc
from .output import TRACE_COLUMNS  # noqa: F401
from .pose import Pose
from .reference import Reference
from .tick import control_tick

_EX, _KX, _VC, _V, _TAU = (TRACE_COLUMNS.index(c) for c in ("ex", "kx", "vc", "v", "tau_r"))
_WHEEL_ENC = wire.WHEEL_ENC
_SEC_AUTH = wire.SEC_AUTH
_SECURED = secoc.PDU_OF


class Firmware:
    """One controller node. Feed it every received frame; send what it returns."""

    def __init__(self, artifact_bytes: bytes | None, config: FirmwareConfig | None = None, *,
                 artifact=None, expect_spec_sha256: bytes | None = None):
        """artifact_bytes: the .flut file (None: no table). artifact: an already loaded
        artifact object instead (tests, or a harness that loaded it once)."""
        self.config = config or FirmwareConfig()
        bad = self.config.problems()
        if bad:
            raise ValueError("; ".join(bad))
        self.table_error = None
        self.artifact = None
        self.cal = None
        try:
            if artifact is None and artifact_bytes is not None:
                from .lut import load_artifact   # the table reader; TableError on any mismatch
                artifact = load_artifact(artifact_bytes)
            if artifact is None:
                raise CalibrationError("no table loaded")
            if expect_spec_sha256 is not None and artifact.spec_sha256 != expect_spec_sha256:
                raise CalibrationError(f"table built from spec sha256 {artifact.spec_sha256.hex()}"
                                       f", expected {expect_spec_sha256.hex()}")
            self.cal = Calibration(artifact.calibration, artifact.calibration_frac_bits,
                                   self.config.speed_window)
            self.artifact = artifact
            self.sup = supervision.Supervisor(self.cal, self.config)
        except Exception as exc:      # a bad table must never crash the node: report it
            self.table_error = f"{type(exc).__name__}: {exc}"
            self.artifact = None
            self.cal = None
            self.sup = None
        # the encoder-lag guard in whole microseconds (docs/safety.md): what one period may
        # take, and the lag that is a fault
        p = self.cal.period_us if self.cal is not None else 0
        self._lag_due_us = p + p * self.config.lag_tolerance_pct // 100
        self._lag_limit_us = self.config.lag_ticks * p
        self.stale_us = self.config.stale_ticks * p
        self.state = STATE_DISARMED
        self.fault = FAULT_BAD_TABLE if self.cal is None else FAULT_NONE
        self.mode = self.config.mode
        self.sat = fx.Saturator()
        # the rooms
        self.intake = Intake(self.config)
        self.ref = Reference(self.config)
        self.pose = Pose(self.config)
        self.stop = stop.Stop()
        self.tx = output.tx_counters()
        # counters over the node's life
        self.ticks = 0                # control ticks run while ARMED
        self.max_lag_us = 0           # the largest encoder lag (lag_us)
        self.faults = 0               # entries into FAULT
        self.fault_history: list[int] = []
        self.last_status_us = None
        self.last_enc_us = 0
        self.last_echo = 0
        self.row_ready = False
        self.auth = None              # secoc.Auth once set_key was called
        self._reset_run()

    def set_key(self, key: bytes, floor: int = 0, reserved: int = secoc.FV_MAX, *,
                fail_limit: int = secoc.FAIL_LIMIT, window_us: int = secoc.WINDOW_US,
                lockout_us: int = secoc.LOCKOUT_US) -> None:
        """From now on the secured frames must be authenticated (secoc.py): key, 16
        bytes; floor, the freshness value to accept only values above; reserved, the
        highest the caller has made durable (a restart then starts from it)."""
        self.auth = secoc.Auth(key, floor, reserved, fail_limit=fail_limit,
                               window_us=window_us, lockout_us=lockout_us)

    # --- public -----------------------------------------------------------------------------

    def on_frame(self, arb_id: int, data, now_us: int) -> list[tuple[int, bytes]]:
        """Handle one received frame; returns the frames to send, in order. Never raises for
        any id or byte content (bad frames are dropped and counted)."""
        self.row_ready = False
        it = self.intake
        if arb_id == _WHEEL_ENC:
            if len(data) != 8:
                it.drop("length")
                return []
            enc = wheel_enc(data)
            if enc is None:
                it.drop("crc")
                return []
            cnt, enc_r, enc_l = enc
            step = it.counter_step(_WHEEL_ENC, cnt, now_us)
            if not step:
                return []
            return self._on_enc(cnt, enc_r, enc_l, now_us, step)
        handler = _HANDLERS.get(arb_id)
        if handler is None:
            if arb_id != _SEC_AUTH or self.auth is None:
                it.not_ours(arb_id)
                return []
            handler = Firmware._on_auth
        try:
            cnt, sig = wire.unpack(arb_id, data)
        except wire.WireError as exc:
            it.drop(exc.reason)
            return []
        if not it.counter_step(arb_id, cnt, now_us):
            return []
        if self.auth is not None and arb_id in _SECURED:
            self.auth.hold(arb_id, data)
            if arb_id == wire.FW_CMD and sig["CMD"] == CMD_DISARM:
                return handler(self, sig, now_us)   # a stop from anyone (docs/safety.md)
            return []
        return handler(self, sig, now_us)

    def on_timer(self, now_us: int) -> list[tuple[int, bytes]]:
        """Call often (the node does every few ms): the stale-encoder check and 10 Hz status."""
        out = []
        if self.auth is not None:
            self.auth.update(now_us)
        stale = now_us - self.last_enc_us > self.stale_us
        if self.stop.stopping and stale:
            self.stop.end("stale encoder")     # no speed to brake on: let go
            out.append(output.torque_frame(self.tx, self.last_echo, 0, 0))
        if self.state == STATE_ARMED and stale:
            # from arming on: a run whose tick 0 never comes (a bus starved from the start)
            # is stale too, not armed for ever
            stop.enter_fault(self, FAULT_STALE_ENCODER)
            out.append(output.torque_frame(self.tx, self.last_echo, 0, 0))
            out.extend(output.status_frames(self))
            self.last_status_us = now_us
            return out
        # 10 Hz status while not running: DISARMED, FAULT, and ARMED before tick 0 (so that
        # a peer that missed the ARMED frame still learns it)
        if (self.state != STATE_ARMED or self.run_tick == 0) and (
                self.last_status_us is None
                or now_us - self.last_status_us >= self.config.status_period_us):
            self.last_status_us = now_us
            out.extend(output.status_frames(self))
        return out

    def enter_fault(self, code: int, now_us: int) -> list[tuple[int, bytes]]:
        """Enter FAULT with `code` from outside the core (the CiA 402 profile: a drive's
        EMCY); returns the status frames to send. Already in FAULT: nothing (the first
        cause is kept)."""
        if self.state == STATE_FAULT:
            return []
        stop.enter_fault(self, code)
        self.last_status_us = now_us
        return output.status_frames(self)

    def trace_row(self):
        """The trace row (TRACE_COLUMNS, all ints, Q16 of SI units, angles wrapped to
        (-pi, pi]; the three bus counters at the end are counts and microseconds) of the
        control tick the last on_frame call ran, or None if that call ran no control tick
        (only ARMED ticks, and the tick that faulted, have rows)."""
        return output.trace_row(self) if self.row_ready else None

    def summary(self) -> str:
        it, st = self.intake, self.stop
        hist = ",".join(FAULT_NAMES[f] for f in self.fault_history[-5:]) or "none"
        return (f"ticks={self.ticks} drops={it.drops} "
                f"(duplicates={it.drop_reasons['duplicate']}) lost={it.lost} "
                f"foreign={it.foreign} max_lag_us={self.max_lag_us} "
                f"pose_rejected={self.pose.rejected} faults={self.faults} "
                f"({hist}) overflows={self.sat.count} state={STATE_NAMES[self.state]}"
                + (f" fault={FAULT_NAMES[self.fault]}" if self.fault != FAULT_NONE else "")
                + (f" stop={st.result or 'braking'} after {st.periods} periods"
                   if st.result or st.stopping else "")
                + ("" if self.auth is None else
                   " auth: " + " ".join(f"{k[5:]}={v}" for k, v in self.auth.counters().items())))

    @property
    def overflows(self) -> int:
        return self.sat.count

    # the last tick's values (Q16), for telemetry and tests
    e = property(lambda self: self.last[_EX:_EX + 3])
    gains = property(lambda self: self.last[_KX:_KX + 4])
    vcwc = property(lambda self: self.last[_VC:_VC + 2])
    vw = property(lambda self: self.last[_V:_V + 2])
    tau = property(lambda self: self.last[_TAU:_TAU + 2])

    @property
    def ref_v(self) -> tuple[int, int]:
        """v_r, w_r (Q16) at the reference's present time."""
        return (0, 0) if self.ref.seg is None else self.ref.velocities()

    # the rooms' state under the names the node has always had (read-only)
    drops = property(lambda self: self.intake.drops)
    drop_reasons = property(lambda self: self.intake.drop_reasons)
    lost = property(lambda self: self.intake.lost)
    ignored = property(lambda self: self.intake.ignored)
    foreign = property(lambda self: self.intake.foreign)
    pose_rejected = property(lambda self: self.pose.rejected)
    last_fix = property(lambda self: self.pose.last_fix)
    x = property(lambda self: self.pose.x)
    y = property(lambda self: self.pose.y)
    th = property(lambda self: self.pose.th)
    enc = property(lambda self: self.pose.enc)
    xr = property(lambda self: self.ref.xr)
    yr = property(lambda self: self.ref.yr)
    thr = property(lambda self: self.ref.thr)
    origin = property(lambda self: self.ref.origin)
    queue = property(lambda self: self.ref.queue)
    next_seq = property(lambda self: self.ref.next_seq)
    stopping = property(lambda self: self.stop.stopping)
    stop_result = property(lambda self: self.stop.result)
    stop_periods = property(lambda self: self.stop.periods)

    # --- frames in --------------------------------------------------------------------------

    def _on_auth(self, sig, now_us):
        a = self.auth
        refused = a.refused
        got = a.verify(sig["PDU"], sig["FV"], sig["MAC"], now_us)
        if got is None:
            # a failure is answered with the floor at once: a sender that restarted learns
            # where to go on within one round trip (nothing while locked out: a flood gets
            # no answers)
            return [] if a.refused != refused else [output.sec_status_frame(self)]
        arb_id, data = got
        return _HANDLERS[arb_id](self, wire.unpack(arb_id, data)[1], now_us)

    def _on_cmd(self, sig, now_us):
        cmd, mode = sig["CMD"], sig["MODE"]
        if cmd in (CMD_ARM, CMD_REARM) and mode not in (MODE_FUZZY, MODE_CLASSICAL):
            self.intake.drop("content")
            return []
        before = (self.state, self.fault, self.mode)
        out = []
        if cmd == CMD_DISARM:
            if self.state == STATE_ARMED:
                self.state = STATE_DISARMED
        elif cmd == CMD_ARM or cmd == CMD_REARM:
            if self.state == STATE_FAULT and cmd == CMD_REARM:
                if self.stop.stopping:
                    self.stop.end("rearmed")
                self.state = STATE_DISARMED
                self.fault = FAULT_NONE
            if self.state == STATE_DISARMED:
                self.mode = mode
                self._try_arm(now_us)
        elif cmd == CMD_RESET_REF:
            if self.state != STATE_ARMED:
                self.ref.reset()
                out.append(output.ack_frame(self))
        else:
            self.intake.drop("content")
            return []
        # a state change, or an ARM not acted on (the sender learns it at once, and may try
        # again once what was missing arrived)
        if (self.state, self.fault, self.mode) != before or (
                cmd in (CMD_ARM, CMD_REARM) and self.state != STATE_ARMED):
            out.extend(output.status_frames(self))
            self.last_status_us = now_us
        return out

    def _try_arm(self, now_us: int) -> None:
        if self.cal is None or not self.ref.queue or not self.ref.origin_set:
            # stays DISARMED (FAULT says BAD_TABLE when that is why): without a segment, or
            # an ARM that overtook the REF_ORIGIN of a reset reference (a controller that
            # sends the lowest id first puts FW_CMD 0x010 ahead of REF_ORIGIN 0x220)
            return
        self.state = STATE_ARMED
        self._reset_run()
        self.last_enc_us = now_us
        self.intake.forget(_WHEEL_ENC)    # the first WHEEL_ENC after arming is tick 0

    def _on_enc(self, cnt, enc_r, enc_l, now_us, periods):
        self.last_echo = cnt
        if self.stop.stopping:
            return stop.stop_tick(self, cnt, enc_r, enc_l, now_us, periods)
        if self.state != STATE_ARMED:
            return [output.torque_frame(self.tx, cnt, 0, 0)]
        since = now_us - self.last_enc_us
        self.last_enc_us = now_us
        if since > self.stale_us:                 # tick 0 included
            stop.enter_fault(self, FAULT_STALE_ENCODER)
            return [output.torque_frame(self.tx, cnt, 0, 0)] + output.status_frames(self)
        if self._lag_limit_us and self.run_tick > 0:
            # the encoder lag: how much later than the periods they stand for the frames
            # have come since tick 0, never below zero (a constant delay is no lag; a frame
            # early after a late one makes up for it). A bus that cannot carry the loop
            # delivers them ever later, in order, with no frame lost: no other check sees it
            lag = self.lag_us + since - periods * self._lag_due_us
            self.lag_us = lag if lag > 0 else 0
            if lag > self.max_lag_us:
                self.max_lag_us = lag
            if lag > self._lag_limit_us:
                self.run_period += periods        # the fault's trace row is this frame's
                return stop.fault_tick(self, cnt, FAULT_ENCODER_LAG)
        return control_tick(self, cnt, enc_r, enc_l, periods)

    def _on_pose(self, sig, now_us):
        fix = (sig["X"], sig["Y"], sig["TH"])
        self.pose.last_fix = fix            # the start pose of the next run's tick 0
        if self.state == STATE_ARMED and self.run_tick > 0 and self.pose.on_fix(fix):
            stop.enter_fault(self, FAULT_POSE_LOST)
        return []

    def _on_origin(self, sig, now_us):
        if self.state == STATE_ARMED:
            self.intake.drop("content")     # the reference origin only changes between runs
            return []
        self.ref.on_origin(sig)
        return []

    def _on_seg_a(self, sig, now_us):
        self.ref.on_seg_a(sig)
        return []

    def _on_seg_b(self, sig, now_us):
        if not self.ref.on_seg_b(sig):
            self.intake.drop("content")
        return [output.ack_frame(self)]       # tells the sender what is expected next

    # --- the run ----------------------------------------------------------------------------

    def _reset_run(self) -> None:
        """State of one armed run; tick 0 (the first WHEEL_ENC after arming) fills it."""
        self.run_tick = 0             # WHEEL_ENC frames handled in this run
        self.run_period = 0           # control periods since tick 0 (more if frames were lost)
        self.ref.reset_run()
        self.pose.reset_run()
        self.vc_prev = self.wc_prev = 0
        self.track_us = 0             # time the position error has been outside the window
        self.lag_us = 0               # how far the WHEEL_ENC stream is behind the node's clock
        self.last = (0,) * output.ROW_COLUMNS   # the last tick's row, pose in Q32 / 48-bit


_HANDLERS = {
    wire.FW_CMD: Firmware._on_cmd,
    wire.POSE_FIX: Firmware._on_pose,
    wire.REF_ORIGIN: Firmware._on_origin,
    wire.REF_SEG_A: Firmware._on_seg_a,
    wire.REF_SEG_B: Firmware._on_seg_b,
}
