"""The harness's side of the wire: frames encoded and decoded with cantools from
protocol/robot.dbc (an implementation independent of the firmware's hand packing), plus the
E2E protection every frame carries (4-bit rolling counter, CRC8 SAE J1850)."""
from __future__ import annotations

import can

from specfmt import dbc
from specfmt.dbc import DBC_PATH, database  # noqa: F401 (the one loader)

# Frame names used by the harness (ids come from the DBC, never from constants here).
FW_CMD, TORQUE_CMD, WHEEL_ENC, POSE_FIX = "FW_CMD", "TORQUE_CMD", "WHEEL_ENC", "POSE_FIX"
REF_SEG_A, REF_SEG_B, REF_ACK, REF_ORIGIN = "REF_SEG_A", "REF_SEG_B", "REF_ACK", "REF_ORIGIN"
FW_STATUS, FW_TELEM_E, FW_TELEM_K, PLANT_STATUS = "FW_STATUS", "FW_TELEM_E", "FW_TELEM_K", "PLANT_STATUS"

# The enumerated values, from the DBC's VAL_ tables.
_CMD = dbc.choices("FW_CMD", "CMD")
CMD_DISARM, CMD_ARM, CMD_REARM, CMD_RESET_REF = (_CMD[n] for n in
                                                 ("DISARM", "ARM", "REARM", "RESET_REF"))
_MODE = dbc.choices("FW_CMD", "MODE")
MODE_FUZZY, MODE_CLASSICAL = _MODE["FUZZY"], _MODE["CLASSICAL"]
MODES = {"fuzzy": MODE_FUZZY, "classical": MODE_CLASSICAL}
_FW = dbc.choices("FW_STATUS", "STATE")
FW_DISARMED, FW_ARMED, FW_FAULT = _FW["DISARMED"], _FW["ARMED"], _FW["FAULT"]
_PLANT = dbc.choices("PLANT_STATUS", "STATE")
PLANT_IDLE, PLANT_RUNNING, PLANT_FINISHED = _PLANT["IDLE"], _PLANT["RUNNING"], _PLANT["FINISHED"]
FAULT_NAMES = dbc.names("FW_STATUS", "FAULT")   # FW_STATUS.FAULT / the traces' fault code


# The harness and the plant are one side of the bus (the one that tests the firmware), so
# they share one E2E implementation; the firmware's own is independent and checked against it.
from plant_sim.wire import crc8_j1850, frame_crc  # noqa: E402,F401


class Encoder:
    """Packs frames and keeps one rolling counter per frame id, as a sender node does."""

    def __init__(self):
        self._cnt: dict[int, int] = {}

    def encode(self, name: str, **signals) -> can.Message:
        msg = database().get_message_by_name(name)
        cnt = self._cnt.get(msg.frame_id, 0)
        self._cnt[msg.frame_id] = (cnt + 1) & 0xF
        values = {s.name: 0 for s in msg.signals}
        values.update(signals)
        values["CNT"], values["CRC"] = cnt, 0
        data = bytearray(msg.encode(values, scaling=True, strict=True))
        data[0] = frame_crc(msg.frame_id, data)
        return can.Message(arbitration_id=msg.frame_id, data=bytes(data), is_extended_id=False)


class BadFrame(Exception):
    pass


def decode(msg: can.Message, check_crc: bool = True) -> tuple[str, dict]:
    """(frame name, physical signal values); raises BadFrame on an unknown id, a wrong
    length or a CRC mismatch."""
    try:
        m = database().get_message_by_frame_id(msg.arbitration_id)
    except KeyError:
        raise BadFrame(f"unknown frame id 0x{msg.arbitration_id:X}") from None
    data = bytes(msg.data)
    if len(data) != m.length:
        raise BadFrame(f"{m.name}: length {len(data)}, expected {m.length}")
    if check_crc and data[0] != frame_crc(m.frame_id, data):
        raise BadFrame(f"{m.name}: CRC mismatch")
    return m.name, m.decode(data, decode_choices=False, scaling=True)


def frame_id(name: str) -> int:
    return dbc.frame_id(name)


def sent_by(*nodes: str) -> frozenset[int]:
    """The ids of the frames the DBC says these nodes (FW, PLANT, HIL) transmit."""
    return frozenset(m.frame_id for m in dbc.messages().values() if set(m.senders) & set(nodes))


def frame_name(can_id: int) -> str | None:
    try:
        return dbc.message_by_id(can_id).name
    except KeyError:
        return None
