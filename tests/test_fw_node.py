"""fw-node: flags, user errors, the node loop over python-can's virtual bus, signals."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import pytest

from firmware_py import controller as ctl
from firmware_py import node, wire
from test_fw_support import FakeArtifact, Sender, q

ROOT = Path(__file__).resolve().parent.parent


def run_main(argv, capsys):
    rc = node.main(argv)
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def test_help_explains_the_flags(capsys):
    with pytest.raises(SystemExit) as ex:
        node.main(["--help"])
    assert ex.value.code == 0
    out = capsys.readouterr().out
    for flag in ("--channel", "--interface", "--table", "--mode", "--trace", "--stale-ticks",
                 "--pose-gain", "--pose-gain-theta", "--speed-window", "--ref-end",
                 "--allow-no-table", "ip link add dev vcan0 type vcan"):
        assert flag in out


def test_missing_table_is_a_clear_error(capsys, tmp_path):
    rc, out, err = run_main(["--interface", "virtual", "--table", str(tmp_path / "x.flut")], capsys)
    assert rc == 2 and "file not found" in err and "lut-gen build" in err
    assert "Traceback" not in err
    rc, out, err = run_main(["--interface", "virtual"], capsys)
    assert rc == 2 and "--table is required" in err


def test_bad_table_is_a_clear_error(capsys, tmp_path):
    bad = tmp_path / "bad.flut"
    bad.write_bytes(b"FLUT" + b"\0" * 100)
    rc, out, err = run_main(["--interface", "virtual", "--table", str(bad)], capsys)
    assert rc == 2 and "unusable" in err and "Traceback" not in err


def test_missing_channel_names_the_fix(capsys):
    rc, out, err = run_main(["--channel", "nosuchcan9", "--allow-no-table"], capsys)
    assert rc == 2
    assert "sudo ip link add dev vcan0 type vcan && sudo ip link set up vcan0" in err


@pytest.mark.parametrize("argv", [["--pose-gain", "1.5"], ["--pose-gain", "abc"],
                                  ["--stale-ticks", "0"], ["--mode", "auto"],
                                  ["--pose-gain", "0.5", "--pose-gain-q16", "100"]])
def test_bad_flags_exit_2(argv, capsys):
    with pytest.raises(SystemExit) as ex:
        node.main(argv)
    assert ex.value.code == 2
    assert "Traceback" not in capsys.readouterr().err


def test_decimal_flags_become_q16():
    args = node.build_parser().parse_args(["--pose-gain", "0.5", "--pose-gain-theta", "0.125",
                                           "--mode", "classical", "--ref-end", "hold"])
    cfg = node.config_from_args(args)
    assert (cfg.pose_gain_q16, cfg.pose_gain_theta_q16) == (32768, 8192)
    assert cfg.mode == ctl.MODE_CLASSICAL and cfg.ref_end == "hold"
    assert node.config_from_args(node.build_parser().parse_args([])) == ctl.FirmwareConfig()


def test_node_loop_over_a_virtual_bus(tmp_path):
    """The node loop answers the lockstep sequence of docs/contracts.md and writes a trace."""
    channel = f"fwtest{os.getpid()}"
    node_bus = can.Bus(interface="virtual", channel=channel)
    peer = can.Bus(interface="virtual", channel=channel)
    # the peer paces the ticks (lockstep), not the clock: no encoder-lag guard
    # nor the stale guard: on a starved machine 50 periods pass between two frames
    fw = ctl.Firmware(None, ctl.FirmwareConfig(lag_ticks=0, stale_ticks=1000000),
                      artifact=FakeArtifact())
    trace = node.TraceWriter(tmp_path / "t.csv")
    stop = threading.Event()
    t = threading.Thread(target=node.run_node, args=(node_bus, fw, stop.is_set, trace))
    t.start()
    s = Sender()

    def send(arb_id, **v):
        peer.send(can.Message(arbitration_id=arb_id, data=s.frame(arb_id, **v),
                              is_extended_id=False))

    def wait_for(arb_id, pred=lambda sig: True, timeout=5.0):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            m = peer.recv(timeout=0.1)
            if m is not None and m.arbitration_id == arb_id:
                sig = wire.unpack(arb_id, bytes(m.data))[1]
                if pred(sig):
                    return sig
        raise AssertionError(f"no frame 0x{arb_id:X}")

    try:
        wait_for(wire.FW_STATUS, lambda st: st["STATE"] == ctl.STATE_DISARMED)
        send(wire.REF_SEG_A, SEQ=0, DUR=5000, V_R=q(0.5, 12))
        send(wire.REF_SEG_B, SEQ=0)
        wait_for(wire.REF_ACK, lambda a: a["QUEUED"] == 1)
        send(wire.FW_CMD, CMD=ctl.CMD_ARM, MODE=ctl.MODE_CLASSICAL)
        wait_for(wire.FW_STATUS, lambda st: st["STATE"] == ctl.STATE_ARMED)
        for k in range(20):
            send(wire.WHEEL_ENC, ENC_R=k * 10, ENC_L=k * 10)
            tq = wait_for(wire.TORQUE_CMD)
            assert tq["ECHO"] == k & 0xF
    finally:
        stop.set()
        t.join(10)
        trace.close()
        node_bus.shutdown()
        peer.shutdown()
    assert not t.is_alive()
    lines = (tmp_path / "t.csv").read_text().splitlines()
    assert lines[0] == ",".join(ctl.TRACE_COLUMNS) and len(lines) == 21
    assert fw.ticks == 20 and fw.drops == 0


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_signal_stops_the_node_cleanly(sig):
    p = subprocess.Popen([sys.executable, "-m", "firmware_py", "--interface", "virtual",
                          "--channel", "sigtest", "--allow-no-table"], cwd=ROOT,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        # wait for the warning line: the node is up and its handlers are about to be set
        p.stderr.readline()
        time.sleep(0.5)
        p.send_signal(sig)
        out, err = p.communicate(timeout=20)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 0, err
    assert "Traceback" not in err
    summary = out.strip().splitlines()
    assert len(summary) == 1 and summary[0].startswith("fw-node: ticks=0 drops=0")
    assert "state=DISARMED" in summary[0] and "fault=BAD_TABLE" in summary[0]


def test_summary_names_the_bad_table_it_holds():
    from firmware_py.controller import Firmware
    fw = Firmware(b"FLUT" + b"\0" * 100)
    assert fw.table_error and fw.summary().endswith("state=DISARMED fault=BAD_TABLE")


def test_every_config_field_is_a_flag_of_the_same_name():
    """hil passes a scenario's [firmware] table as --field-name flags (hil.run.runner)."""
    import dataclasses
    d = ctl.FirmwareConfig()
    for f in dataclasses.fields(ctl.FirmwareConfig):
        if f.name == "mode":
            continue                          # --mode takes the names fuzzy|classical
        val = getattr(d, f.name)
        other = val + 1 if isinstance(val, int) else "hold"
        args = node.build_parser().parse_args([f"--{f.name.replace('_', '-')}", str(other)])
        assert getattr(node.config_from_args(args), f.name) == other, f.name


