"""fw-node's own SocketCAN bus (firmware_py/socketcan.py) builds and reads the kernel's
struct can_frame byte for byte as python-can's SocketcanBus does, and a node on it starts
without python-can. Its socket itself is exercised by the vcan suite (every fw-node there)."""
import can
import pytest
from can.interfaces.socketcan.socketcan import build_can_frame, dissect_can_frame
from fresh_imports import modules_after

from firmware_py import busio
from firmware_py import socketcan as sc

MESSAGES = [
    can.Message(arbitration_id=0x123, data=b"\x01\x02\x03", is_extended_id=False),
    can.Message(arbitration_id=0x7FF, data=bytes(range(8)), is_extended_id=False),
    can.Message(arbitration_id=0x010, data=b"", is_extended_id=False),
    can.Message(arbitration_id=0x1ABCDEF, data=b"\xff" * 5, is_extended_id=True),
    can.Message(arbitration_id=0x010, is_remote_frame=True, dlc=4, is_extended_id=False),
    can.Message(arbitration_id=0x004, is_error_frame=True, data=bytes(8), is_extended_id=False),
]


@pytest.mark.parametrize("msg", MESSAGES, ids=lambda m: f"{m.arbitration_id:x}-{m.dlc}")
def test_frames_are_python_cans_to_the_byte(msg):
    frame = build_can_frame(msg)
    assert sc.pack(msg) == frame
    got = sc.unpack(frame)
    can_id, dlc, _, data = dissect_can_frame(frame)
    assert got.arbitration_id == msg.arbitration_id == can_id & (0x1FFFFFFF if
                                                                  msg.is_extended_id else 0x7FF)
    assert (got.is_extended_id, got.is_remote_frame, got.is_error_frame) == (
        msg.is_extended_id, msg.is_remote_frame, msg.is_error_frame)
    assert bytes(got.data) == bytes(data) and got.dlc == dlc
    assert sc.pack(got) == frame


class _Bus:
    """Records what the loop sends, as fw-node's SocketcanBus would carry it."""
    api = sc

    def __init__(self):
        self.sent = []

    def fileno(self):
        return -1

    def send(self, msg, timeout=None):
        if msg.arbitration_id == 0x7FF:
            raise sc.CanOperationError("Transmit buffer full")
        self.sent.append(sc.pack(msg))


def test_the_loop_sends_the_buses_own_frames_and_counts_a_full_buffer():
    bus = _Bus()
    io = busio.BusIO(bus)
    io.send([(0x20, b"\x01\x02"), (0x7FF, b""), (0x21, bytes(8))])
    assert bus.sent == [build_can_frame(can.Message(arbitration_id=i, data=d,
                                                    is_extended_id=False))
                        for i, d in ((0x20, b"\x01\x02"), (0x21, bytes(8)))]
    assert (io.stats["tx"], io.stats["tx_errors"]) == (2, 1)


def test_fw_node_on_socketcan_imports_no_python_can():
    loaded = modules_after("from firmware_py import busio, node, socketcan\n"
                           "busio.BusIO(type('B', (), {'api': socketcan, 'fileno': lambda s: -1})())")
    assert "firmware_py.node" in loaded and "can" not in loaded
