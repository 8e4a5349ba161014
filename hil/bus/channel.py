"""The one place the harness (and its tests) open a CAN bus.

`socketcan` on a named channel for anything that crosses a process boundary (vcan0 in tests,
can0 on a vehicle); python-can's `virtual` interface for in-process unit tests only (it
does not cross processes); `udp_multicast` (the channel is a multicast group) where no
kernel CAN can be had, inside a private network namespace (hil.sandbox.netns). Selected by
argument, else by HIL_CAN_INTERFACE / HIL_CAN_CHANNEL.
"""
from __future__ import annotations

import os
from pathlib import Path

import can

from ..errors import UserError
from ..sandbox.backends import host_can_socket

DEFAULT_INTERFACE = "socketcan"
DEFAULT_CHANNEL = "vcan0"
UDP_GROUP = "239.74.163.2"      # python-can's default IPv4 group (hil.sandbox.netns.GROUP)
INTERFACES = ("socketcan", "virtual", "udp_multicast")


def resolve(channel: str | None = None, interface: str | None = None) -> tuple[str, str]:
    interface = interface or os.environ.get("HIL_CAN_INTERFACE") or DEFAULT_INTERFACE
    channel = channel or os.environ.get("HIL_CAN_CHANNEL") or (
        UDP_GROUP if interface == "udp_multicast" else DEFAULT_CHANNEL)
    if interface not in INTERFACES:
        raise UserError(f"unknown CAN interface {interface!r} (use one of: {', '.join(INTERFACES)})")
    return channel, interface


def explain_missing(channel: str) -> str | None:
    """Why a socketcan channel cannot be opened here, with the command that fixes it."""
    ok, why = host_can_socket()
    if not ok:
        return (f"this kernel has no CAN support ({why}); run inside the sandbox: "
                f"`hil sandbox -- CMD` (a User-Mode Linux or QEMU guest with vcan0)")
    if not Path(f"/sys/class/net/{channel}").exists():
        if channel.startswith("vcan"):
            return (f"CAN interface {channel} does not exist; create it with "
                    f"`sudo ip link add dev {channel} type vcan && sudo ip link set up {channel}`")
        return (f"CAN interface {channel} does not exist; for a real adapter bring it up with "
                f"`sudo ip link set {channel} up type can bitrate 1000000`")
    return None


RECORDER_BUFFER_BYTES = 32 << 20


def grow_receive_buffer(bus: can.BusABC, nbytes: int = RECORDER_BUFFER_BYTES) -> bool:
    """A receiver that must see every frame (a recorder, a test) loses frames to a full
    socket buffer whenever it is descheduled for a moment (a loaded host, a one-CPU UML
    guest): SocketCAN drops at the receiving socket, silently. SO_RCVBUFFORCE (root, as in
    the sandbox) passes the rmem_max cap; SO_RCVBUF is the fallback. python-can's
    udp_multicast loses datagrams the same way (its socket sits one level down). False: not
    a socket."""
    import socket
    sock = getattr(bus, "socket", None) or getattr(getattr(bus, "_multicast", None), "_socket",
                                                   None)
    if sock is None:
        return False
    for opt in (getattr(socket, "SO_RCVBUFFORCE", 33), socket.SO_RCVBUF):
        try:
            sock.setsockopt(socket.SOL_SOCKET, opt, nbytes)
            return True
        except OSError:
            continue
    return False


def open_bus(channel: str | None = None, interface: str | None = None,
             receive_own_messages: bool = False, *, record_all: bool = False,
             **kwargs) -> can.BusABC:
    """record_all: this receiver must not lose frames (big socket buffer)."""
    channel, interface = resolve(channel, interface)
    if interface == "socketcan":
        why = explain_missing(channel)
        if why:
            raise UserError(why)
    try:
        bus = can.Bus(interface=interface, channel=channel,
                      receive_own_messages=receive_own_messages, **kwargs)
    except (OSError, can.CanError) as exc:
        raise UserError(f"cannot open {interface} channel {channel}: {exc}") from None
    if record_all:
        grow_receive_buffer(bus)
    return bus


def check_socket(channel: str, verb: str) -> None:
    """Before a verb starts anything over socketcan: a host without the channel is one
    line naming the verb's own ways round it (its --sandbox where it has one, the sandbox
    command, the in-process --interface virtual)."""
    why = explain_missing(channel)
    if why:
        ways = ([f"`hil {verb} --sandbox ...`"] if verb == "compare" else []) + [
            f"`hil sandbox -- hil {verb} ...`", f"`hil {verb} --interface virtual ...` (in one process)"]
        ways = f"{', '.join(ways[:-1])} or {ways[-1]}"
        if not host_can_socket()[0]:       # no sandbox hint of its own: the verb's ways
            raise UserError(f"{why.split(';')[0]}: use {ways}")
        raise UserError(f"{why}; or use {ways}")


def can_available(channel: str = DEFAULT_CHANNEL) -> tuple[bool, str]:
    """Whether a real CAN socket on `channel` can be had right now (for test selection)."""
    why = explain_missing(channel)
    if why:
        return False, why
    try:
        bus = can.Bus(interface="socketcan", channel=channel)
    except (OSError, can.CanError) as exc:
        return False, f"cannot open socketcan {channel}: {exc}"
    bus.shutdown()
    return True, f"socketcan {channel}"
