"""The CAN wire format of protocol/robot.dbc, packed and unpacked by hand.

Every frame: byte 0 is a CRC8 (SAE J1850: poly 0x1D, init 0xFF, xor-out 0xFF, as AUTOSAR
E2E profile 1) over the 11-bit id as two little-endian bytes followed by payload bytes
1..DLC-1; bits 8..11 carry a 4-bit rolling counter. All signals are little-endian (Intel)
bit fields; the values here are the raw integers of the DBC (physical = raw * scale), see
docs/protocol.md for the scales. tests/test_fw_wire.py checks every frame against cantools.
"""
from __future__ import annotations

# --- CRC8 SAE J1850 --------------------------------------------------------------------------
# plant_sim.wire builds its own table on purpose: the firmware imports nothing, and a wrong
# entry on one side fails every CRC instead of agreeing with itself.


def _crc_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        c = byte
        for _ in range(8):
            c = ((c << 1) ^ 0x1D) & 0xFF if c & 0x80 else (c << 1) & 0xFF
        table.append(c)
    return tuple(table)


CRC_TABLE = _crc_table()


def crc8(data: bytes, init: int = 0xFF) -> int:
    """CRC8 SAE J1850 (poly 0x1D, init 0xFF, xor-out 0xFF): crc8(b"123456789") == 0x4B."""
    c = init
    t = CRC_TABLE
    for b in data:
        c = t[c ^ b]
    return c ^ 0xFF


def _id_state(arb_id: int) -> int:
    c = CRC_TABLE[0xFF ^ (arb_id & 0xFF)]
    return CRC_TABLE[c ^ ((arb_id >> 8) & 0xFF)]


ID_CRC_STATE = tuple(_id_state(i) for i in range(2048))   # CRC state after the 2 id bytes


def frame_crc(arb_id: int, data) -> int:
    """The CRC byte of a frame: over the id as 2 LE bytes, then payload bytes 1..DLC-1."""
    t = CRC_TABLE
    c = ID_CRC_STATE[arb_id] if 0 <= arb_id < 2048 else _id_state(arb_id)
    for i in range(1, len(data)):
        c = t[c ^ data[i]]
    return c ^ 0xFF


# --- frame layouts (protocol/robot.dbc) -----------------------------------------------------

FW_CMD = 16
TORQUE_CMD = 256
WHEEL_ENC = 272
POSE_FIX = 288
REF_SEG_A = 512
REF_SEG_B = 513
REF_ACK = 528
REF_ORIGIN = 544
SEC_AUTH = 560
FW_STATUS = 768
FW_TELEM_E = 784
FW_TELEM_K = 800
SEC_STATUS = 816
PLANT_STATUS = 1024

# id: (name, dlc, ((signal, start bit, length, signed), ...)); CRC (0|8) and CNT (8|4) implied.
FRAMES: dict[int, tuple[str, int, tuple[tuple[str, int, int, bool], ...]]] = {
    FW_CMD: ("FW_CMD", 3, (("CMD", 12, 4, False), ("MODE", 16, 2, False))),
    TORQUE_CMD: ("TORQUE_CMD", 6, (("ECHO", 12, 4, False), ("TAU_R", 16, 16, True),
                                   ("TAU_L", 32, 16, True))),
    WHEEL_ENC: ("WHEEL_ENC", 8, (("FLAGS", 12, 4, False), ("ENC_R", 16, 24, False),
                                 ("ENC_L", 40, 24, False))),
    POSE_FIX: ("POSE_FIX", 8, (("X", 12, 20, True), ("Y", 32, 20, True), ("TH", 52, 12, True))),
    REF_SEG_A: ("REF_SEG_A", 8, (("SEQ", 12, 4, False), ("DUR", 16, 16, False),
                                 ("V_R", 32, 16, True), ("W_R", 48, 16, True))),
    REF_SEG_B: ("REF_SEG_B", 6, (("SEQ", 12, 4, False), ("A_R", 16, 16, True),
                                 ("ALPHA_R", 32, 16, True))),
    REF_ACK: ("REF_ACK", 4, (("NEXT_SEQ", 12, 4, False), ("FREE", 16, 8, False),
                             ("QUEUED", 24, 8, False))),
    REF_ORIGIN: ("REF_ORIGIN", 8, (("X", 12, 20, True), ("Y", 32, 20, True),
                                   ("TH", 52, 12, True))),
    SEC_AUTH: ("SEC_AUTH", 6, (("PDU", 12, 4, False), ("FV", 16, 8, False),
                               ("MAC", 24, 24, False))),
    FW_STATUS: ("FW_STATUS", 8, (("STATE", 12, 2, False), ("MODE", 14, 2, False),
                                 ("FAULT", 16, 8, False), ("DROPS", 24, 16, False),
                                 ("OVERFLOWS", 40, 16, False), ("TICK", 56, 8, False))),
    FW_TELEM_E: ("FW_TELEM_E", 8, (("EX", 16, 16, True), ("EY", 32, 16, True),
                                   ("ETH", 48, 16, True))),
    FW_TELEM_K: ("FW_TELEM_K", 8, (("KX", 12, 13, False), ("KY", 25, 13, False),
                                   ("KTH", 38, 13, False), ("KD", 51, 13, False))),
    SEC_STATUS: ("SEC_STATUS", 8, (("LOCK", 12, 4, False), ("FV", 16, 32, False),
                                   ("FAILS", 48, 16, False))),
    PLANT_STATUS: ("PLANT_STATUS", 8, (("STATE", 12, 4, False), ("WDOG_TRIPS", 16, 16, False),
                                       ("TICK", 32, 32, False))),
}
_TORQUE_CRC0 = ID_CRC_STATE[TORQUE_CMD]

