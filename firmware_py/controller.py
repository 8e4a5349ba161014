"""The bus-agnostic controller core: frames in, frames out, integers only, no I/O, no clock.

`Firmware.on_frame(arb_id, data, now_us)` handles one received CAN frame and returns the
frames to send; `Firmware.on_timer(now_us)` does what depends on time alone (stale-encoder
fault, the 10 Hz status while not armed). Time only enters as `now_us`; the control tick
itself uses the calibrated control period, so a lockstep run is deterministic whatever the
wall clock does. The state, the frames and the rules are documented in docs/protocol.md.

Internal units (docs/contracts.md): Q16 of SI units for everything the laws use (int32);
the pose and the reference accumulate in Q32 metres (an int64 in C) and 48-bit binary
angles, so that rounding per tick does not add up over a long run. Every product the tick
forms fits an int64 for inputs inside the wire's ranges (the constants are chosen for it);
only the derived constants of Calibration, computed once, use wider integers.
"""
from __future__ import annotations

import dataclasses
from collections import deque

from . import fx
from . import laws
from . import supervision
from . import wire

STATE_DISARMED, STATE_ARMED, STATE_FAULT = 0, 1, 2
STATE_NAMES = ("DISARMED", "ARMED", "FAULT")
MODE_FUZZY, MODE_CLASSICAL = 0, 1
MODE_NAMES = ("fuzzy", "classical")
FAULT_NONE, FAULT_STALE_ENCODER, FAULT_BAD_TABLE, FAULT_REF_UNDERRUN, FAULT_OVERFLOW, \
    FAULT_STOPPED, FAULT_POSE_LOST, FAULT_DRIVE, FAULT_ENCODER_JUMP, FAULT_TRACKING_LOST, \
    FAULT_OVERSPEED, FAULT_ENCODER_LAG = range(12)
FAULT_NAMES = ("NONE", "STALE_ENCODER", "BAD_TABLE", "REF_UNDERRUN", "OVERFLOW", "STOPPED",
               "POSE_LOST", "DRIVE", "ENCODER_JUMP", "TRACKING_LOST", "OVERSPEED",
               "ENCODER_LAG")
CMD_DISARM, CMD_ARM, CMD_REARM, CMD_RESET_REF = range(4)
REF_END_POLICIES = ("fault", "hold", "stop")

TRACE_COLUMNS = ("tick", "state", "mode", "fault", "x", "y", "th", "xr", "yr", "thr",
                 "ex", "ey", "eth", "kx", "ky", "kth", "kd", "vc", "wc", "v", "w",
                 "tau_r", "tau_l", "drops", "foreign", "lag_us")
# the last three are the node's bus counters when the row was made: frames dropped so far
# (FW_STATUS.DROPS, unsaturated), frames of ids outside the protocol, the encoder lag (us)
_ROW_COLUMNS = len(TRACE_COLUMNS) - 3

MASK48 = (1 << 48) - 1
_HALF48 = 1 << 47
_FOREVER_US = 1 << 62            # the duration of a held (or stopped) reference segment
_US = 1000000
_2US = 2 * _US
_HALF_US = _US // 2
_R19, _R29 = 1 << 19, 1 << 29

# Calibration fields of the artifact and the Q format the firmware works in (lut.py docs).
CALIBRATION_Q = {
    "wheel_radius_m": 24, "half_track_m": 24, "com_offset_m": 24,
    "mass_kg": 16, "inertia_kgm2": 16, "torque_limit_nm": 16,
    "counts_per_rev": 0, "counter_bits": 0, "control_period_us": 0,
    "kc_x": 16, "kc_y": 16, "kc_th": 16, "kd": 16,
    "max_wheel_speed_rad_s": 16,
}
# Fields a table may lack (older tables): absent means no wheel-speed limit.
CALIBRATION_OPTIONAL = ("max_wheel_speed_rad_s",)


@dataclasses.dataclass(frozen=True)
class FirmwareConfig:
    """What a user may tune at the node (fw-node flags); the vehicle comes from the table."""
    mode: int = MODE_FUZZY            # reported before the first ARM; FW_CMD ARM's MODE wins
    stale_ticks: int = 50             # ARMED and no WHEEL_ENC for this many periods -> FAULT
    lag_ticks: int = 50               # ARMED and the WHEEL_ENC frames this many periods behind
                                      # the node's clock -> FAULT ENCODER_LAG (0 = off)
    lag_tolerance_pct: int = 1        # a period may take this much longer without lag (the
                                      # two nodes' clocks differ)
    telemetry_every: int = 10         # FW_STATUS + FW_TELEM_E + FW_TELEM_K + REF_ACK period
    pose_gain_q16: int = 16384        # x/y complementary gain per POSE_FIX (0.25)
    pose_gain_theta_q16: int = 4096   # heading gain per POSE_FIX (0.0625)
    pose_spread_ticks: int = 10       # apply each fix's correction over this many ticks (the
                                      # ticks between two 100 Hz fixes at 1 kHz)
    pose_gate_mm: int = 200           # a fix farther than this from the estimate is an outlier
    pose_gate_limit: int = 10         # this many outliers in a row: the estimate is lost, FAULT
    speed_window: int = 4             # ticks averaged for the measured v, omega
    queue_depth: int = 8              # reference segments held
    ref_end: str = "fault"            # queue empty at a segment's end: fault | hold | stop
    status_period_us: int = 100000    # FW_STATUS + REF_ACK while not armed (10 Hz)
    counter_timeout_us: int = 1000000  # after this much silence of an id any counter is new
    max_counter_jump: int = 7         # a counter step above this is out of order: dropped
    max_counts_per_tick: int = 1024   # a wheel faster than this (10 m/s at the default
                                      # encoder and 1 kHz) is an encoder glitch: FAULT
    # supervision (docs/safety.md): a following-error window and the wheel-speed limit of
    # the table's calibration, both reacting with a controlled stop
    tracking_window_mm: int = 2000    # |position error| above this for longer than
    tracking_time_ms: int = 1000      # this: FAULT TRACKING_LOST (window 0 = off)
    speed_band_pct: int = 10          # torque shaped over the top 10 % below the limit
    overspeed_margin_pct: int = 20    # a wheel 20 % above the limit: FAULT OVERSPEED
    stop_full_torque_mrad_s: int = 1000   # controlled stop: full brake torque above this
                                          # wheel speed, proportional below
    stop_timeout_ms: int = 3000       # not at standstill by then: zero torque anyway (above
                                      # the bound of docs/safety.md at the defaults)

    def problems(self) -> list[str]:
        p = []
        if self.mode not in (MODE_FUZZY, MODE_CLASSICAL):
            p.append(f"mode must be {MODE_FUZZY} (fuzzy) or {MODE_CLASSICAL} (classical)")
        for name, (lo, hi, why) in CONFIG_BOUNDS.items():
            if not lo <= getattr(self, name) <= hi:
                p.append(f"{name} must be {lo}..{hi}" + (f" ({why})" if why else ""))
        if self.ref_end not in REF_END_POLICIES:
            p.append(f"ref_end must be one of {', '.join(REF_END_POLICIES)}")
        return p


