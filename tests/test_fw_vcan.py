"""fw-node as its own process on a real SocketCAN vcan0 (run inside `hil sandbox`)."""
from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from vcan_channels import CHANNEL

from firmware_py import controller as ctl
from firmware_py import wire
from test_fw_support import Sender, q

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.vcan
def test_fw_node_over_vcan0(tmp_path, paper_flut):
    import can
    table = paper_flut
    trace = tmp_path / "fw.csv"
    peer = can.Bus(interface="socketcan", channel=CHANNEL)
    # the peer paces the ticks (an answer, then the next frame), as a lockstep plant does:
    # not the clock, so no encoder-lag guard (in an emulated guest a round trip is ~2.4 ms)
    # and no stale guard (a starved guest let 50 periods pass between two frames)
    p = subprocess.Popen([sys.executable, "-m", "firmware_py", "--channel", CHANNEL,
                          "--table", str(table), "--trace", str(trace), "--lag-ticks", "0",
                          "--stale-ticks", "1000000"],
                         cwd=ROOT,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    s = Sender()

    def send(arb_id, **v):
        peer.send(can.Message(arbitration_id=arb_id, data=s.frame(arb_id, **v),
                              is_extended_id=False))

    def wait_for(arb_id, pred=lambda sig: True, timeout=10.0):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            m = peer.recv(timeout=0.2)
            if m is not None and m.arbitration_id == arb_id:
                sig = wire.unpack(arb_id, bytes(m.data))[1]
                if pred(sig):
                    return sig
        raise AssertionError(f"no frame 0x{arb_id:X} from fw-node")

    try:
        # start-up: imports and the table check take many seconds in an emulated guest
        wait_for(wire.FW_STATUS, lambda st: st["STATE"] == ctl.STATE_DISARMED, timeout=120.0)
        send(wire.REF_SEG_A, SEQ=0, DUR=10000, V_R=q(0.5, 12))
        send(wire.REF_SEG_B, SEQ=0)
        wait_for(wire.REF_ACK, lambda a: a["QUEUED"] == 1)
        send(wire.FW_CMD, CMD=ctl.CMD_ARM, MODE=ctl.MODE_FUZZY)
        wait_for(wire.FW_STATUS, lambda st: st["STATE"] == ctl.STATE_ARMED)
        for k in range(30):
            send(wire.WHEEL_ENC, ENC_R=5 * k, ENC_L=5 * k)
            assert wait_for(wire.TORQUE_CMD)["ECHO"] == k & 0xF
        p.send_signal(signal.SIGTERM)
        out, err = p.communicate(timeout=20)
    finally:
        if p.poll() is None:
            p.kill()
        peer.shutdown()
    assert p.returncode == 0, err
    assert "ticks=30 drops=0" in out
    assert len(trace.read_text().splitlines()) == 31
