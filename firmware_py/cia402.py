"""The CANopen CiA 402 drive profile: the firmware as the master of two wheel drives in
cyclic synchronous torque mode (CST, 0x6060 = 10). Integer-only, like the rest of firmware_py.

This is an adapter around the controller core (`controller.Firmware`), not a second
controller: the drives' position actual values (TPDO1, 0x6064, int32 counts) become the
encoder counts of one control tick, and the tick's wheel torques (Q16 N*m) become the
target torque of each drive (RPDO1, 0x6071, per mille of the rated torque 0x6076). The
harness frames of protocol/robot.dbc (reference segments, FW_CMD, POSE_FIX, FW_STATUS,
telemetry) stay on the same bus and go to and from the core unchanged.

The object dictionary this code relies on is protocol/wheel_drive.eds (checked by
tests/test_cia402_eds.py):

    RPDO1 0x200+id  controlword 0x6040 (u16), target torque 0x6071 (i16)    every SYNC
    TPDO1 0x180+id  statusword 0x6041 (u16), position actual 0x6064 (i32)   every SYNC
    TPDO2 0x280+id  velocity actual 0x606C (i32, counts/s)                  every Nth SYNC
    EMCY  0x080+id  error code (u16), error register (u8), 5 bytes vendor data
    SDO   0x600+id / 0x580+id, expedited only (every object used fits 4 bytes)

Start-up (`Cia402Master`): per axis an SDO sequence writes 0x6060 = 10, the cycle period
0x1006, the max torque 0x6072 and the TPDO2 rate 0x1801:02, and reads back 0x6061 (must
be 10), the rated torque 0x6076 and the encoder resolution 0x608F (must equal the
calibration: a drive that disagrees would be driven with the wrong scale, so it is refused
with a message naming the object). Unanswered SDOs are retried (a drive that boots later
is waited for). Then NMT start (0x01) for each node, and the SYNC producer runs.

The clock: the firmware is the SYNC producer. Each cycle: SYNC; the drives sample and
answer TPDO1 (and TPDO2 when due); when both axes' TPDO1 of that SYNC are in, one control
tick runs and RPDO1 goes to each axis; FW_CMD frames received during the cycle are handed
to the core after the RPDOs, so that an ARM takes effect from the next SYNC on (the plant
emulation starts its scenario clock on the first SYNC after FW_STATUS(ARMED): both sides
count the same tick 0). With `lockstep=True` the drives' answers pace the SYNC: the next
one goes out when a cycle is complete (or after `tpdo_timeout_us`), at once while ARMED (a
deterministic HIL run as fast as the bus allows), not sooner than one control period later
otherwise. Without it (real drives), SYNC is produced every control period on the clock
given in, and a cycle whose TPDOs are not in by the next SYNC is missed.

Drive state machine (CiA 402 device control, statusword 0x6041): the drives are switched
to OPERATION ENABLED only for an ARM (shutdown 0x06, switch on 0x07, enable operation
0x0F), back to SWITCHED ON on DISARM (disable operation 0x07). ARM/REARM is held until
both axes report OPERATION ENABLED (or `enable_timeout_us` passes: FAULT). Any EMCY with a
non-zero error code, or an axis leaving OPERATION ENABLED while ARMED, puts the core into
FAULT (code FAULT_DRIVE): every target torque is zero from then on and the axes get quick
stop 0x02. REARM sends fault reset 0x80 (a rising edge of bit 7) to faulted axes and
enables them again.

Scaling (all integers from the calibration, `Cia402Config`):
    per mille = round(tau_q16 * 10**6 / (rated_torque_mnm * 2**16)), saturated to
                +-max_torque_permille, by a reciprocal computed once (error < 2**-12 LSB);
    encoder   = (polarity * position_actual) mod 2**counter_bits, the drive's position unit
                being one encoder count (0x608F: counts_per_rev increments per revolution).
"""
from __future__ import annotations

from . import controller as ctl
from . import fx
from . import wire

# --- CANopen identifiers (CiA 301 predefined connection set) ---------------------------------

NMT_ID = 0x000
SYNC_ID = 0x080
EMCY_BASE = 0x080
TPDO1_BASE = 0x180
RPDO1_BASE = 0x200
TPDO2_BASE = 0x280
SDO_TX_BASE = 0x580          # server (drive) -> client (firmware)
SDO_RX_BASE = 0x600          # client -> server
HEARTBEAT_BASE = 0x700       # also the boot-up message (one byte 0x00)

NMT_START, NMT_STOP, NMT_PRE_OPERATIONAL, NMT_RESET_NODE, NMT_RESET_COMMUNICATION = \
    0x01, 0x02, 0x80, 0x81, 0x82

# --- object dictionary (protocol/wheel_drive.eds) --------------------------------------------

COMM_CYCLE_PERIOD = 0x1006   # u32, microseconds between SYNCs
TPDO2_COMM = 0x1801          # sub 2: transmission type (n = every n-th SYNC)
CONTROLWORD = 0x6040
STATUSWORD = 0x6041
MODES_OF_OPERATION = 0x6060
MODES_DISPLAY = 0x6061
POSITION_ACTUAL = 0x6064
VELOCITY_ACTUAL = 0x606C
TARGET_TORQUE = 0x6071
MAX_TORQUE = 0x6072
RATED_TORQUE = 0x6076
ENCODER_RESOLUTION = 0x608F  # sub 1: encoder increments, sub 2: motor revolutions

MODE_CST = 10

