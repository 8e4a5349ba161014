"""The plant's side of protocol/robot.dbc: packing what it sends, checking what it gets.

Signals are packed with raw (unscaled) integers, so the bytes follow from the quantized
values the sensors produce, not from float rounding. The packer's bit layout (start bit,
length, sign of every signal) is the DBC's as cantools reads it (specfmt.dbc's saved
layout: the plant process imports no cantools); packing itself is
integer shifts, ~10x faster than cantools' encode_message at the plant's 1 kHz (tests
check the two agree). Byte 0 of
every frame is the CRC8 (SAE J1850: poly 0x1D, init 0xFF, xor-out 0xFF, no reflection)
over the 11-bit id as two little-endian bytes, then payload bytes 1..DLC-1; bits 8..11
are a 4-bit counter stepping by 1 per frame of that id (the DBC's CM_ comment).

    tx = Transmitter()                       # one counter per id
    data = tx.wheel_enc(enc_r, enc_l, flags) # bytes, CNT = frames sent so far mod 16
    rx = TorqueReceiver()
    cmd = rx.accept(data)                    # TorqueCmd or None (rejections counted)
"""
from __future__ import annotations

import typing

from specfmt import dbc
from specfmt.dbc import DBC_PATH, database  # noqa: F401 (the one loader, used here and by tests)

# Frame ids and the enumerated values, from the DBC (its VAL_ tables), not written here.
FW_CMD, TORQUE_CMD, WHEEL_ENC, POSE_FIX = (dbc.frame_id(n) for n in
                                           ("FW_CMD", "TORQUE_CMD", "WHEEL_ENC", "POSE_FIX"))
FW_STATUS, PLANT_STATUS = dbc.frame_id("FW_STATUS"), dbc.frame_id("PLANT_STATUS")

_PLANT = dbc.choices("PLANT_STATUS", "STATE")
PLANT_IDLE, PLANT_RUNNING, PLANT_FINISHED = _PLANT["IDLE"], _PLANT["RUNNING"], _PLANT["FINISHED"]
_FW = dbc.choices("FW_STATUS", "STATE")
FW_DISARMED, FW_ARMED, FW_FAULT = _FW["DISARMED"], _FW["ARMED"], _FW["FAULT"]


# The CRC table is this side's own, not firmware_py.wire's: a wrong entry on either side of
# the bus then fails every frame's CRC instead of agreeing with itself.
def _crc_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        c = byte
        for _ in range(8):
            c = ((c << 1) ^ 0x1D) & 0xFF if c & 0x80 else (c << 1) & 0xFF
        table.append(c)
    return tuple(table)


_CRC_TABLE = _crc_table()


def crc8_j1850(data: bytes) -> int:
    c = 0xFF
    for b in data:
        c = _CRC_TABLE[c ^ b]
    return c ^ 0xFF


def _id_state(can_id: int) -> int:
    """The CRC register after the id's two bytes (the same for every frame of that id)."""
    c = 0xFF
    for b in (can_id & 0xFF, (can_id >> 8) & 0xFF):
        c = _CRC_TABLE[c ^ b]
    return c


_ID_STATE: dict[int, int] = {}


def frame_crc(can_id: int, data: bytes) -> int:
    """crc8_j1850 of the id as two little-endian bytes, then data[1:]."""
    c = _ID_STATE.get(can_id)
    if c is None:
        c = _ID_STATE[can_id] = _id_state(can_id)
    t = _CRC_TABLE
    for b in data[1:]:
        c = t[c ^ b]
    return c ^ 0xFF


def seal(can_id: int, data: bytes) -> bytes:
    """data with byte 0 replaced by its CRC."""
    return bytes((frame_crc(can_id, data),)) + bytes(data[1:])



class TorqueCmd(typing.NamedTuple):     # one a tick: a named tuple builds ~10x faster
    cnt: int
    echo: int
    tau_r: float     # N*m
    tau_l: float