# Scales of the telemetry signals the firmware packs itself (docs/protocol.md has them all).
TELEM_E_BITS = 13                 # EX, EY: 1/8192 m; ETH: pi/32768 rad (a 16-bit binary angle)
TELEM_K_BITS = 6                  # KX..KD: 1/64


class WireError(ValueError):
    """Why a received frame was dropped; .reason is "id", "length" or "crc"."""

    def __init__(self, reason: str, message: str):
        super().__init__(message)
        self.reason = reason


def pack(arb_id: int, counter: int, **values: int) -> bytes:
    """A frame from raw signal values (missing signals are 0); out-of-range values are
    truncated to the field width (two's complement for signed fields), never rejected."""
    _, dlc, signals = FRAMES[arb_id]
    word = (counter & 0xF) << 8
    for name, start, length, _signed in signals:
        word |= (values.get(name, 0) & ((1 << length) - 1)) << start
    data = bytearray(word.to_bytes(8, "little")[:dlc])
    data[0] = frame_crc(arb_id, data)
    return bytes(data)


def unpack(arb_id: int, data) -> tuple[int, dict[str, int]]:
    """(counter, raw signal values) of a received frame; WireError if it must be dropped."""
    layout = FRAMES.get(arb_id)
    if layout is None:
        raise WireError("id", f"unknown id 0x{arb_id:X}")
    _, dlc, signals = layout
    if len(data) != dlc:
        raise WireError("length", f"{layout[0]}: length {len(data)}, expected {dlc}")
    if data[0] != frame_crc(arb_id, data):
        raise WireError("crc", f"{layout[0]}: bad CRC")
    word = int.from_bytes(bytes(data), "little")
    out = {}
    for name, start, length, signed in signals:
        v = (word >> start) & ((1 << length) - 1)
        if signed and v >> (length - 1):
            v -= 1 << length
        out[name] = v
    return (word >> 8) & 0xF, out


def pack_torque(counter: int, echo: int, tau_r_mnm: int, tau_l_mnm: int) -> bytes:
    """TORQUE_CMD, the every-tick frame, without the generic loop (values already in range)."""
    t = CRC_TABLE
    b1 = (counter & 0xF) | ((echo & 0xF) << 4)
    b2, b3 = tau_r_mnm & 0xFF, (tau_r_mnm >> 8) & 0xFF
    b4, b5 = tau_l_mnm & 0xFF, (tau_l_mnm >> 8) & 0xFF
    c = t[t[t[t[t[_TORQUE_CRC0 ^ b1] ^ b2] ^ b3] ^ b4] ^ b5]
    return bytes((c ^ 0xFF, b1, b2, b3, b4, b5))


def seal(arb_id: int, dlc: int, word: int) -> bytes:
    """A frame from its payload as one little-endian integer (byte 0, the CRC, left 0)."""
    data = word.to_bytes(dlc, "little")
    t = CRC_TABLE
    c = ID_CRC_STATE[arb_id]
    for i in range(1, dlc):
        c = t[c ^ data[i]]
    return bytes((c ^ 0xFF,)) + data[1:]
