"""`hil gateway` between two vcan channels: clean forwarding loses nothing; faults do as told."""
import json
import subprocess
import sys

import can
import pytest
from vcan_channels import CHANNEL, PEER

from hil.bus.channel import open_bus
from hil.bus.vcan_peer import SEND_ID, send_sequence

pytestmark = pytest.mark.vcan


# Sent after the frames under test, behind them in the gateway's queue: its arrival ends the
# wait (a silence would not: a loaded machine can leave the gateway unscheduled for seconds).
END_ID = 0x7F0


def _through_gateway(faults, n=500):
    """Faults apply to the frames under test only (ids=SEND_ID), never to the end mark."""
    faults = [*faults, f"ids={SEND_ID:#x}"] if faults else []
    gw = subprocess.Popen([sys.executable, "-m", "hil", "gateway", "--left", CHANNEL,
                           "--right", PEER, "--seed", "3", *[f"--fault={f}" for f in faults]],
                          stdout=subprocess.PIPE, text=True)
    rx = open_bus(PEER, "socketcan", record_all=True)
    rx.set_filters([{"can_id": SEND_ID, "can_mask": 0x7FF}, {"can_id": END_ID, "can_mask": 0x7FF}])
    tx = open_bus(CHANNEL, "socketcan")
    try:
        assert gw.stdout.readline().strip() == "READY"
        # the frames from this process: what crosses a process boundary here is the
        # gateway's forwarding (test_vcan_basic has a sender of its own)
        send_sequence(tx, n)
        tx.send(can.Message(arbitration_id=END_ID, data=b"end", is_extended_id=False))
        got = []
        while True:
            msg = rx.recv(timeout=120)
            assert msg is not None, f"the end mark never came through ({len(got)} frames did)"
            if msg.arbitration_id == END_ID:
                break
            got.append(int.from_bytes(msg.data[:4], "little"))
        gw.terminate()
        out, _ = gw.communicate(timeout=30)
        counters = json.loads(out.strip().splitlines()[-1])
    finally:
        if gw.poll() is None:
            gw.kill()
            gw.wait()
        rx.shutdown()
        tx.shutdown()
    counters["fw_to_plant"]["passed"] -= 1       # the end mark
    return got, counters


def test_clean_gateway_forwards_every_frame_in_order():
    got, counters = _through_gateway([])
    assert got == list(range(500))
    assert counters["fw_to_plant"]["passed"] == 500


def test_drop_fault_loses_the_counted_frames_only():
    got, counters = _through_gateway(["drop=0.2"])
    dropped = counters["fw_to_plant"]["dropped"]
    assert 50 < dropped < 150
    assert len(got) == 500 - dropped
    assert got == sorted(got)          # what passes keeps its order
    assert set(got) <= set(range(500))