class Packer:
    """Raw signal values -> payload for one DBC message (little-endian signals only)."""

    def __init__(self, can_id: int):
        msg = dbc.message_by_id(can_id)
        self.length = msg.length
        self.layout = {}
        self._range = {}
        for sig in msg.signals:
            if sig.byte_order != "little_endian":
                raise ValueError(f"{msg.name}.{sig.name}: only little-endian signals are supported")
            mask = (1 << sig.length) - 1
            self.layout[sig.name] = (sig.start, mask, sig.is_signed, sig.length)
            lo, hi = ((-(1 << (sig.length - 1)), (1 << (sig.length - 1)) - 1) if sig.is_signed
                      else (0, mask))
            self._range[sig.name] = (sig.start, mask, lo, hi)

    def pack(self, signals: dict) -> bytes:
        word = 0
        rng = self._range
        for name, val in signals.items():
            start, mask, lo, hi = rng[name]
            if not lo <= val <= hi:
                raise ValueError(f"{name} = {val} outside [{lo}, {hi}]")
            word |= (val & mask) << start
        return word.to_bytes(self.length, "little")

    def unpack(self, data: bytes) -> dict:
        word = int.from_bytes(data, "little")
        out = {}
        for name, (start, mask, signed, length) in self.layout.items():
            val = (word >> start) & mask
            if signed and val >> (length - 1):
                val -= 1 << length
            out[name] = val
        return out


class Transmitter:
    """Packs the frames the plant sends, each with its own rolling counter."""

    def __init__(self):
        self._packers = {i: Packer(i) for i in (WHEEL_ENC, POSE_FIX, PLANT_STATUS)}
        self._cnt = {i: 0 for i in self._packers}

    def _pack(self, can_id: int, signals: dict) -> bytes:
        """signals: a dict of the caller's own, to which CNT is added."""
        cnt = self._cnt[can_id]
        self._cnt[can_id] = (cnt + 1) & 0xF
        signals["CNT"] = cnt
        return seal(can_id, self._packers[can_id].pack(signals))

    def wheel_enc(self, enc_r: int, enc_l: int, flags: int = 0) -> bytes:
        return self._pack(WHEEL_ENC, {"FLAGS": flags, "ENC_R": enc_r, "ENC_L": enc_l})

    def pose_fix(self, x_raw: int, y_raw: int, th_raw: int) -> bytes:
        return self._pack(POSE_FIX, {"X": x_raw, "Y": y_raw, "TH": th_raw})

    def plant_status(self, state: int, wdog_trips: int, tick: int) -> bytes:
        return self._pack(PLANT_STATUS, {"STATE": state, "WDOG_TRIPS": min(wdog_trips, 0xFFFF),
                                         "TICK": tick & 0xFFFFFFFF})


def check_frame(can_id: int, data: bytes) -> bool:
    """Length as the DBC declares and CRC right."""
    try:
        msg = dbc.message_by_id(can_id)
    except KeyError:
        return False
    return len(data) == msg.length and data[0] == frame_crc(can_id, data)


class TorqueReceiver:
    """Accepts TORQUE_CMD frames with the right length, CRC and counter.

    The counter check is E2E-style: a repeated counter (delta 0) or a jump of more than
    max_delta is rejected; after a rejected jump the receiver resynchronises on that
    frame, so one lost burst costs one frame, not all that follow.
    """

    def __init__(self, max_delta: int = 2):
        self.max_delta = max_delta
        self._packer = Packer(TORQUE_CMD)
        self.last_cnt: int | None = None
        self.bad_length = self.bad_crc = self.bad_counter = 0

    @property
    def rejected(self) -> int:
        return self.bad_length + self.bad_crc + self.bad_counter

    def accept(self, data: bytes) -> TorqueCmd | None:
        data = bytes(data)
        if len(data) != self._packer.length:
            self.bad_length += 1
            return None
        if data[0] != frame_crc(TORQUE_CMD, data):
            self.bad_crc += 1
            return None
        cnt = data[1] & 0xF
        if self.last_cnt is not None:
            delta = (cnt - self.last_cnt) & 0xF
            if delta == 0 or delta > self.max_delta:
                self.last_cnt = cnt
                self.bad_counter += 1
                return None
        self.last_cnt = cnt
        sig = self._packer.unpack(data)
        return TorqueCmd(cnt, sig["ECHO"], sig["TAU_R"] * 0.001, sig["TAU_L"] * 0.001)


def fw_status_state(data: bytes) -> int | None:
    """STATE of a FW_STATUS frame, or None if the frame is not valid."""
    if not check_frame(FW_STATUS, data):
        return None
    return (data[1] >> 4) & 0x3
