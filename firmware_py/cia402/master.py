"""The CANopen master side of the two axes: configuration SDOs, NMT, SYNC, and the CiA
402 device-control state of each drive."""
from __future__ import annotations

from .. import fx
from .codec import (
    COMM_CYCLE_PERIOD, CW_DISABLE_VOLTAGE, EMCY_NO_ERROR, ENCODER_RESOLUTION, MAX_TORQUE,
    MODES_DISPLAY, MODES_OF_OPERATION, MODE_CST, NMT_START, OPERATION_ENABLED, RATED_TORQUE,
    SDO_ABORTS, TPDO2_COMM, UNKNOWN, _signed, cob_ids, controlword, decode_statusword,
    nmt_frame, parse_emcy, parse_sdo_response, parse_tpdo1, parse_tpdo2, rpdo1_frame,
    sdo_download, sdo_upload, sync_frame
)
from .config import Cia402Config, TorqueScale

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