class ListBus:
    """A bus whose receive queue is a list (to hand the node a backlog at once)."""

    def __init__(self, frames, stop_after_sends):
        self.rx = list(frames)
        self.sent = []
        self.stop_after = stop_after_sends

    def fileno(self):
        return -1

    def recv(self, timeout=None):
        return self.rx.pop(0) if self.rx else None

    def send(self, msg):
        self.sent.append(msg)


def test_a_backlog_of_encoder_frames_runs_one_tick():
    # the wall-clock guards off, as in test_node_loop_over_a_virtual_bus: on a loaded machine
    # more than 50 periods may pass between the arming and the loop's first read, and the
    # firmware would rightly fault STALE_ENCODER (or ENCODER_LAG) before the backlog's tick
    fw = ctl.Firmware(None, ctl.FirmwareConfig(lag_ticks=0, stale_ticks=1000000),
                      artifact=FakeArtifact())
    s = Sender()
    from test_fw_support import arm
    # armed on the loop's own clock
    arm(fw, s, segments=((60000, 0.5, 0.0),), now_us=node.monotonic_us())
    frames = [can.Message(arbitration_id=wire.WHEEL_ENC, is_extended_id=False,
                          data=s.frame(wire.WHEEL_ENC, ENC_R=10 * k, ENC_L=10 * k))
              for k in range(5)]
    bus = ListBus(frames, 1)
    calls = []
    stats = node.run_node(bus, fw, lambda: len(calls) > 0 or calls.append(1))
    # one loop iteration read the five frames; only the newest ran a tick (tick 0)
    assert stats["superseded"] == 4 and stats["rx"] == 5
    torques = [m for m in bus.sent if m.arbitration_id == wire.TORQUE_CMD]
    assert len(torques) == 1 and wire.unpack(wire.TORQUE_CMD, bytes(torques[0].data))[1]["ECHO"] == 4


def test_unwritable_trace_and_directory_table_are_clear_errors(capsys, tmp_path):
    rc, out, err = run_main(["--interface", "virtual", "--allow-no-table", "--trace",
                             str(tmp_path / "no" / "such" / "dir" / "t.csv")], capsys)
    assert rc == 2 and "trace" in err and "cannot write" in err and "Traceback" not in err
    rc, out, err = run_main(["--interface", "virtual", "--table", str(tmp_path)], capsys)
    assert rc == 2 and "cannot read" in err and "Traceback" not in err


def test_a_failing_bus_ends_the_loop_with_the_reason():
    class Broken(ListBus):
        def recv(self, timeout=None):
            raise can.CanOperationError("Network is down")
    fw = ctl.Firmware(None, artifact=FakeArtifact())
    stats = node.run_node(Broken([], 0), fw, lambda: False)
    assert "Network is down" in stats["bus_error"]