# (index, sub-index, bits) in PDO order: what the firmware packs and unpacks.
RPDO1_MAPPING = ((CONTROLWORD, 0, 16), (TARGET_TORQUE, 0, 16))
TPDO1_MAPPING = ((STATUSWORD, 0, 16), (POSITION_ACTUAL, 0, 32))
TPDO2_MAPPING = ((VELOCITY_ACTUAL, 0, 32),)

# --- controlword commands and statusword states (CiA 402 device control) ---------------------

CW_DISABLE_VOLTAGE = 0x00
CW_QUICK_STOP = 0x02
CW_SHUTDOWN = 0x06
CW_SWITCH_ON = 0x07          # also "disable operation" from OPERATION ENABLED
CW_ENABLE_OPERATION = 0x0F
CW_FAULT_RESET = 0x80        # acts on the rising edge of bit 7

(NOT_READY, SWITCH_ON_DISABLED, READY_TO_SWITCH_ON, SWITCHED_ON, OPERATION_ENABLED,
 QUICK_STOP_ACTIVE, FAULT_REACTION_ACTIVE, FAULT, UNKNOWN) = range(9)
STATE_NAMES = ("NOT READY TO SWITCH ON", "SWITCH ON DISABLED", "READY TO SWITCH ON",
               "SWITCHED ON", "OPERATION ENABLED", "QUICK STOP ACTIVE",
               "FAULT REACTION ACTIVE", "FAULT", "UNKNOWN")

# statusword bit patterns: (mask, value, state), the first match wins (CiA 402 table)
_SW_PATTERNS = ((0x4F, 0x00, NOT_READY), (0x4F, 0x40, SWITCH_ON_DISABLED),
                (0x6F, 0x21, READY_TO_SWITCH_ON), (0x6F, 0x23, SWITCHED_ON),
                (0x6F, 0x27, OPERATION_ENABLED), (0x6F, 0x07, QUICK_STOP_ACTIVE),
                (0x4F, 0x0F, FAULT_REACTION_ACTIVE), (0x4F, 0x08, FAULT))

# The statusword a drive reports in each state (bit 4 voltage enabled, bit 9 remote).
STATUSWORD_OF = {NOT_READY: 0x0200, SWITCH_ON_DISABLED: 0x0240, READY_TO_SWITCH_ON: 0x0231,
                 SWITCHED_ON: 0x0233, OPERATION_ENABLED: 0x0237, QUICK_STOP_ACTIVE: 0x0217,
                 FAULT_REACTION_ACTIVE: 0x021F, FAULT: 0x0218}

# The core's fault code for "a drive reported a fault or dropped out of OPERATION ENABLED".
FAULT_DRIVE = ctl.FAULT_DRIVE

EMCY_NO_ERROR = 0x0000
EMCY_SYNC_LOSS = 0x8100      # communication, generic: our code for "no SYNC within 0x2000 ms"
EMCY_OVERTEMPERATURE = 0x4310

SDO_ABORTS = {0x05040000: "SDO protocol timed out", 0x06010000: "unsupported access",
              0x06010001: "write-only object", 0x06010002: "read-only object",
              0x06020000: "object does not exist", 0x06070010: "data type length mismatch",
              0x06090011: "sub-index does not exist", 0x06090030: "value out of range",
              0x08000000: "general error", 0x060A0023: "resource not available"}


def decode_statusword(sw: int) -> int:
    """The device-control state a statusword reports (UNKNOWN if no pattern fits)."""
    for mask, value, state in _SW_PATTERNS:
        if sw & mask == value:
            return state
    return UNKNOWN


def controlword(state: int, target: str, fault_reset: bool = False) -> int:
    """The controlword that moves an axis in `state` one step towards `target`:

    "enabled"  OPERATION ENABLED (0x06, 0x07, 0x0F; 0x80 once when fault_reset is asked)
    "idle"     SWITCHED ON at most: power stage ready, no torque (disable operation 0x07)
    "stopped"  quick stop 0x02 from OPERATION ENABLED, else disable voltage 0x00
    """
    if state in (FAULT, FAULT_REACTION_ACTIVE):
        return CW_FAULT_RESET if (fault_reset and state == FAULT) else CW_DISABLE_VOLTAGE
    if target == "enabled":
        if state == SWITCH_ON_DISABLED:
            return CW_SHUTDOWN
        if state == READY_TO_SWITCH_ON:
            return CW_SWITCH_ON
        if state in (SWITCHED_ON, OPERATION_ENABLED):
            return CW_ENABLE_OPERATION
        if state == QUICK_STOP_ACTIVE:
            return CW_QUICK_STOP          # let the stop finish (the drive then disables)
        return CW_DISABLE_VOLTAGE
    if target == "idle":
        if state in (SWITCHED_ON, OPERATION_ENABLED):
            return CW_SWITCH_ON
        if state == READY_TO_SWITCH_ON:
            return CW_SHUTDOWN
        if state == QUICK_STOP_ACTIVE:
            return CW_QUICK_STOP
        return CW_DISABLE_VOLTAGE
    if state in (OPERATION_ENABLED, QUICK_STOP_ACTIVE):
        return CW_QUICK_STOP
    return CW_DISABLE_VOLTAGE


def cob_ids(node_id: int) -> dict[str, int]:
    return {"EMCY": EMCY_BASE + node_id, "TPDO1": TPDO1_BASE + node_id,
            "RPDO1": RPDO1_BASE + node_id, "TPDO2": TPDO2_BASE + node_id,
            "SDO tx": SDO_TX_BASE + node_id, "SDO rx": SDO_RX_BASE + node_id,
            "heartbeat": HEARTBEAT_BASE + node_id}


