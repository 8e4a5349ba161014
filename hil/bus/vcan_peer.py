"""A minimal second CAN process for bus tests and the round-trip yardstick.

`python -m hil.bus.vcan_peer send --count N`: sends N frames, id 0x321, payload = sequence
number (u32 LE) + its bitwise complement, as fast as the socket takes them.
`python -m hil.bus.vcan_peer echo --count N`: answers each frame of id 0x300 with id 0x301 and
the same payload, N times, then exits. Both print READY on stdout once the socket is open.
"""
from __future__ import annotations

import argparse
import struct
import sys

import can

from .channel import open_bus
from ..errors import UserError

SEND_ID = 0x321
PING_ID, PONG_ID = 0x300, 0x301


def payload(seq: int) -> bytes:
    return struct.pack("<II", seq, seq ^ 0xFFFFFFFF)


def send_sequence(bus, count: int) -> None:
    """Frames SEND_ID with payloads 0..count-1, as fast as the socket takes them."""
    for seq in range(count):
        msg = can.Message(arbitration_id=SEND_ID, data=payload(seq), is_extended_id=False)
        while True:
            try:
                bus.send(msg, timeout=1.0)
                break
            except can.CanOperationError:
                continue  # tx queue full (ENOBUFS): retry, never drop


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m hil.bus.vcan_peer", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("role", choices=("send", "echo"))
    p.add_argument("--count", type=int, default=1000)
    p.add_argument("--channel", default=None)
    p.add_argument("--interface", default=None)
    p.add_argument("--timeout", type=float, default=10.0, help="give up after S s of silence (echo)")
    args = p.parse_args(argv)
    try:
        bus = open_bus(args.channel, args.interface)
    except UserError as exc:
        print(f"vcan_peer: error: {exc}", file=sys.stderr)
        return 2
    try:
        if args.role == "echo":
            bus.set_filters([{"can_id": PING_ID, "can_mask": 0x7FF}])
        print("READY", flush=True)
        if args.role == "send":
            sys.stdin.readline()  # the receiver says when it listens
            send_sequence(bus, args.count)
            return 0
        for _ in range(args.count):
            msg = bus.recv(timeout=args.timeout)
            if msg is None:
                print("vcan_peer: echo timed out", file=sys.stderr)
                return 1
            bus.send(can.Message(arbitration_id=PONG_ID, data=msg.data, is_extended_id=False))
        return 0
    finally:
        bus.shutdown()


if __name__ == "__main__":
    raise SystemExit(main())