# The range of every integer field of FirmwareConfig: (lo, hi, why), both ends allowed.
# FirmwareConfig.problems() and fw-node's flags check these same numbers.
CONFIG_BOUNDS = {
    "stale_ticks": (1, 1000000, ""),
    "lag_ticks": (0, 1000000, "0 = off"),
    "lag_tolerance_pct": (0, 100, ""),
    "telemetry_every": (1, 1000000, ""),
    "pose_gain_q16": (0, fx.ONE_Q16, "a gain 0..1"),
    "pose_gain_theta_q16": (0, fx.ONE_Q16, "a gain 0..1"),
    "pose_spread_ticks": (1, 10000, ""),
    "pose_gate_mm": (0, 1000000, "0 = no gate"),
    "pose_gate_limit": (1, 1000000, ""),
    "speed_window": (1, 256, ""),
    "queue_depth": (1, 255, "REF_ACK.FREE is 8-bit"),
    "status_period_us": (1000, 100000000, ""),
    "counter_timeout_us": (0, 100000000, ""),
    "max_counter_jump": (1, 15, ""),
    "max_counts_per_tick": (1, 1 << 23, ""),
    "tracking_window_mm": (0, 1000000, "0 = no window"),
    "tracking_time_ms": (0, 1000000, ""),
    "speed_band_pct": (1, 100, ""),
    "overspeed_margin_pct": (0, 1000, ""),
    "stop_full_torque_mrad_s": (1, 1000000, ""),
    "stop_timeout_ms": (1, 1000000, ""),
}


class CalibrationError(ValueError):
    pass