def id_collisions(node_ids) -> list[str]:
    """COB-IDs of these nodes that protocol/robot.dbc already uses (REF_SEG_B is 0x201, the
    RPDO1 of node 1, so node 1 cannot be on a bus that carries the harness frames)."""
    out = []
    for n in node_ids:
        for name, cob in cob_ids(n).items():
            if cob in wire.FRAMES:
                out.append(f"node id {n}: its {name} COB-ID 0x{cob:03X} is {wire.FRAMES[cob][0]} "
                           f"of protocol/robot.dbc")
    return out


# --- frames ---------------------------------------------------------------------------------

def _le(value: int, size: int) -> bytes:
    return (value & ((1 << (8 * size)) - 1)).to_bytes(size, "little")


def _signed(value: int, bits: int) -> int:
    value &= (1 << bits) - 1
    return value - (1 << bits) if value >> (bits - 1) else value


def nmt_frame(command: int, node_id: int) -> tuple[int, bytes]:
    return NMT_ID, bytes((command, node_id))


def sync_frame() -> tuple[int, bytes]:
    return SYNC_ID, b""


def sdo_download(node_id: int, index: int, sub: int, value: int, size: int) -> tuple[int, bytes]:
    """Expedited SDO download (write) request of a 1..4 byte value."""
    cmd = 0x23 | ((4 - size) << 2)
    return SDO_RX_BASE + node_id, bytes((cmd, index & 0xFF, index >> 8, sub)) + _le(value, size) \
        + bytes(4 - size)


def sdo_upload(node_id: int, index: int, sub: int) -> tuple[int, bytes]:
    """SDO upload (read) request."""
    return SDO_RX_BASE + node_id, bytes((0x40, index & 0xFF, index >> 8, sub, 0, 0, 0, 0))


def parse_sdo_response(data) -> tuple[str, int, int, int]:
    """(kind, index, sub, value) of an SDO server frame: kind "download" (write confirmed,
    value 0), "upload" (expedited read, value unsigned), "abort" (value = abort code) or
    "other" (segmented or malformed: not used by this profile)."""
    if len(data) != 8:
        return "other", 0, 0, 0
    cmd = data[0]
    index = data[1] | (data[2] << 8)
    sub = data[3]
    raw = int.from_bytes(bytes(data[4:8]), "little")
    if cmd == 0x60:
        return "download", index, sub, 0
    if cmd == 0x80:
        return "abort", index, sub, raw
    if cmd & 0xE3 == 0x43:                       # upload response, expedited, size given
        size = 4 - ((cmd >> 2) & 3)
        return "upload", index, sub, raw & ((1 << (8 * size)) - 1)
    if cmd & 0xE3 == 0x42:                       # expedited, size not indicated
        return "upload", index, sub, raw
    return "other", index, sub, 0


def rpdo1_frame(node_id: int, cw: int, torque_permille: int) -> tuple[int, bytes]:
    return RPDO1_BASE + node_id, _le(cw, 2) + _le(torque_permille, 2)


def parse_tpdo1(data) -> tuple[int, int] | None:
    """(statusword, position actual) or None if the length is wrong."""
    if len(data) != 6:
        return None
    return data[0] | (data[1] << 8), _signed(int.from_bytes(bytes(data[2:6]), "little"), 32)


def parse_tpdo2(data) -> int | None:
    if len(data) != 4:
        return None
    return _signed(int.from_bytes(bytes(data), "little"), 32)


def parse_emcy(data) -> tuple[int, int] | None:
    """(error code, error register) of an EMCY frame, None if it is not 8 bytes."""
    if len(data) != 8:
        return None
    return data[0] | (data[1] << 8), data[2]


# --- configuration and scaling --------------------------------------------------------------

