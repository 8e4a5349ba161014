"""The CANopen master side of the drives: configuration SDOs, NMT, SYNC, and the CiA 402
device-control state of each axis (two single-axis drives, or one drive with both axes)."""
from __future__ import annotations

from .. import fx
from .codec import (
    AXIS_NAMES, AXIS_OFFSET, COMM_CYCLE_PERIOD, CW_DISABLE_VOLTAGE, EMCY_NO_ERROR,
    ENCODER_RESOLUTION, MAX_TORQUE, MODES_DISPLAY, MODES_OF_OPERATION, MODE_CST, NMT_START,
    OPERATION_ENABLED, RATED_TORQUE, SDO_ABORTS, STATE_NAMES, STATUSWORD, TPDO2_COMM, UNKNOWN,
    _signed, cob_ids, controlword, decode_statusword, dual_rpdo1_frame, dual_rpdo2_frame,
    nmt_frame, parse_dual_tpdo1, parse_dual_tpdo2, parse_emcy, parse_sdo_response, parse_tpdo1,
    parse_tpdo2, rpdo1_frame, sdo_download, sdo_upload, sync_frame
)
from .config import Cia402Config, TorqueScale

# --- what the master knows of the drives ------------------------------------------------------

class Drive:
    """One drive node: its configuration over SDO, boot-ups, EMCY and the PDOs it sent."""

    def __init__(self, node_id: int, axes_per_node: int, steps):
        self.node_id = node_id
        self.cob = cob_ids(node_id, axes_per_node)
        self.axes: list[Axis] = []
        self.steps = steps            # the SDO configuration sequence
        self.step = 0
        self.sent_us = None           # when the current SDO request went out
        self.sdo_retries = 0
        self.configured = False
        self.have_position = False    # the position PDO of the current SYNC received
        self.tpdo1_count = 0
        self.tpdo2_count = 0
        self.bad_pdo = 0
        self.emcy_code = EMCY_NO_ERROR
        self.emcy_axis = None         # dual-axis: the axis the last EMCY named (its byte 3)
        self.emcy_count = 0
        self.boots = 0
        self.sent_cw = None           # dual-axis: the controlwords last sent in RPDO2

    @property
    def name(self) -> str:
        return f"drive {self.node_id}"


class Axis:
    """What the firmware knows of one axis (one wheel) of a drive."""

    def __init__(self, drive: Drive, index: int, polarity: int):
        self.drive = drive
        self.index = index            # 0 = axis A (objects 0x6xxx), 1 = axis B (+0x800)
        self.polarity = polarity
        self.statusword = None
        self.state = UNKNOWN
        self.position = 0             # 0x6064 as received
        self.velocity = 0             # 0x606C as received (counts/s)
        self.fault_reset = False      # send 0x80 with the next controlword
        self.last_cw = CW_DISABLE_VOLTAGE


