"""Two separate processes over a real vcan0: nothing lost, duplicated, reordered or altered."""
import subprocess
import sys

import pytest
from vcan_channels import CHANNEL

from hil.bus.channel import open_bus
from hil.bus.vcan_peer import SEND_ID, payload

pytestmark = pytest.mark.vcan

N = 1000


def test_two_processes_exchange_1000_frames_in_order():
    rx = open_bus(CHANNEL, "socketcan", record_all=True)
    rx.set_filters([{"can_id": SEND_ID, "can_mask": 0x7FF}])
    sender = subprocess.Popen([sys.executable, "-m", "hil.bus.vcan_peer", "send",
                               "--count", str(N), "--channel", CHANNEL,
                               "--interface", "socketcan"],
                              stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert sender.stdout.readline().strip() == "READY"
        sender.stdin.write("go\n")
        sender.stdin.flush()
        got = []
        while len(got) < N:
            msg = rx.recv(timeout=10)
            assert msg is not None, f"only {len(got)} of {N} frames arrived"
            got.append(msg)
        assert rx.recv(timeout=0.2) is None, "more frames than were sent"
        assert sender.wait(timeout=10) == 0
    finally:
        if sender.poll() is None:
            sender.kill()
            sender.wait()
        rx.shutdown()
    assert [m.arbitration_id for m in got] == [SEND_ID] * N
    assert [bytes(m.data) for m in got] == [payload(i) for i in range(N)]
    assert all(not m.is_extended_id and m.dlc == 8 for m in got)