class Cia402Config:
    """The profile's parameters, all integers (fw-node flags; defaults from the calibration).

    node_ids             (right, left) CANopen node ids
    polarity             (right, left): +1, or -1 for a motor mounted mirrored
    rated_torque_mnm     0x6076 of the drives (mN*m): the unit of 0x6071 is 1/1000 of it
    max_torque_permille  0x6072 written to the drives and the saturation of every RPDO
    counts_per_rev       position units per wheel revolution, checked against 0x608F:01
    counter_bits         width the core's encoder difference wraps at (the calibration's)
    period_us            SYNC period = control period (the calibration's)
    velocity_every       TPDO2 (velocity actual) every n-th SYNC, 0x1801:02 (1..240)
    sdo_timeout_us       an unanswered SDO request is sent again after this long
    tpdo_timeout_us      lockstep: a cycle whose TPDO1s are not all in after this long is
                         missed (on the clock a cycle ends at the next SYNC anyway). Long:
                         TPDOs carry no SYNC number, so after a miss the late answers are
                         taken for the next cycle's, one period old.
    enable_timeout_us    ARM waits this long for OPERATION ENABLED, then FAULT
    """

    FIELDS = ("node_ids", "polarity", "rated_torque_mnm", "max_torque_permille",
              "counts_per_rev", "counter_bits", "period_us", "velocity_every",
              "sdo_timeout_us", "tpdo_timeout_us", "enable_timeout_us")

    def __init__(self, *, node_ids=(2, 3), polarity=(1, 1), rated_torque_mnm=10000,
                 max_torque_permille=1500, counts_per_rev=65536, counter_bits=24,
                 period_us=1000, velocity_every=10, sdo_timeout_us=100000,
                 tpdo_timeout_us=1000000, enable_timeout_us=500000):
        self.node_ids = tuple(node_ids)
        self.polarity = tuple(polarity)
        self.rated_torque_mnm = rated_torque_mnm
        self.max_torque_permille = max_torque_permille
        self.counts_per_rev = counts_per_rev
        self.counter_bits = counter_bits
        self.period_us = period_us
        self.velocity_every = velocity_every
        self.sdo_timeout_us = sdo_timeout_us
        self.tpdo_timeout_us = tpdo_timeout_us
        self.enable_timeout_us = enable_timeout_us

    @classmethod
    def from_calibration(cls, cal, **overrides) -> "Cia402Config":
        """Counts, counter width and period from the core's calibration; the max torque is
        the calibration's torque limit in per mille of the rated torque (rounded)."""
        rated = overrides.get("rated_torque_mnm", 10000)
        kw = {"counts_per_rev": cal.values["counts_per_rev"],
              "counter_bits": cal.values["counter_bits"], "period_us": cal.period_us}
        if rated > 0:
            kw["max_torque_permille"] = fx.div_round(cal.tau_limit_q16 * 1000000, rated << 16)
        kw.update(overrides)
        return cls(**kw)

    def problems(self) -> list[str]:
        p = []
        ids, pol = self.node_ids, self.polarity
        if len(ids) != 2 or any(not isinstance(n, int) or not 1 <= n <= 127 for n in ids):
            p.append(f"node ids must be two integers 1..127 (right,left), got {ids}")
        elif ids[0] == ids[1]:
            p.append(f"node ids must differ, got {ids[0]} twice")
        else:
            p.extend(id_collisions(ids))
        if len(pol) != 2 or any(s not in (1, -1) for s in pol):
            p.append(f"polarity must be two of +1/-1 (right,left), got {pol}")
        if not 1 <= self.rated_torque_mnm <= 1000000000:
            p.append(f"rated torque must be 1..1e9 mN*m, got {self.rated_torque_mnm}")
        if not 1 <= self.max_torque_permille <= 32767:
            p.append(f"max torque must be 1..32767 per mille, got {self.max_torque_permille}")
        if not 1 <= self.counts_per_rev <= 1 << 24:
            p.append(f"counts per revolution must be 1..2^24, got {self.counts_per_rev}")
        if not 2 <= self.counter_bits <= 24:
            p.append(f"counter bits must be 2..24, got {self.counter_bits}")
        if not 100 <= self.period_us <= 1000000:
            p.append(f"period must be 100..1000000 us, got {self.period_us}")
        if not 1 <= self.velocity_every <= 240:
            p.append(f"velocity every must be 1..240 SYNCs, got {self.velocity_every}")
        for name in ("sdo_timeout_us", "tpdo_timeout_us", "enable_timeout_us"):
            if not 1000 <= getattr(self, name) <= 60000000:
                p.append(f"{name} must be 1000..60000000, got {getattr(self, name)}")
        return p


# 2**32 * 10**6 / 2**16: tau (Q16 N*m) * 10**6 / rated (mN*m) / 2**16 = per mille
_TORQUE_SHIFT = 32


class TorqueScale:
    """Q16 N*m <-> per mille of the rated torque, integer multiply and shift per tick."""

    def __init__(self, rated_torque_mnm: int, max_permille: int):
        self.rated = rated_torque_mnm
        self.max = max_permille
        self.k = fx.div_round(1000000 << (_TORQUE_SHIFT - 16), rated_torque_mnm)

    def permille(self, tau_q16: int) -> int:
        """round(tau * 1000 / rated), halves away from zero, saturated to +-max."""
        mag = tau_q16 if tau_q16 >= 0 else -tau_q16
        p = (mag * self.k + (1 << (_TORQUE_SHIFT - 1))) >> _TORQUE_SHIFT
        if p > self.max:
            p = self.max
        return p if tau_q16 >= 0 else -p

    def q16(self, permille: int) -> int:
        """The torque a per-mille value stands for, Q16 N*m (for traces and tests)."""
        return fx.div_round(permille * self.rated << 16, 1000000)


# --- the master side of the two axes ---------------------------------------------------------

class Axis:
    """What the firmware knows of one drive."""

    def __init__(self, node_id: int, polarity: int, steps):
        self.node_id = node_id
        self.polarity = polarity
        self.cob = cob_ids(node_id)
        self.steps = steps            # the SDO configuration sequence
        self.step = 0
        self.sent_us = None           # when the current SDO request went out
        self.sdo_retries = 0
        self.configured = False
        self.error = None             # a configuration problem a user must fix
        self.statusword = None
        self.state = UNKNOWN
        self.position = 0             # 0x6064 as received
        self.velocity = 0             # 0x606C as received (counts/s)
        self.have_tpdo1 = False       # TPDO1 of the current SYNC received
        self.tpdo1_count = 0
        self.tpdo2_count = 0
        self.bad_pdo = 0
        self.emcy_code = EMCY_NO_ERROR
        self.emcy_count = 0
        self.boots = 0
        self.fault_reset = False      # send 0x80 with the next RPDO
        self.last_cw = CW_DISABLE_VOLTAGE

    @property
    def name(self) -> str:
        return f"drive {self.node_id}"


