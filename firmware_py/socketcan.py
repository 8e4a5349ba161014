"""fw-node's SocketCAN bus: the kernel's raw CAN socket through the standard library, as
fw-node-c opens it, with the few calls of python-can's bus the node loop makes (send,
recv(timeout), fileno, shutdown). Importing python-can costs a node ~0.25 s of CPU on the
host and ~10 s in an emulated guest, for these calls alone; the other interfaces (virtual,
udp_multicast) stay python-can's. The socket is set up as python-can's SocketcanBus sets
its own (local loopback on, own frames not received, error frames received), and frames
are python-can's frames: the same fields, raised errors of the same names (this module
stands in for the `can` module where the loop names one: busio)."""
from __future__ import annotations

import select
import socket
import struct

CAN_EFF_FLAG, CAN_RTR_FLAG, CAN_ERR_FLAG = 0x80000000, 0x40000000, 0x20000000
CAN_ERR_MASK = 0x1FFFFFFF
CAN_RAW_ERR_FILTER = 2               # <linux/can/raw.h>; the socket module does not name it
# struct can_frame: id and flags, length, pad, reserved, len8_dlc, data
_FRAME = struct.Struct("=IBxxB8s")


class CanError(Exception):
    pass


class CanOperationError(CanError):
    pass


class Message:
    """The fields of python-can's Message that a node reads and writes."""
    __slots__ = ("arbitration_id", "data", "is_extended_id", "is_remote_frame",
                 "is_error_frame", "dlc")

    def __init__(self, arbitration_id: int = 0, data: bytes = b"", is_extended_id: bool = True,
                 is_remote_frame: bool = False, is_error_frame: bool = False,
                 dlc: int | None = None):
        self.arbitration_id = arbitration_id
        self.data = bytearray(data)
        self.is_extended_id = is_extended_id
        self.is_remote_frame = is_remote_frame
        self.is_error_frame = is_error_frame
        self.dlc = len(self.data) if dlc is None else dlc


def pack(msg) -> bytes:
    """The struct can_frame of a classic CAN frame (python-can's build_can_frame)."""
    can_id = msg.arbitration_id
    if msg.is_extended_id:
        can_id |= CAN_EFF_FLAG
    if msg.is_remote_frame:
        can_id |= CAN_RTR_FLAG
    if msg.is_error_frame:
        can_id |= CAN_ERR_FLAG
    data = bytes(msg.data)
    return _FRAME.pack(can_id, msg.dlc if msg.is_remote_frame else len(data), msg.dlc, data)


def unpack(frame: bytes) -> Message:
    can_id, length, _, data = _FRAME.unpack_from(frame)
    length = min(length, 8)
    ext = bool(can_id & CAN_EFF_FLAG)
    return Message(can_id & (0x1FFFFFFF if ext else 0x7FF), data[:length], ext,
                   bool(can_id & CAN_RTR_FLAG), bool(can_id & CAN_ERR_FLAG), length)


class SocketcanBus:
    api = None          # this module (set below): the loop's Message and errors

    def __init__(self, channel: str):
        self.channel = channel
        self.socket = socket.socket(socket.PF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
        try:
            self.socket.setsockopt(socket.SOL_CAN_RAW, socket.CAN_RAW_LOOPBACK, 1)
            self.socket.setsockopt(socket.SOL_CAN_RAW, socket.CAN_RAW_RECV_OWN_MSGS, 0)
            self.socket.setsockopt(socket.SOL_CAN_RAW, CAN_RAW_ERR_FILTER, CAN_ERR_MASK)
            self.socket.bind((channel,))
        except OSError:
            self.socket.close()
            raise

    def fileno(self) -> int:
        return self.socket.fileno()

    def recv(self, timeout: float | None = None):
        """The next frame, or None after `timeout` s without one (None: wait)."""
        try:
            ready, _, _ = select.select([self.socket], [], [], timeout)
            if not ready:
                return None
            frame = self.socket.recv(_FRAME.size)
        except OSError as exc:      # the interface went down, the adapter went away
            raise CanOperationError(f"Failed to receive: {exc.strerror}") from exc
        return unpack(frame)

    def send(self, msg, timeout: float | None = None) -> None:
        """As python-can's: a socket not writable within `timeout` (None: now) is a full
        transmit buffer."""
        try:
            if not select.select([], [self.socket], [], timeout or 0)[1]:
                raise CanOperationError("Transmit buffer full")
            self.socket.send(pack(msg))
        except OSError as exc:
            raise CanOperationError(f"Failed to transmit: {exc.strerror}") from exc

    def shutdown(self) -> None:
        self.socket.close()


def _this_module():
    import sys
    return sys.modules[__name__]


SocketcanBus.api = _this_module()