class Cia402Master:
    """Configuration, NMT, SYNC and PDO traffic of the drives; frames in, frames out.

    `drives` are the nodes (two with one axis each, or one with two), `axes` the wheels
    (right, left) whichever node they are on.

    Phases: "config" (SDO sequences running), "operational" (NMT start sent, SYNC on),
    "failed" (a drive's configuration contradicts the calibration: `error` says how)."""

    def __init__(self, config: Cia402Config):
        bad = config.problems()
        if bad:
            raise ValueError("; ".join(bad))
        self.cfg = config
        self.dual = config.axes_per_node == 2
        self.scale = TorqueScale(config.rated_torque_mnm, config.max_torque_permille)
        self.enc_mask = (1 << config.counter_bits) - 1
        # rad/s Q16 per count/s, Q62: 2*pi / counts_per_rev
        self.w_per_count_q62 = fx.div_round(fx.TWO_PI_Q62, config.counts_per_rev)
        offsets = tuple(k * AXIS_OFFSET for k in range(config.axes_per_node))
        self._signed_checks = {MODES_DISPLAY + o for o in offsets}
        self.drives = [Drive(n, config.axes_per_node, self._steps(offsets))
                       for n in config.node_ids]
        self.axes: list[Axis] = []
        for d in self.drives:
            for k in range(config.axes_per_node):
                a = Axis(d, k, config.polarity[len(self.axes)])
                d.axes.append(a)
                self.axes.append(a)
        self.by_cob = {}
        for i, d in enumerate(self.drives):
            for name, cob in d.cob.items():
                self.by_cob[cob] = (name, i)
        self.phase = "config"
        self.error = None
        self.syncs = 0
        self.torque_permille = (0, 0)   # the target torques of the last RPDOs (right, left)
        self.emcy_events: list[tuple[int, int, int]] = []   # (node id, code, register)

    def _steps(self, offsets):
        """Per node: the modes, cycle, max torque (and the velocity PDO's rate) written,
        then what must agree with the calibration read back, every axis of the node."""
        c = self.cfg
        steps = [("write", MODES_OF_OPERATION + o, 0, MODE_CST, 1) for o in offsets]
        steps.append(("write", COMM_CYCLE_PERIOD, 0, c.period_us, 4))
        steps += [("write", MAX_TORQUE + o, 0, c.max_torque_permille, 2) for o in offsets]
        if not self.dual:
            steps.append(("write", TPDO2_COMM, 2, c.velocity_every, 1))
        steps += [("check", MODES_DISPLAY + o, 0, MODE_CST, 1) for o in offsets]
        steps += [("check", RATED_TORQUE + o, 0, c.rated_torque_mnm, 4) for o in offsets]
        for o in offsets:
            steps += [("check", ENCODER_RESOLUTION + o, 1, c.counts_per_rev, 4),
                      ("check", ENCODER_RESOLUTION + o, 2, 1, 4)]
        if self.dual:
            # the statusword PDO comes on a change only: read the state the drive is in
            # (a drive left enabled by an earlier run changes nothing when started again)
            steps += [("state", STATUSWORD + o, 0, None, 2) for o in offsets]
        return tuple(steps)

    # --- start-up ---------------------------------------------------------------------------

    def start(self, now_us: int) -> list[tuple[int, bytes]]:
        return [self._sdo_request(d, now_us) for d in self.drives]

    def _sdo_request(self, d: Drive, now_us: int) -> tuple[int, bytes]:
        kind, index, sub, value, size = d.steps[d.step]
        d.sent_us = now_us
        if kind == "write":
            return sdo_download(d.node_id, index, sub, value, size)
        return sdo_upload(d.node_id, index, sub)

    def _on_sdo(self, d: Drive, data, now_us: int) -> list[tuple[int, bytes]]:
        if d.configured or d.sent_us is None:
            return []
        kind, index, sub, value = parse_sdo_response(data)
        want_kind, w_index, w_sub, w_value, size = d.steps[d.step]
        if (index, sub) != (w_index, w_sub):
            return []                               # an answer to an older (retried) request
        where = f"{d.name}: 0x{index:04X}:{sub:02X}"
        if kind == "abort":
            self._fail(f"{where}: SDO abort 0x{value:08X} "
                       f"({SDO_ABORTS.get(value, 'unknown abort code')})")
            return []
        if want_kind in ("check", "state"):
            if kind != "upload":
                self._fail(f"{where}: unexpected SDO answer ({kind})")
                return []
            if want_kind == "state":
                a = d.axes[(index - STATUSWORD) // AXIS_OFFSET]
                a.statusword = value
                a.state = decode_statusword(value)
            else:
                if size < 4:
                    value = _signed(value, 8 * size) if index in self._signed_checks else value
                if value != w_value:
                    self._fail(f"{where} is {value}, the firmware is configured for {w_value}")
                    return []
        elif kind != "download":
            self._fail(f"{where}: unexpected SDO answer ({kind})")
            return []
        d.step += 1
        d.sent_us = None
        if d.step < len(d.steps):
            return [self._sdo_request(d, now_us)]
        d.configured = True
        if self.phase == "operational":            # a drive that rebooted: start it again
            return [nmt_frame(NMT_START, d.node_id)]
        if all(x.configured for x in self.drives):
            self.phase = "operational"
            return [nmt_frame(NMT_START, x.node_id) for x in self.drives]
        return []

    def _fail(self, why: str) -> None:
        self.phase = "failed"
        self.error = why

    def poll(self, now_us: int) -> list[tuple[int, bytes]]:
        """SDO retries for drives that have not answered (yet)."""
        out = []
        if self.phase == "failed":
            return out
        for d in self.drives:
            if not d.configured and d.sent_us is not None \
                    and now_us - d.sent_us >= self.cfg.sdo_timeout_us:
                d.sdo_retries += 1
                out.append(self._sdo_request(d, now_us))
        return out

    # --- frames from the drives -------------------------------------------------------------

    def owns(self, arb_id: int) -> bool:
        return arb_id in self.by_cob

    def on_frame(self, arb_id: int, data, now_us: int) -> list[tuple[int, bytes]]:
        """Handle a frame of one of the drives' COB-IDs; returns frames to send."""
        name, i = self.by_cob[arb_id]
        d = self.drives[i]
        if name == "TPDO1":
            if self._on_tpdo1(d, data):
                d.tpdo1_count += 1
            else:
                d.bad_pdo += 1
        elif name == "TPDO2":
            if self._on_tpdo2(d, data):
                d.tpdo2_count += 1
            else:
                d.bad_pdo += 1
        elif name == "EMCY":
            e = parse_emcy(data)
            if e is None:
                d.bad_pdo += 1
                return []
            d.emcy_code = e[0]
            if e[0] != EMCY_NO_ERROR:
                d.emcy_count += 1
                d.emcy_axis = data[3] if self.dual else None
            self.emcy_events.append((d.node_id, e[0], e[1]))
        elif name == "SDO tx":
            return self._on_sdo(d, data, now_us)
        elif name == "heartbeat":
            if len(data) == 1 and data[0] == 0 and self.phase != "failed":
                # boot-up: the drive restarted and lost its configuration
                d.boots += 1
                d.configured = False
                d.step = 0
                d.sent_cw = None
                for a in d.axes:
                    a.state = UNKNOWN
                return [self._sdo_request(d, now_us)]
        return []

    def _on_tpdo1(self, d: Drive, data) -> bool:
        """One axis per node: statusword and position (the cycle's PDO). Two axes: both
        statuswords (sent on a change)."""
        if self.dual:
            pdo = parse_dual_tpdo1(data)
            if pdo is None:
                return False
            for a, sw in zip(d.axes, pdo):
                a.statusword = sw
                a.state = decode_statusword(sw)
            return True
        pdo = parse_tpdo1(data)
        if pdo is None:
            return False
        a = d.axes[0]
        a.statusword, a.position = pdo
        a.state = decode_statusword(a.statusword)
        d.have_position = True
        return True

    def _on_tpdo2(self, d: Drive, data) -> bool:
        """One axis per node: velocity actual. Two axes: both positions (the cycle's PDO)."""
        if self.dual:
            pdo = parse_dual_tpdo2(data)
            if pdo is None:
                return False
            for a, pos in zip(d.axes, pdo):
                a.position = pos
            d.have_position = True
            return True
        v = parse_tpdo2(data)
        if v is None:
            return False
        d.axes[0].velocity = v
        return True

    # --- the cycle --------------------------------------------------------------------------

    def begin_cycle(self) -> tuple[int, bytes]:
        for d in self.drives:
            d.have_position = False
        self.syncs += 1
        return sync_frame()

    @property
    def cycle_ready(self) -> bool:
        return all(d.have_position for d in self.drives)

    def encoder_counts(self) -> tuple[int, int]:
        """The axes' positions as the core's wrapping encoder counts (right, left)."""
        r, l = self.axes
        return (r.polarity * r.position) & self.enc_mask, (l.polarity * l.position) & self.enc_mask

    def wheel_speeds_q16(self) -> tuple[int, int]:
        """0x606C of each axis as wheel rad/s, Q16 (right, left)."""
        return tuple(fx.rshift_round(a.polarity * a.velocity * self.w_per_count_q62, 46)
                     for a in self.axes)

    def rpdo_frames(self, target: str, torques_q16=(0, 0)) -> list[tuple[int, bytes]]:
        """The RPDOs of a cycle: for each axis the controlword towards `target` ("enabled",
        "idle", "stopped") and the target torque, zero unless the axis is enabled and
        targeted. One axis per node: RPDO1 of each. Two axes: RPDO1 with both torques,
        and RPDO2 with both controlwords when either differs from the last one sent (the
        drive keeps the controlword in effect until a new one comes)."""
        cws, ps = [], []
        for a, tau in zip(self.axes, torques_q16):
            cw = controlword(a.state, target, a.fault_reset)
            a.fault_reset = False
            a.last_cw = cw
            p = 0
            if target == "enabled" and a.state == OPERATION_ENABLED:
                p = self.scale.permille(a.polarity * tau)
            cws.append(cw)
            ps.append(p)
        self.torque_permille = tuple(ps)
        if not self.dual:
            return [rpdo1_frame(a.drive.node_id, cw, p) for a, cw, p in zip(self.axes, cws, ps)]
        d = self.drives[0]
        out = [dual_rpdo1_frame(d.node_id, ps[0], ps[1])]
        if d.sent_cw != (cws[0], cws[1]):
            d.sent_cw = (cws[0], cws[1])
            out.append(dual_rpdo2_frame(d.node_id, cws[0], cws[1]))
        return out

    @property
    def all_enabled(self) -> bool:
        return all(a.state == OPERATION_ENABLED for a in self.axes)

    def drive_summary(self, d: Drive) -> str:
        """One drive for fw-node's summary line."""
        states = " / ".join((f"{AXIS_NAMES[a.index]} " if self.dual else "")
                            + STATE_NAMES[a.state] for a in d.axes)
        last = ""
        if d.emcy_count:
            last = f" last 0x{d.emcy_code:04X}"
            if d.emcy_axis in (0, 1):
                last += f" (axis {AXIS_NAMES[d.emcy_axis]})"
        return (f"[{d.name}: {states}, tpdo1={d.tpdo1_count}, tpdo2={d.tpdo2_count}, "
                f"emcy={d.emcy_count}{last}, sdo retries={d.sdo_retries}, boots={d.boots}]")