class Cia402Master:
    """Configuration, NMT, SYNC and PDO traffic of the two axes; frames in, frames out.

    Phases: "config" (SDO sequences running), "operational" (NMT start sent, SYNC on),
    "failed" (a drive's configuration contradicts the calibration: `error` says how)."""

    def __init__(self, config: Cia402Config):
        bad = config.problems()
        if bad:
            raise ValueError("; ".join(bad))
        self.cfg = config
        self.scale = TorqueScale(config.rated_torque_mnm, config.max_torque_permille)
        self.enc_mask = (1 << config.counter_bits) - 1
        # rad/s Q16 per count/s, Q62: 2*pi / counts_per_rev
        self.w_per_count_q62 = fx.div_round(fx.TWO_PI_Q62, config.counts_per_rev)
        self.axes = [Axis(n, s, self._steps()) for n, s in zip(config.node_ids, config.polarity)]
        self.by_cob = {}
        for i, a in enumerate(self.axes):
            for name, cob in a.cob.items():
                self.by_cob[cob] = (name, i)
        self.phase = "config"
        self.error = None
        self.syncs = 0
        self.emcy_events: list[tuple[int, int, int]] = []   # (node id, code, register)

    def _steps(self):
        c = self.cfg
        return (("write", MODES_OF_OPERATION, 0, MODE_CST, 1),
                ("write", COMM_CYCLE_PERIOD, 0, c.period_us, 4),
                ("write", MAX_TORQUE, 0, c.max_torque_permille, 2),
                ("write", TPDO2_COMM, 2, c.velocity_every, 1),
                ("check", MODES_DISPLAY, 0, MODE_CST, 1),
                ("check", RATED_TORQUE, 0, c.rated_torque_mnm, 4),
                ("check", ENCODER_RESOLUTION, 1, c.counts_per_rev, 4),
                ("check", ENCODER_RESOLUTION, 2, 1, 4))

    # --- start-up ---------------------------------------------------------------------------

    def start(self, now_us: int) -> list[tuple[int, bytes]]:
        return [self._sdo_request(a, now_us) for a in self.axes]

    def _sdo_request(self, a: Axis, now_us: int) -> tuple[int, bytes]:
        kind, index, sub, value, size = a.steps[a.step]
        a.sent_us = now_us
        if kind == "write":
            return sdo_download(a.node_id, index, sub, value, size)
        return sdo_upload(a.node_id, index, sub)

    def _on_sdo(self, a: Axis, data, now_us: int) -> list[tuple[int, bytes]]:
        if a.configured or a.sent_us is None:
            return []
        kind, index, sub, value = parse_sdo_response(data)
        want_kind, w_index, w_sub, w_value, size = a.steps[a.step]
        if (index, sub) != (w_index, w_sub):
            return []                               # an answer to an older (retried) request
        where = f"{a.name}: 0x{index:04X}:{sub:02X}"
        if kind == "abort":
            self._fail(f"{where}: SDO abort 0x{value:08X} "
                       f"({SDO_ABORTS.get(value, 'unknown abort code')})")
            return []
        if want_kind == "check":
            if kind != "upload":
                self._fail(f"{where}: unexpected SDO answer ({kind})")
                return []
            if size < 4:
                value = _signed(value, 8 * size) if index == MODES_DISPLAY else value
            if value != w_value:
                self._fail(f"{where} is {value}, the firmware is configured for {w_value}")
                return []
        elif kind != "download":
            self._fail(f"{where}: unexpected SDO answer ({kind})")
            return []
        a.step += 1
        a.sent_us = None
        if a.step < len(a.steps):
            return [self._sdo_request(a, now_us)]
        a.configured = True
        if self.phase == "operational":            # a drive that rebooted: start it again
            return [nmt_frame(NMT_START, a.node_id)]
        if all(x.configured for x in self.axes):
            self.phase = "operational"
            return [nmt_frame(NMT_START, x.node_id) for x in self.axes]
        return []

    def _fail(self, why: str) -> None:
        self.phase = "failed"
        self.error = why

    def poll(self, now_us: int) -> list[tuple[int, bytes]]:
        """SDO retries for drives that have not answered (yet)."""
        out = []
        if self.phase == "failed":
            return out
        for a in self.axes:
            if not a.configured and a.sent_us is not None \
                    and now_us - a.sent_us >= self.cfg.sdo_timeout_us:
                a.sdo_retries += 1
                out.append(self._sdo_request(a, now_us))
        return out

    # --- frames from the drives -------------------------------------------------------------

    def owns(self, arb_id: int) -> bool:
        return arb_id in self.by_cob

    def on_frame(self, arb_id: int, data, now_us: int) -> list[tuple[int, bytes]]:
        """Handle a frame of one of the axes' COB-IDs; returns frames to send."""
        name, i = self.by_cob[arb_id]
        a = self.axes[i]
        if name == "TPDO1":
            pdo = parse_tpdo1(data)
            if pdo is None:
                a.bad_pdo += 1
                return []
            a.statusword, a.position = pdo
            a.state = decode_statusword(a.statusword)
            a.have_tpdo1 = True
            a.tpdo1_count += 1
        elif name == "TPDO2":
            v = parse_tpdo2(data)
            if v is None:
                a.bad_pdo += 1
                return []
            a.velocity = v
            a.tpdo2_count += 1
        elif name == "EMCY":
            e = parse_emcy(data)
            if e is None:
                a.bad_pdo += 1
                return []
            a.emcy_code = e[0]
            if e[0] != EMCY_NO_ERROR:
                a.emcy_count += 1
            self.emcy_events.append((a.node_id, e[0], e[1]))
        elif name == "SDO tx":
            return self._on_sdo(a, data, now_us)
        elif name == "heartbeat":
            if len(data) == 1 and data[0] == 0 and self.phase != "failed":
                # boot-up: the drive restarted and lost its configuration
                a.boots += 1
                a.configured = False
                a.step = 0
                a.state = UNKNOWN
                return [self._sdo_request(a, now_us)]
        return []

    # --- the cycle --------------------------------------------------------------------------

    def begin_cycle(self) -> tuple[int, bytes]:
        for a in self.axes:
            a.have_tpdo1 = False
        self.syncs += 1
        return sync_frame()

    @property
    def cycle_ready(self) -> bool:
        return all(a.have_tpdo1 for a in self.axes)

    def encoder_counts(self) -> tuple[int, int]:
        """The axes' positions as the core's wrapping encoder counts (right, left)."""
        r, l = self.axes
        return (r.polarity * r.position) & self.enc_mask, (l.polarity * l.position) & self.enc_mask

    def wheel_speeds_q16(self) -> tuple[int, int]:
        """0x606C of each axis as wheel rad/s, Q16 (right, left)."""
        return tuple(fx.rshift_round(a.polarity * a.velocity * self.w_per_count_q62, 46)
                     for a in self.axes)

    def rpdo_frames(self, target: str, torques_q16=(0, 0)) -> list[tuple[int, bytes]]:
        """RPDO1 of each axis: the controlword towards `target` ("enabled", "idle",
        "stopped") and the target torque, zero unless the axis is enabled and targeted."""
        out = []
        for a, tau in zip(self.axes, torques_q16):
            cw = controlword(a.state, target, a.fault_reset)
            a.fault_reset = False
            a.last_cw = cw
            p = 0
            if target == "enabled" and a.state == OPERATION_ENABLED:
                p = self.scale.permille(a.polarity * tau)
            out.append(rpdo1_frame(a.node_id, cw, p))
        return out

    @property
    def all_enabled(self) -> bool:
        return all(a.state == OPERATION_ENABLED for a in self.axes)