class Calibration:
    """The vehicle constants of the artifact, and the integer factors derived from them once
    (reciprocals by integer division here, so the tick only multiplies and shifts)."""

    def __init__(self, values: dict, frac_bits: dict, speed_window: int):
        c = {}
        for name, q in CALIBRATION_Q.items():
            if name not in values and name in CALIBRATION_OPTIONAL:
                continue
            if name not in values:
                raise CalibrationError(f"calibration field {name} missing from the table")
            v = values[name]
            if not isinstance(v, int) or isinstance(v, bool):
                raise CalibrationError(f"calibration field {name} is not an integer")
            have = frac_bits.get(name, q)
            if not isinstance(have, int) or not 0 <= have <= 62:
                raise CalibrationError(f"calibration field {name}: bad Q format {have!r}")
            c[name] = fx.rshift_round(v, have - q) if have > q else v << (q - have)
        self.values = c
        r, half_track, d = c["wheel_radius_m"], c["half_track_m"], c["com_offset_m"]
        cpr, bits, dt = c["counts_per_rev"], c["counter_bits"], c["control_period_us"]
        for name, ok in (("wheel_radius_m", r > 0), ("half_track_m", half_track > 0),
                         ("mass_kg", c["mass_kg"] > 0), ("inertia_kgm2", c["inertia_kgm2"] > 0),
                         ("torque_limit_nm", 0 < c["torque_limit_nm"] <= 32767 * 65536 // 1000),
                         ("counts_per_rev", cpr > 0), ("counter_bits", 2 <= bits <= 24),
                         ("control_period_us", 50 <= dt <= 1000000),
                         ("max_wheel_speed_rad_s", 0 <= c.get("max_wheel_speed_rad_s", 0)
                          <= 1000 << 16)):
            if not ok:
                raise CalibrationError(f"calibration field {name} out of range: {c[name]}")
        w = speed_window
        self.r_q24, self.d_q24 = r, d
        self.m_q16, self.i_q16 = c["mass_kg"], c["inertia_kgm2"]
        self.md_q16 = fx.rshift_round(c["mass_kg"] * d, 24)          # m * d
        self.r_over_half_track_q24 = fx.div_round(r << 24, half_track)
        self.tau_limit_q16 = c["torque_limit_nm"]
        self.enc_mask = (1 << bits) - 1
        self.enc_half = 1 << (bits - 1)
        self.period_us = dt
        self.classical = (c["kc_x"], c["kc_y"], c["kc_th"], c["kd"])
        # metres of travel per count, Q48: 2*pi*r / counts_per_rev
        self.m_per_count_q48 = fx.div_round(fx.TWO_PI_Q62 * r, cpr << 38)
        # heading per count of wheel difference, in 48-bit angle units: r / (cpr * 2R) turns
        self.th48_per_count = fx.div_round(r << 48, cpr * 2 * half_track)
        # v = sum(dr+dl) * KV >> 32 and omega = sum(dr-dl) * KW >> 32 over the window, Q16
        self.kv = fx.div_round(self.m_per_count_q48 * _US, 2 * w * dt)
        self.kw = fx.div_round((self.m_per_count_q48 * _US) << 24, 2 * half_track * w * dt)
        self.rate_q16 = fx.div_round(_US << 16, dt)                   # 1/dt, for dv_c/dt
        self.max_wheel_q16 = c.get("max_wheel_speed_rad_s", 0)        # 0: no limit
        self._units = (cpr, dt, w)
        # what the tick reads, in one tuple (one attribute lookup per tick)
        self.tick_consts = (self.enc_mask, self.enc_half, self.period_us, self.kv, self.kw,
                            self.th48_per_count, self.m_per_count_q48, self.rate_q16,
                            self.m_q16, self.i_q16, self.md_q16, self.r_q24,
                            self.r_over_half_track_q24, self.tau_limit_q16)

    def wheel_units(self, q16: int) -> int:
        """A wheel speed (Q16 rad/s) in the units the tick measures wheels in: twice the
        wheel's counts over the speed window (sum_s + sum_d is the right wheel's)."""
        cpr, dt, w = self._units
        return fx.div_round((q16 * cpr * dt * w * 2) << 46, fx.TWO_PI_Q62 * _US)


_EX, _KX, _VC, _V, _TAU = (TRACE_COLUMNS.index(c) for c in ("ex", "kx", "vc", "v", "tau_r"))
_CRC = wire.CRC_TABLE
_sincos = fx.sincos_q30
_body_error, _kinematic = laws.body_error, laws.kinematic
_acceleration, _computed_torque = laws.acceleration, laws.computed_torque
_pack_torque = wire.pack_torque
_TWO_PI_Q29 = fx.TWO_PI_Q29
_HALF_BAM = fx.HALF_BAM
_ENC_CRC0 = wire.ID_CRC_STATE[wire.WHEEL_ENC]
_INV_2PI = fx.INV_TWO_PI_Q36
_B = fx.OVF_BIAS
_shape, _outside, _brake = supervision.shape_torque, supervision.outside_window, \
    supervision.brake_torque
_STILL_TICKS = 20        # controlled stop: neither wheel more than a count from where it was
                         # this many periods ago is standstill (under 0.5 mm/s), then zero


def _seg_value(v0_q32: int, a_q32: int, t_qus: int) -> int:
    """A segment's velocity at t (in quarter microseconds), Q32."""
    return v0_q32 + (a_q32 * t_qus * 2 + 4 * _US) // (8 * _US)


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
        self.state = STATE_DISARMED
        self.fault = FAULT_BAD_TABLE if self.cal is None else FAULT_NONE
        self.mode = self.config.mode
        self.sat = fx.Saturator()
        # counters
        self.ticks = 0                # control ticks run while ARMED, over the node's life
        self.drops = 0                # frames dropped: length, CRC, repeated counter, content
        # duplicate: the counter of the last accepted frame of that id again (the same frame
        # twice); counter: a step beyond max_counter_jump (out of order)
        self.drop_reasons = {"length": 0, "crc": 0, "duplicate": 0, "counter": 0, "content": 0}
        self.lost = 0                 # frames missing according to counter jumps
        self.pose_rejected = 0        # pose fixes outside the gate
        self._pose_outliers = 0       # ... of them in a row
        self.ignored = 0              # frames of the protocol's ids the firmware does not receive
        self.foreign = 0              # ... and of ids outside the protocol (another node's)
        self.max_lag_us = 0           # the largest encoder lag of the node's life (lag_us)
        self.faults = 0               # entries into FAULT
        self.fault_history: list[int] = []
        self.stopping = False         # FAULT with a controlled stop under way
        self.stop_result = None       # how the last controlled stop ended
        self.stop_periods = 0         # ... after this many control periods of braking
        self._rx_cnt: dict[int, tuple[int, int]] = {}   # id -> (last counter, when)
        self._rx_cand: dict[int, int] = {}   # a rejected counter that may start a new run
        self._tx_cnt = [0] * 2048
        # inputs kept while disarmed
        self.origin = (0, 0, 0)       # REF_ORIGIN raw X, Y, TH
        self.origin_set = True        # the world origin until a RESET_REF asks for a new one
        self.last_fix = None          # last POSE_FIX raw (X, Y, TH)
        self.queue: deque = deque()
        self.next_seq = 0
        self._pending_a = None        # (SEQ, DUR, V_R, W_R) waiting for its REF_SEG_B
        self._last_status_us = None
        self._last_enc_us = 0
        self._last_echo = 0
        self._row = False
        self._reset_run()

    # --- public -----------------------------------------------------------------------------

    def on_frame(self, arb_id: int, data, now_us: int) -> list[tuple[int, bytes]]:
        """Handle one received frame; returns the frames to send, in order. Never raises for
        any id or byte content (bad frames are dropped and counted)."""
        self._row = False
        if arb_id == wire.WHEEL_ENC and len(data) == 8:
            # the every-tick frame, decoded without the generic field loop
            t = _CRC
            c = t[t[t[t[t[t[t[_ENC_CRC0 ^ data[1]] ^ data[2]] ^ data[3]] ^ data[4]] ^ data[5]]
                    ^ data[6]] ^ data[7]]
            if data[0] != c ^ 0xFF:
                self._drop("crc")
                return []
            cnt = data[1] & 0xF
            sig = None
        else:
            handler = _HANDLERS.get(arb_id)
            if handler is None:
                if arb_id in wire.FRAMES:
                    self.ignored += 1       # the protocol's, for another node
                else:
                    self.foreign += 1       # no node of the protocol sends it (a babbler)
                return []
            try:
                cnt, sig = wire.unpack(arb_id, data)
            except wire.WireError as exc:
                self._drop(exc.reason)
                return []
        last = self._rx_cnt.get(arb_id)
        step = 1
        if last is not None and now_us - last[1] <= self.config.counter_timeout_us:
            step = (cnt - last[0]) & 0xF
            if step == 0:
                self._drop("duplicate")
                return []
            if step > self.config.max_counter_jump:
                # behind us (a reordered or replayed frame) or too far ahead to trust:
                # dropped; two in a row that follow each other mean the sender restarted
                cand = self._rx_cand.get(arb_id)
                self._rx_cand[arb_id] = cnt
                if cand is None or (cnt - cand) & 0xF != 1:
                    self._drop("counter")
                    return []
                step = 1
            else:
                self.lost += step - 1
        self._rx_cand.pop(arb_id, None)
        self._rx_cnt[arb_id] = (cnt, now_us)
        if sig is None:
            return self._on_enc(cnt, data[2] | (data[3] << 8) | (data[4] << 16),
                                data[5] | (data[6] << 8) | (data[7] << 16), now_us, step)
        return handler(self, cnt, sig, now_us)

    def on_timer(self, now_us: int) -> list[tuple[int, bytes]]:
        """Call often (the node does every few ms): the stale-encoder check and 10 Hz status."""
        out = []
        stale_us = self.config.stale_ticks * self.cal.period_us if self.cal else 0
        if self.stopping and now_us - self._last_enc_us > stale_us:
            self._end_stop("stale encoder")     # no speed to brake on: let go
            out.append(self._torque_frame(self._last_echo, 0, 0))
        if self.state == STATE_ARMED:
            # from arming on: a run whose tick 0 never comes (a bus starved from the start)
            # is stale too, not armed for ever
            if now_us - self._last_enc_us > stale_us:
                self._enter_fault(FAULT_STALE_ENCODER)
                out.append(self._torque_frame(self._last_echo, 0, 0))
                out.extend(self._status_frames())
                self._last_status_us = now_us
                return out
        # 10 Hz status while not running: DISARMED, FAULT, and ARMED before tick 0 (so that
        # a peer that missed the ARMED frame still learns it)
        if (self.state != STATE_ARMED or self.run_tick == 0) and (
                self._last_status_us is None
                or now_us - self._last_status_us >= self.config.status_period_us):
            self._last_status_us = now_us
            out.extend(self._status_frames())
        return out

    def enter_fault(self, code: int, now_us: int) -> list[tuple[int, bytes]]:
        """Enter FAULT with `code` from outside the core (the CiA 402 profile: a drive's
        EMCY); returns the status frames to send. Already in FAULT: nothing (the first
        cause is kept)."""
        if self.state == STATE_FAULT:
            return []
        self._enter_fault(code)
        self._last_status_us = now_us
        return self._status_frames()

    def trace_row(self):
        """The trace row (TRACE_COLUMNS, all ints, Q16 of SI units, angles wrapped to
        (-pi, pi]; the three bus counters at the end are counts and microseconds) of the
        control tick the last on_frame call ran, or None if that call ran no control tick
        (only ARMED ticks, and the tick that faulted, have rows)."""
        if not self._row:
            return None
        r = self.last
        r16, rad = fx.rshift_round, fx.bam_to_rad_q16
        return (r[0], r[1], r[2], r[3], r16(r[4], 16), r16(r[5], 16), rad(r[6] >> 16),
                r16(r[7], 16), r16(r[8], 16), rad(r[9] >> 16)) + r[10:] + (
                    self.drops, self.foreign, self.lag_us)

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
        if self.seg is None:
            return (0, 0)
        _, v0, w0, a, alpha = self.seg
        t4 = 4 * self.seg_t
        return ((_seg_value(v0, a, t4) + (1 << 15)) >> 16,
                (_seg_value(w0, alpha, t4) + (1 << 15)) >> 16)

    def summary(self) -> str:
        hist = ",".join(FAULT_NAMES[f] for f in self.fault_history[-5:]) or "none"
        return (f"ticks={self.ticks} drops={self.drops} "
                f"(duplicates={self.drop_reasons['duplicate']}) lost={self.lost} "
                f"foreign={self.foreign} max_lag_us={self.max_lag_us} "
                f"pose_rejected={self.pose_rejected} faults={self.faults} "
                f"({hist}) overflows={self.sat.count} state={STATE_NAMES[self.state]}"
                + (f" fault={FAULT_NAMES[self.fault]}" if self.fault != FAULT_NONE else "")
                + (f" stop={self.stop_result or 'braking'} after {self.stop_periods} periods"
                   if self.stop_result or self.stopping else ""))

    # --- frames in --------------------------------------------------------------------------

    def _drop(self, why: str) -> None:
        self.drops += 1
        self.drop_reasons[why] += 1

    def _on_cmd(self, cnt, sig, now_us):
        cmd, mode = sig["CMD"], sig["MODE"]
        if cmd in (CMD_ARM, CMD_REARM) and mode not in (MODE_FUZZY, MODE_CLASSICAL):
            self._drop("content")
            return []
        before = (self.state, self.fault, self.mode)
        out = []
        if cmd == CMD_DISARM:
            if self.state == STATE_ARMED:
                self.state = STATE_DISARMED
        elif cmd == CMD_ARM or cmd == CMD_REARM:
            if self.state == STATE_FAULT and cmd == CMD_REARM:
                if self.stopping:
                    self._end_stop("rearmed")
                self.state = STATE_DISARMED
                self.fault = FAULT_NONE
            if self.state == STATE_DISARMED:
                self.mode = mode
                self._try_arm(now_us)
        elif cmd == CMD_RESET_REF:
            if self.state != STATE_ARMED:
                self.queue.clear()
                self.next_seq = 0
                self._pending_a = None
                self.origin_set = False     # a new reference: its REF_ORIGIN before ARM
                out.append(self._ack_frame())
        else:
            self._drop("content")
            return []
        # a state change, or an ARM not acted on (the sender learns it at once, and may try
        # again once what was missing arrived)
        if (self.state, self.fault, self.mode) != before or (
                cmd in (CMD_ARM, CMD_REARM) and self.state != STATE_ARMED):
            out.extend(self._status_frames())
            self._last_status_us = now_us
        return out

    def _try_arm(self, now_us: int) -> None:
        if self.cal is None or not self.queue or not self.origin_set:
            # stays DISARMED (FAULT says BAD_TABLE when that is why): without a segment, or
            # an ARM that overtook the REF_ORIGIN of a reset reference (a controller that
            # sends the lowest id first puts FW_CMD 0x010 ahead of REF_ORIGIN 0x220)
            return
        self.state = STATE_ARMED
        self._reset_run()
        self._last_enc_us = now_us
        self._rx_cnt.pop(wire.WHEEL_ENC, None)   # the first WHEEL_ENC after arming is tick 0
        self._rx_cand.pop(wire.WHEEL_ENC, None)

    def _on_enc(self, cnt, enc_r, enc_l, now_us, periods=1):
        self._last_echo = cnt
        if self.stopping:
            return self._stop_tick(cnt, enc_r, enc_l, now_us, periods)
        if self.state != STATE_ARMED:
            return [self._torque_frame(cnt, 0, 0)]
        since = now_us - self._last_enc_us
        self._last_enc_us = now_us
        if since > self.config.stale_ticks * self.cal.period_us:   # tick 0 included
            self._enter_fault(FAULT_STALE_ENCODER)
            return [self._torque_frame(cnt, 0, 0)] + self._status_frames()
        if self._lag_limit_us and self.run_tick > 0:
            # the encoder lag: how much later than the periods they stand for the frames
            # have come since tick 0, never below zero (a constant delay is no lag; a frame
            # early after a late one makes up for it). A bus that cannot carry the loop
            # delivers them ever later, in order, with no frame lost: no other check sees it
            lag = self.lag_us + since - periods * self._lag_due_us
            self.lag_us = max(lag, 0)
            self.max_lag_us = max(self.max_lag_us, lag)
            if lag > self._lag_limit_us:
                self.run_period += periods        # the fault's trace row is this frame's
                return self._fault_tick(cnt, FAULT_ENCODER_LAG)
        return self._tick(cnt, enc_r, enc_l, periods)

    def _on_pose(self, cnt, sig, now_us):
        fix = (sig["X"], sig["Y"], sig["TH"])
        self.last_fix = fix                 # the start pose of the next run's tick 0
        if self.state == STATE_ARMED and self.run_tick > 0:
            if self._outlier(fix):
                self.pose_rejected += 1
                self._pose_outliers += 1
                if self._pose_outliers >= self.config.pose_gate_limit:
                    self._enter_fault(FAULT_POSE_LOST)
                return []
            self._pose_outliers = 0
            self._fuse(fix)
        return []

    def _outlier(self, fix) -> bool:
        """A fix farther than pose_gate_mm from the estimate in x or y (the Chebyshev
        distance: no square root) is a sensor glitch, not a disturbance: the paper's noise
        moves the robot centimetres, a glitch moves the fix metres."""
        gate = self.config.pose_gate_mm
        if gate == 0:
            return False
        lim = (gate << 32) // 1000                 # Q32 m, the estimate's format
        return abs((fix[0] << 20) - self.x) > lim or abs((fix[1] << 20) - self.y) > lim

    def _on_origin(self, cnt, sig, now_us):
        if self.state == STATE_ARMED:
            self._drop("content")     # the reference origin only changes between runs
            return []
        self.origin = (sig["X"], sig["Y"], sig["TH"])
        self.origin_set = True
        return []

    def _on_seg_a(self, cnt, sig, now_us):
        self._pending_a = (sig["SEQ"], sig["DUR"], sig["V_R"], sig["W_R"])
        return []

    def _on_seg_b(self, cnt, sig, now_us):
        a = self._pending_a
        self._pending_a = None
        seq = sig["SEQ"]
        if a is None or a[0] != seq or seq != self.next_seq \
                or len(self.queue) >= self.config.queue_depth:
            self._drop("content")
            return [self._ack_frame()]        # tells the sender what is expected next
        _, dur, v, w = a
        self.queue.append((dur * 1000, v << 20, w << 20, sig["A_R"] << 20, sig["ALPHA_R"] << 20))
        self.next_seq = (seq + 1) & 0xF
        return [self._ack_frame()]

    # --- the control tick -------------------------------------------------------------------

    def _reset_run(self) -> None:
        """State of one armed run; tick 0 (the first WHEEL_ENC after arming) fills it."""
        self.run_tick = 0             # WHEEL_ENC frames handled in this run
        self.run_period = 0           # control periods since tick 0 (more if frames were lost)
        self.x = self.y = 0           # Q32 m
        self.th = 0                   # 48-bit angle
        self.xr = self.yr = 0
        self.thr = 0
        self.seg = None               # (dur_us, v0, w0, a, alpha), Q32
        self.seg_t = 0                # microseconds into seg
        self._pend = None             # pose-fix correction still to apply (x, y, th, ticks)
        self._pose_outliers = 0
        self.enc = (0, 0)
        w = self.config.speed_window
        self._win_s = [0] * w
        self._win_d = [0] * w
        self._win_i = 0
        self._sum_s = self._sum_d = 0
        self.vc_prev = self.wc_prev = 0
        self._track_us = 0            # time the position error has been outside the window
        self.lag_us = 0               # how far the WHEEL_ENC stream is behind the node's clock
        self.last = (0,) * _ROW_COLUMNS   # the last tick's row, pose in Q32 / 48-bit

    def _start_run(self, enc_r: int, enc_l: int) -> None:
        self.enc = (enc_r, enc_l)
        fx_, fy, fth = self.last_fix if self.last_fix is not None else (0, 0, 0)
        self.x, self.y, self.th = fx_ << 20, fy << 20, (fth << 36) & MASK48
        ox, oy, oth = self.origin
        self.xr, self.yr, self.thr = ox << 20, oy << 20, (oth << 36) & MASK48
        self.seg = self.queue.popleft()
        self.seg_t = 0
        self._skip_finished_segments()

    def _skip_finished_segments(self) -> None:
        while self.seg_t >= self.seg[0] and self.queue:
            self.seg = self.queue.popleft()
            self.seg_t = 0

    def _advance_reference(self, us: int) -> bool:
        """Integrate the reference over `us` microseconds; False on an underrun.

        Within a segment v and omega are linear in time, so the heading increment is exact
        (omega at the step's middle times the step) and the position uses the midpoint rule
        (v and heading at the middle): error ~ v omega**2 dt**3 / 24 per step, below 1e-12 m
        at 1 ms."""
        while us > 0:
            dur, v0, w0, a, alpha = self.seg
            t = self.seg_t
            if t >= dur:
                if self.queue:
                    self.seg = self.queue.popleft()
                    self.seg_t = 0
                    continue
                policy = self.config.ref_end
                if policy == "fault":
                    return False
                if policy == "hold":
                    self.seg = (_FOREVER_US, _seg_value(v0, a, 4 * dur),
                                _seg_value(w0, alpha, 4 * dur), 0, 0)
                else:
                    self.seg = (_FOREVER_US, 0, 0, 0, 0)
                self.seg_t = 0
                continue
            s = us if us < dur - t else dur - t
            if a or alpha:                                   # velocities at the step's middle
                tm = 2 * t + s
                v_mid = v0 + (a * tm + _US) // _2US          # Q32
                w_mid = w0 + (alpha * tm + _US) // _2US
            else:
                v_mid, w_mid = v0, w0
            # heading step: Q32 rad (|w| < 8 rad/s, s <= 15 periods: < 2**29) times
            # 2**36 / 2pi stays inside an int64; 48-bit angle = turns * 2**48
            dth = ((w_mid * s + _HALF_US) // _US * _INV_2PI + _R19) >> 20
            sn, cs = _sincos(((self.thr + (dth >> 1)) & MASK48) >> 16)
            dist = (v_mid * s + _HALF_US) // _US             # Q32 m
            self.xr += (dist * cs + _R29) >> 30
            self.yr += (dist * sn + _R29) >> 30
            self.thr = (self.thr + dth) & MASK48
            self.seg_t = t + s
            us -= s
        return True

    def _fuse(self, fix) -> None:
        """Complementary correction towards an absolute pose fix (Q12 m, 12-bit angle):
        q += g (fix - q), at once or spread over pose_spread_ticks ticks (a step in q would
        otherwise go through the one-tick dv_c/dt of law (19) as a torque spike)."""
        while self._pend is not None:           # finish the previous fix's correction first
            self._apply_pending()
        g = self.config.pose_gain_q16
        cx = ((fix[0] << 20) - self.x) * g >> 16
        cy = ((fix[1] << 20) - self.y) * g >> 16
        d = ((fix[2] << 36) - self.th) & MASK48
        if d >= _HALF48:
            d -= 1 << 48
        self._pend = (cx, cy, d * self.config.pose_gain_theta_q16 >> 16,
                      self.config.pose_spread_ticks)
        if self.config.pose_spread_ticks == 1:
            self._apply_pending()

    def _apply_pending(self) -> None:
        """One tick's share of the pending correction; the last share is what is left."""
        cx, cy, cth, k = self._pend
        px, py, pth = cx // k, cy // k, cth // k
        self.x += px
        self.y += py
        self.th = (self.th + pth) & MASK48
        self._pend = None if k == 1 else (cx - px, cy - py, cth - pth, k - 1)

    def _tick(self, echo: int, enc_r: int, enc_l: int, periods: int = 1):
        """One control tick. `periods` > 1 when WHEEL_ENC frames were lost (the counter
        jumped by that much): the reference advances by that many periods, the encoder
        delta is spread over that many speed-window slots and dv_c/dt is taken over them."""
        (mask, half, period_us, kv, kw, th48_per_count, m_per_count, rate_q16, m_q16, i_q16,
         md_q16, r_q24, r_over_half_track, lim) = self.cal.tick_consts
        first = self.run_tick == 0
        queued = len(self.queue)
        self.run_tick += 1
        self.ticks += 1
        if first:
            self._start_run(enc_r, enc_l)
            dr = dl = 0
        else:
            pr, pl = self.enc
            dr = ((enc_r - pr + half) & mask) - half       # wrap-safe counter deltas
            dl = ((enc_l - pl + half) & mask) - half
            self.enc = (enc_r, enc_l)
            lim_counts = self.config.max_counts_per_tick * periods
            if dr > lim_counts or -dr > lim_counts or dl > lim_counts or -dl > lim_counts:
                return self._fault_tick(echo, FAULT_ENCODER_JUMP)
            self.run_period += periods
            if not self._advance_reference(period_us * periods):
                return self._fault_tick(echo, FAULT_REF_UNDERRUN)
            if self.seg_t >= self.seg[0]:
                self._skip_finished_segments()

        # measured speeds: mean over the last speed_window ticks
        s1, d1 = dr + dl, dr - dl
        if periods == 1:
            i = self._win_i
            self._sum_s += s1 - self._win_s[i]
            self._sum_d += d1 - self._win_d[i]
            self._win_s[i] = s1
            self._win_d[i] = d1
            self._win_i = i + 1 if i + 1 < len(self._win_s) else 0
        else:
            self._spread_into_window(s1, d1, periods)
        v = (self._sum_s * kv + (1 << 31)) >> 32
        w = (self._sum_d * kw + (1 << 31)) >> 32

        # odometry of P (eq. 7), heading at the middle of the step
        if s1 or d1:
            dth = d1 * th48_per_count
            sn, cs = _sincos(((self.th + (dth >> 1)) & MASK48) >> 16)
            ds = (s1 * m_per_count + (1 << 16)) >> 17                  # Q32 m
            self.x += (ds * cs + (1 << 29)) >> 30
            self.y += (ds * sn + (1 << 29)) >> 30
            self.th = (self.th + dth) & MASK48

        if self._pend is not None:
            self._apply_pending()

        # reference velocities at this tick (linear in the segment's time)
        _, v0, w0, a, alpha = self.seg
        t2 = 2 * self.seg_t
        vr = (v0 + (a * t2 + _US) // (2 * _US) + (1 << 15)) >> 16
        wr = (w0 + (alpha * t2 + _US) // (2 * _US) + (1 << 15)) >> 16

        # body-frame error e = R(theta)^T (q_r - q), e_theta wrapped to (-pi, pi]
        th = self.th
        ex, ey, o1 = _body_error((self.xr - self.x + (1 << 15)) >> 16,
                                     (self.yr - self.y + (1 << 15)) >> 16, th >> 16)
        eth_bam = ((self.thr - th) & MASK48) >> 16
        eth = ((eth_bam - (1 << 32) if eth_bam > _HALF_BAM else eth_bam) * _TWO_PI_Q29
               + (1 << 44)) >> 45                                  # fx.bam_to_rad_q16

        if self.mode == MODE_FUZZY:
            kx, ky, kth, kd = self.artifact.gains(ex if ex >= 0 else -ex,
                                                  ey if ey >= 0 else -ey, eth)
        else:
            kx, ky, kth, kd = self.cal.classical

        vc, wc, o2 = _kinematic(ex, ey, eth_bam, vr, wr, kx, ky, kth)
        if first:                 # no previous v_c: no feed-forward on tick 0
            self.vc_prev, self.wc_prev = vc, wc
        uv, uw, o3 = _acceleration(vc, wc, self.vc_prev, self.wc_prev, v, w, kd,
                                   rate_q16 if periods == 1 else rate_q16 // periods)
        self.vc_prev, self.wc_prev = vc, wc
        tau_r, tau_l, o4 = _computed_torque(uv, uw, v, w, m_q16, i_q16, md_q16, r_q24,
                                            r_over_half_track)
        tau_r = -lim if tau_r < -lim else lim if tau_r > lim else tau_r
        tau_l = -lim if tau_l < -lim else lim if tau_l > lim else tau_l
        sup = self.sup
        stop = FAULT_NONE
        if sup.top:                   # the wheel-speed limit (docs/safety.md)
            sr, sl = self._sum_s + self._sum_d, self._sum_s - self._sum_d
            if sr > sup.over or -sr > sup.over or sl > sup.over or -sl > sup.over:
                stop = FAULT_OVERSPEED
            tau_r = _shape(tau_r, sr, sup)
            tau_l = _shape(tau_l, sl, sup)
        if _outside(ex, ey, sup.window2):
            self._track_us += period_us * periods
            if self._track_us > sup.window_us:
                stop = stop or FAULT_TRACKING_LOST
        else:
            self._track_us = 0

        self.last = (self.run_period, STATE_ARMED, self.mode, self.fault, self.x, self.y,
                     th, self.xr, self.yr, self.thr, ex, ey, eth, kx, ky, kth, kd,
                     vc, wc, v, w, tau_r, tau_l)
        self._row = True
        if o1 | o2 | (((v + _B) | (w + _B) | (vr + _B) | (wr + _B)) >> 32):
            # the state or the error left its range: nothing downstream can be trusted
            self.sat.count += 1
            return self._fault_tick(echo, FAULT_OVERFLOW)
        if stop:
            return self._stop_fault_tick(echo, stop)
        if o3 | o4:
            # u or tau before the drive limit beyond int32 (a C port holds these Q16
            # products in 64-bit accumulators): the torque is clipped to the limit above,
            # exactly, so this is saturation, counted, not a fault; far from the path the
            # robot must still be driven back at full torque
            self.sat.count += 1
        c = self._tx_cnt[wire.TORQUE_CMD]
        self._tx_cnt[wire.TORQUE_CMD] = (c + 1) & 0xF
        out = [(wire.TORQUE_CMD, _pack_torque(c, echo, (tau_r * 1000 + (1 << 15)) >> 16,
                                              (tau_l * 1000 + (1 << 15)) >> 16))]
        if (self.run_tick - 1) % self.config.telemetry_every == 0:
            out.extend(self._status_frames())          # FW_STATUS and REF_ACK
            out.append(self._telem_e())
            out.append(self._telem_k())
        elif len(self.queue) != queued:
            out.append(self._ack_frame())               # a segment started: a slot is free
        return out

    def _spread_into_window(self, s1: int, d1: int, periods: int) -> None:
        """A delta over several periods, as that many per-period entries of the window."""
        n = len(self._win_s)
        for k in range(periods, 0, -1):
            ps, pd = s1 // k, d1 // k          # the parts add up to the whole delta
            s1 -= ps
            d1 -= pd
            i = self._win_i
            self._sum_s += ps - self._win_s[i]
            self._sum_d += pd - self._win_d[i]
            self._win_s[i] = ps
            self._win_d[i] = pd
            self._win_i = i + 1 if i + 1 < n else 0

    def _fault_tick(self, echo: int, code: int):
        """End a tick in FAULT: zero torque, the status at once, a trace row with the code."""
        self._enter_fault(code)
        r = self.last
        self.last = (self.run_period, self.state, self.mode, self.fault, self.x, self.y,
                     self.th, self.xr, self.yr, self.thr) + r[_EX:_TAU] + (0, 0)
        self._row = True
        return [self._torque_frame(echo, 0, 0)] + self._status_frames()

    def _stop_fault_tick(self, echo: int, code: int):
        """End a tick in FAULT with a controlled stop: this tick's torque is already the
        brake's; the trace row (the run's last) carries it."""
        self._enter_fault(code)
        self.stopping = True
        self.stop_result = None
        self.stop_periods = 0
        self._stop_us = 0
        self._still = 0
        self._still_at = self.enc
        sup = self.sup
        tr = _brake(self._sum_s + self._sum_d, sup)
        tl = _brake(self._sum_s - self._sum_d, sup)
        r = self.last
        self.last = (self.run_period, self.state, self.mode, self.fault, self.x, self.y,
                     self.th, self.xr, self.yr, self.thr) + r[_EX:_TAU] + (tr, tl)
        self._row = True
        return [self._torque_frame(echo, (tr * 1000 + (1 << 15)) >> 16,
                                   (tl * 1000 + (1 << 15)) >> 16)] + self._status_frames()

    def _stop_tick(self, echo: int, enc_r: int, enc_l: int, now_us: int, periods: int):
        """One tick of the controlled stop (FAULT): each wheel braked against its measured
        speed within the torque limit until both stand still for _STILL_TICKS periods, then
        zero torque. Ends early, with zero torque, on a stale or implausible encoder or
        after stop_timeout_ms. No trace row (the run ended at the fault)."""
        late = now_us - self._last_enc_us > self.config.stale_ticks * self.cal.period_us
        self._last_enc_us = now_us
        mask, half = self.cal.enc_mask, self.cal.enc_half
        pr, pl = self.enc
        dr = ((enc_r - pr + half) & mask) - half
        dl = ((enc_l - pl + half) & mask) - half
        self.enc = (enc_r, enc_l)
        lim_counts = self.config.max_counts_per_tick * periods
        if late or dr > lim_counts or -dr > lim_counts or dl > lim_counts or -dl > lim_counts:
            self._end_stop("stale encoder" if late else "encoder jump")
            return [self._torque_frame(echo, 0, 0)]
        self._spread_into_window(dr + dl, dr - dl, periods)
        sr, sl = self._sum_s + self._sum_d, self._sum_s - self._sum_d
        sup = self.sup
        self.stop_periods += periods
        self._stop_us += self.cal.period_us * periods
        # standstill: neither wheel more than one count (an edge it may sit on) away from
        # where it was _STILL_TICKS periods ago
        qr, ql = self._still_at
        mr = ((enc_r - qr + half) & mask) - half
        ml = ((enc_l - ql + half) & mask) - half
        if -1 <= mr <= 1 and -1 <= ml <= 1:
            self._still += periods
        else:
            self._still = 0
            self._still_at = (enc_r, enc_l)
        if self._still >= _STILL_TICKS:
            self._end_stop("standstill")
            return [self._torque_frame(echo, 0, 0)]
        if self._stop_us > sup.stop_us:
            self._end_stop("timeout")
            return [self._torque_frame(echo, 0, 0)]
        tr, tl = _brake(sr, sup), _brake(sl, sup)
        return [self._torque_frame(echo, (tr * 1000 + (1 << 15)) >> 16,
                                   (tl * 1000 + (1 << 15)) >> 16)]

    def _end_stop(self, why: str) -> None:
        self.stopping = False
        self.stop_result = why

    def _enter_fault(self, code: int) -> None:
        self.state = STATE_FAULT
        self.fault = code
        self.faults += 1
        self.fault_history.append(code)

    # --- frames out -------------------------------------------------------------------------

    def _next_cnt(self, arb_id: int) -> int:
        c = self._tx_cnt[arb_id]
        self._tx_cnt[arb_id] = (c + 1) & 0xF
        return c

    def _torque_frame(self, echo: int, tau_r_mnm: int, tau_l_mnm: int):
        return (wire.TORQUE_CMD, wire.pack_torque(self._next_cnt(wire.TORQUE_CMD), echo,
                                                  tau_r_mnm, tau_l_mnm))

    def _ack_frame(self):
        q = len(self.queue)
        word = (self._next_cnt(wire.REF_ACK) << 8) | (self.next_seq << 12) \
            | ((self.config.queue_depth - q) << 16) | (q << 24)
        return (wire.REF_ACK, wire.seal(wire.REF_ACK, 4, word))

    def _status_frames(self):
        drops = self.drops if self.drops < 0xFFFF else 0xFFFF
        ovf = self.sat.count if self.sat.count < 0xFFFF else 0xFFFF
        word = (self._next_cnt(wire.FW_STATUS) << 8) | (self.state << 12) | (self.mode << 14) \
            | (self.fault << 16) | (drops << 24) | (ovf << 40) | ((self.run_tick & 0xFF) << 56)
        return [(wire.FW_STATUS, wire.seal(wire.FW_STATUS, 8, word)), self._ack_frame()]

    def _telem_e(self):
        ex, ey, _ = self.e
        sh = 16 - wire.TELEM_E_BITS
        ex = fx.clamp(fx.rshift_round(ex, sh), -32768, 32767) & 0xFFFF
        ey = fx.clamp(fx.rshift_round(ey, sh), -32768, 32767) & 0xFFFF
        eth = (((((self.thr - self.th) & MASK48) >> 16) + (1 << 15)) >> 16) & 0xFFFF
        word = (self._next_cnt(wire.FW_TELEM_E) << 8) | (ex << 16) | (ey << 32) | (eth << 48)
        return (wire.FW_TELEM_E, wire.seal(wire.FW_TELEM_E, 8, word))

    def _telem_k(self):
        sh = 16 - wire.TELEM_K_BITS
        word = self._next_cnt(wire.FW_TELEM_K) << 8
        for g, start in zip(self.gains, (12, 25, 38, 51)):
            word |= fx.clamp(fx.rshift_round(g, sh), 0, 8191) << start
        return (wire.FW_TELEM_K, wire.seal(wire.FW_TELEM_K, 8, word))


_HANDLERS = {
    wire.FW_CMD: Firmware._on_cmd,
    wire.WHEEL_ENC: None,            # decoded inline in on_frame
    wire.POSE_FIX: Firmware._on_pose,
    wire.REF_ORIGIN: Firmware._on_origin,
    wire.REF_SEG_A: Firmware._on_seg_a,
    wire.REF_SEG_B: Firmware._on_seg_b,
}
