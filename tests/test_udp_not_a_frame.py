"""A datagram on the udp_multicast group that is no frame is skipped and counted by fw-node
and plant-sim, as fw-node-c skips it (tests/test_fw_node_c_udp.py): neither node stops. The
bus below reads its datagrams through python-can's own udp_multicast receive path, so the
error raised is the one a real group gives."""
from __future__ import annotations

import types

import can
from can.interfaces.udp_multicast import UdpMulticastBus
from can.interfaces.udp_multicast.utils import pack_message

from firmware_py import busio
from plant_sim import node as plant_node

GARBAGE = (b"\xc1 not msgpack", b"\x93\x01\x02\x03")


class DatagramBus(can.BusABC):
    _recv_internal = UdpMulticastBus._recv_internal

    def __init__(self, datagrams):
        self._multicast = types.SimpleNamespace(
            recv=lambda timeout: (datagrams.pop(0), None, 0.0) if datagrams else None)
        self._can_protocol = can.CanProtocol.CAN_20
        self.sent = []
        super().__init__(channel="group")

    def send(self, msg, timeout=None):
        self.sent.append(msg)


def datagrams():
    frame = pack_message(can.Message(arbitration_id=0x101, data=b"\1\2", is_extended_id=False))
    return [GARBAGE[0], frame, GARBAGE[1], frame]


def test_fw_nodes_loop_skips_and_counts_a_datagram_that_is_no_frame():
    got = []
    node = types.SimpleNamespace(
        max_batch=None, latest_only=None, error=None, start=lambda now: [],
        poll=lambda now: [], next_deadline_us=lambda now: now, shutdown_frames=lambda: [],
        on_frame=lambda i, data, now: got.append((i, data)) or [])
    bus, loops = DatagramBus(datagrams()), []
    stats = busio.run(bus, node, lambda: len(loops) > 3 or loops.append(1), lambda: 0)
    bus.shutdown()
    assert stats["bus_error"] is None and stats["skipped"] == 2 and stats["rx"] == 2
    assert got == [(0x101, b"\1\2")] * 2


def test_plant_sims_loop_skips_and_counts_a_datagram_that_is_no_frame():
    got, loops = [], []
    node = types.SimpleNamespace(
        done=False, start=lambda now: [], poll=lambda now: [], next_deadline=lambda now: now,
        handle=lambda i, data, now: got.append((i, data)) or [])
    bus = DatagramBus(datagrams())
    skipped = plant_node.run(node, bus, lambda: 0.0, lambda: len(loops) > 5 or loops.append(1))
    bus.shutdown()
    assert skipped == 2 and got == [(0x101, b"\1\2")] * 2


def test_a_failing_socket_is_still_a_bus_error():
    class Down(DatagramBus):
        def _recv_internal(self, timeout):
            raise can.CanOperationError("Failed to wait for IP/UDP socket") from OSError(100)
    node = types.SimpleNamespace(
        max_batch=None, latest_only=None, error=None, start=lambda now: [],
        poll=lambda now: [], next_deadline_us=lambda now: now, shutdown_frames=lambda: [],
        on_frame=lambda i, data, now: [])
    bus = Down([])
    stats = busio.run(bus, node, lambda: False, lambda: 0)
    bus.shutdown()
    assert "IP/UDP socket" in stats["bus_error"] and stats["skipped"] == 0