# --- the firmware node with the CiA 402 profile -----------------------------------------------

class Cia402Firmware:
    """The controller core behind the CiA 402 master; bus-agnostic (frames and microseconds).

        node = Cia402Firmware(core, Cia402Config.from_calibration(core.cal), lockstep=True)
        out = node.start(now_us)
        out = node.on_frame(arb_id, data, now_us)
        out = node.poll(now_us)            # call by node.next_deadline_us(now_us)
        node.trace_rows                    # core trace rows of the ticks run (if kept)
    """

    def __init__(self, core, config: Cia402Config, *, lockstep: bool = False, trace=None):
        if core.cal is None:
            raise ValueError(f"the controller has no valid table: {core.table_error}")
        self.core = core
        self.master = Cia402Master(config)
        self.cfg = config
        self.lockstep = lockstep
        self.trace = trace
        self.want = False             # an ARM/REARM is pending or the core is ARMED
        self.held: list[tuple[int, bytes]] = []   # FW_CMD frames waiting for the cycle end
        self.waiting_since = None     # when a held ARM started waiting for the drives
        self.cycle_open = False
        self.cycle_started_us = 0
        self.next_sync_us = 0
        self.cycles = 0
        self.missed = 0               # cycles whose TPDO1s did not all arrive in time
        self.drive_faults = 0
        self.emcy_seen = 0
        self.torque_permille = (0, 0)

    # --- public -----------------------------------------------------------------------------

    @property
    def error(self):
        return self.master.error

    def start(self, now_us: int) -> list[tuple[int, bytes]]:
        self.next_sync_us = now_us
        return self.master.start(now_us) + self.core.on_timer(now_us)

    def on_frame(self, arb_id: int, data, now_us: int) -> list[tuple[int, bytes]]:
        m = self.master
        if arb_id == SYNC_ID or arb_id == NMT_ID:
            return []
        if m.owns(arb_id):
            out = m.on_frame(arb_id, data, now_us)
            if len(m.emcy_events) > self.emcy_seen:
                out += self._on_emcy(now_us)
            if self.cycle_open and m.cycle_ready:
                out += self._finish_cycle(now_us)
            return out
        if self.held:
            # behind a held command everything for the core waits too: the core sees the
            # harness's frames in bus order (RESET_REF, then the segments, then ARM)
            self.held.append((arb_id, bytes(data)))
            return []
        if arb_id == wire.FW_CMD:
            try:
                wire.unpack(arb_id, data)
            except wire.WireError:
                return self.core.on_frame(arb_id, data, now_us)   # dropped and counted there
            self.held.append((arb_id, bytes(data)))
            return []
        return self.core.on_frame(arb_id, data, now_us)

    def poll(self, now_us: int) -> list[tuple[int, bytes]]:
        m = self.master
        out = m.poll(now_us)
        if m.phase == "operational":
            if self.cycle_open and now_us >= self._cycle_deadline_us():
                self.missed += 1
                out += self._finish_cycle(now_us)
            if not self.cycle_open and now_us >= self.next_sync_us:
                out += self._begin_cycle(now_us)
        elif self.held:
            out += self._deliver_held(now_us)     # no drives yet: DISARM etc. still work
        out += self.core.on_timer(now_us)
        self._watch_core()
        return out

    def next_deadline_us(self, now_us: int) -> int:
        if self.master.phase != "operational":
            return now_us + 10000
        if self.cycle_open:
            return self._cycle_deadline_us()
        return self.next_sync_us

    def _cycle_deadline_us(self) -> int:
        """When an incomplete cycle is given up: after tpdo_timeout_us in lockstep; on the
        clock, at the latest when the next SYNC is due."""
        t = self.cycle_started_us + self.cfg.tpdo_timeout_us
        if not self.lockstep:
            t = min(t, self.cycle_started_us + self.cfg.period_us)
        return t

    def shutdown_frames(self) -> list[tuple[int, bytes]]:
        """What the node sends when it stops: zero torque with quick stop (disable voltage
        for an axis not enabled), one SYNC so that the drives act on it, then NMT
        pre-operational so that no PDO is exchanged any more."""
        m = self.master
        if m.phase != "operational":
            return []
        out = m.rpdo_frames("stopped")
        out.append(m.begin_cycle())
        out += [nmt_frame(NMT_PRE_OPERATIONAL, a.node_id) for a in m.axes]
        return out

    def summary(self) -> str:
        m = self.master
        axes = " ".join(f"[{a.name}: {STATE_NAMES[a.state]}, tpdo1={a.tpdo1_count}, "
                        f"tpdo2={a.tpdo2_count}, emcy={a.emcy_count}"
                        + (f" last 0x{a.emcy_code:04X}" if a.emcy_count else "")
                        + f", sdo retries={a.sdo_retries}, boots={a.boots}]" for a in m.axes)
        return (f"cia402: {m.phase}, syncs={m.syncs} cycles={self.cycles} missed={self.missed} "
                f"drive faults={self.drive_faults} {axes}")

    # --- the cycle --------------------------------------------------------------------------

    def _begin_cycle(self, now_us: int) -> list[tuple[int, bytes]]:
        self.cycle_open = True
        self.cycle_started_us = now_us
        return [self.master.begin_cycle()]

    def _finish_cycle(self, now_us: int) -> list[tuple[int, bytes]]:
        m = self.master
        core = self.core
        self.cycle_open = False
        self.cycles += 1
        frames = []
        if core.state == ctl.STATE_ARMED and not m.all_enabled:
            frames += self._drive_fault(now_us)
        if m.cycle_ready:
            enc_r, enc_l = m.encoder_counts()
            frames += self._core_tick(enc_r, enc_l, now_us)
        self._watch_core()
        armed = core.state == ctl.STATE_ARMED
        torques = core.tau if armed else (0, 0)
        target = "enabled" if self.want else (
            "stopped" if core.state == ctl.STATE_FAULT else "idle")
        rpdos = m.rpdo_frames(target, torques)
        self.torque_permille = tuple(_signed(d[2] | (d[3] << 8), 16) for _, d in rpdos)
        out = rpdos + frames + self._deliver_held(now_us)
        if self.lockstep:
            # answers pace the SYNCs (an emulation slower than real time is never flooded);
            # not ARMED, no faster than the control period either
            self.next_sync_us = now_us if core.state == ctl.STATE_ARMED else max(
                now_us, self.cycle_started_us + self.cfg.period_us)
        else:
            self.next_sync_us = self.cycle_started_us + self.cfg.period_us
            if self.next_sync_us < now_us - self.cfg.period_us:
                self.next_sync_us = now_us           # fell behind: no burst of SYNCs
        return out

    def _core_tick(self, enc_r: int, enc_l: int, now_us: int) -> list[tuple[int, bytes]]:
        """One control tick of the core on these counts: the frames it sends, minus its own
        TORQUE_CMD (the torques go out as RPDOs)."""
        # the counter counts SYNCs, not ticks: after a missed cycle it jumps, and the core
        # advances its reference by the periods that passed, as for lost WHEEL_ENC frames
        data = wire.pack(wire.WHEEL_ENC, self.master.syncs & 0xF, ENC_R=enc_r & 0xFFFFFF,
                         ENC_L=enc_l & 0xFFFFFF)
        out = self.core.on_frame(wire.WHEEL_ENC, data, now_us)
        row = self.core.trace_row()
        if row is not None and self.trace is not None:
            self.trace(row)
        return [f for f in out if f[0] != wire.TORQUE_CMD]

    def _deliver_held(self, now_us: int) -> list[tuple[int, bytes]]:
        """Hand FW_CMD frames (and what came after them) to the core at the end of a
        cycle; an ARM or REARM waits until the drives are configured, then (at most
        enable_timeout_us) until both are enabled."""
        out = []
        core = self.core
        while self.held:
            arb_id, data = self.held[0]
            cmd = None
            if arb_id == wire.FW_CMD:
                try:
                    cmd = wire.unpack(arb_id, data)[1]["CMD"]
                except wire.WireError:
                    pass                    # the core drops and counts it
            if cmd in (ctl.CMD_ARM, ctl.CMD_REARM):
                if self.master.phase != "operational":
                    return out          # drives not configured yet (booting): keep it
                if cmd == ctl.CMD_REARM or core.state != ctl.STATE_FAULT:
                    if not self.want:
                        self.want = True
                        self.waiting_since = now_us
                        for a in self.master.axes:
                            a.fault_reset = cmd == ctl.CMD_REARM and a.state == FAULT
                    if not self.master.all_enabled:
                        if now_us - self.waiting_since < self.cfg.enable_timeout_us:
                            return out
                        self.held.pop(0)
                        self.want = False
                        out += self._drive_fault(now_us)
                        continue
            self.held.pop(0)
            out += core.on_frame(arb_id, data, now_us)
            self._watch_core()
        return out

    def _on_emcy(self, now_us: int) -> list[tuple[int, bytes]]:
        events = self.master.emcy_events[self.emcy_seen:]
        self.emcy_seen = len(self.master.emcy_events)
        if any(code != EMCY_NO_ERROR for _, code, _ in events):
            return self._drive_fault(now_us)
        return []

    def _drive_fault(self, now_us: int) -> list[tuple[int, bytes]]:
        self.want = False
        core = self.core
        if core.state == ctl.STATE_FAULT:
            return []                       # already stopped; the first cause is kept
        self.drive_faults += 1
        return core.enter_fault(FAULT_DRIVE, now_us)

    def _watch_core(self) -> None:
        """The drives follow the core: enabled only while an ARM is pending or ARMED."""
        if self.core.state != ctl.STATE_ARMED and not self.held:
            self.want = False


# --- fw-node flags -------------------------------------------------------------------------

SYNC_MODES = ("clock", "lockstep")


def _pair(text: str, what: str, allowed=None) -> tuple[int, int]:
    import argparse
    parts = text.split(",")
    try:
        pair = tuple(int(x, 0) for x in parts)
    except ValueError:
        pair = ()
    if len(pair) != 2 or (allowed is not None and any(v not in allowed for v in pair)):
        raise argparse.ArgumentTypeError(f"{what} must be two integers RIGHT,LEFT, got {text!r}")
    return pair


def add_arguments(parser) -> None:
    """The `--profile cia402` flags of fw-node (firmware_py/node.py)."""
    d = Cia402Config()
    g = parser.add_argument_group(
        "CiA 402 drive profile (--profile cia402, docs/deploy.md)",
        "The firmware is the CANopen master and SYNC producer of two CiA 402 drives in cyclic "
        "synchronous torque mode (protocol/wheel_drive.eds); torque, counts and period come "
        "from the table's calibration.")
    g.add_argument("--node-ids", type=lambda t: _pair(t, "--node-ids"), default=d.node_ids,
                   metavar="RIGHT,LEFT",
                   help="CANopen node ids of the right and left drive (default: 2,3; node 1 "
                        "collides with REF_SEG_B 0x201, 16 and 32 with other harness frames)")
    g.add_argument("--polarity", type=lambda t: _pair(t, "--polarity", (1, -1)),
                   default=d.polarity, metavar="R,L",
                   help="-1 for a motor whose positive torque drives its wheel backwards "
                        "(default: 1,1)")
    g.add_argument("--rated-torque-mnm", type=int, default=d.rated_torque_mnm, metavar="MNM",
                   help="the drives' rated torque 0x6076 in mN*m, the unit of the torque PDO "
                        "(1/1000 of it); read back from each drive, a mismatch is refused "
                        "(default: %(default)s)")
    g.add_argument("--velocity-every", type=int, default=d.velocity_every, metavar="N",
                   help="velocity actual 0x606C (TPDO2) every N-th SYNC, 1..240 "
                        "(default: %(default)s)")
    g.add_argument("--sync", choices=SYNC_MODES, default="clock",
                   help="clock: one SYNC per control period on the wall clock (real drives, "
                        "default); lockstep: the drives' answers pace the SYNC, while ARMED "
                        "the next one follows as soon as both answered and the torques are out "
                        "(HIL with plant-sim --profile cia402: deterministic, as fast as the "
                        "bus allows)")
    g.add_argument("--tpdo-timeout-us", type=int, default=d.tpdo_timeout_us, metavar="US",
                   help="lockstep: a cycle whose TPDOs are not in after this long is missed; "
                        "keep it long, a miss costs the lockstep one period (default: "
                        "%(default)s; on the clock a cycle ends at the next SYNC)")
    g.add_argument("--sdo-timeout-us", type=int, default=d.sdo_timeout_us, metavar="US",
                   help="an unanswered configuration SDO is sent again after this long "
                        "(default: %(default)s)")
    g.add_argument("--enable-timeout-us", type=int, default=d.enable_timeout_us, metavar="US",
                   help="an ARM waits this long for both drives to reach OPERATION ENABLED, "
                        "then FAULT (default: %(default)s)")


def config_from_args(args, cal) -> Cia402Config:
    """The profile configuration from fw-node's flags and the core's calibration; ValueError
    with every problem in one message."""
    cfg = Cia402Config.from_calibration(
        cal, node_ids=args.node_ids, polarity=args.polarity,
        rated_torque_mnm=args.rated_torque_mnm, velocity_every=args.velocity_every,
        tpdo_timeout_us=args.tpdo_timeout_us, sdo_timeout_us=args.sdo_timeout_us,
        enable_timeout_us=args.enable_timeout_us)
    bad = cfg.problems()
    if bad:
        raise ValueError("; ".join(bad))
    return cfg


# --- the I/O loop -----------------------------------------------------------------------------

POLL_MS = 2                   # longest wait before the timer work runs again


def run(bus, node: Cia402Firmware, should_stop, clock_us, trace=None) -> dict:
    """Frames from `bus` into `node`, its answers back onto `bus`, until should_stop().

    Waits with select.poll() on the bus's descriptor in whole milliseconds (integer-only,
    like firmware_py.node.run_node), never past the node's next deadline."""
    import can

    from .busio import BusIO
    io = BusIO(bus)          # run_node's counters (no WHEEL_ENC is ever superseded here)
    poller, stats, send = io.poller, io.stats, io.send

    send(node.start(clock_us()))
    while not should_stop() and node.error is None and stats["bus_error"] is None:
        now = clock_us()
        send(node.poll(now))
        wait_us = node.next_deadline_us(now) - clock_us()
        if wait_us > 0:
            poller.poll(min(POLL_MS, (wait_us + 999) // 1000))
        while True:
            try:
                msg = bus.recv(timeout=0)
            except can.CanError as exc:     # the interface went away (link down, adapter gone)
                stats["bus_error"] = str(exc)
                break
            if msg is None:
                break
            stats["rx"] += 1
            if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
                stats["skipped"] += 1
                continue
            send(node.on_frame(msg.arbitration_id, bytes(msg.data), clock_us()))
    if stats["bus_error"] is None:
        send(node.shutdown_frames())
    return stats
