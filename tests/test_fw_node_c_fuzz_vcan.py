"""The frame fuzzer over the bus: hil.studies.fuzz's frames (harness arm sequences, valid frames,
bad lengths, CRCs, counters, foreign ids) sent over vcan to fw-node-c, and firmware_py fed
the same frames in process: every answer byte-identical, frame by frame, the trace of every
tick and the counters and fault codes of the node's summary the same. Needs SocketCAN:
`hil sandbox -- .venv/bin/python -m pytest -m vcan tests/test_fw_node_c_fuzz_vcan.py`.

What would make the node's answers depend on when frames arrive is set out of reach: the
stale-encoder and encoder-lag guards (--stale-ticks 1000000, --lag-ticks 0), the status
period and the counters' silence timeout (100 s, longer than the run). The node handles
only the newest WHEEL_ENC of a backlog (as on a real bus), so a WHEEL_ENC is sent only once
the node is known to have taken the one before it (it, or a frame after it, was answered);
the fuzzer's WHEEL_ENC that could have been superseded are left out of both runs."""
from __future__ import annotations

import dataclasses
import re
import shutil
import signal
import subprocess
import time

import pytest
from test_fwc_support import require
from vcan_channels import CHANNEL

from firmware_c import node_c
from firmware_py import wire
from firmware_py.config import FirmwareConfig
from firmware_py.controller import Firmware
from firmware_py.node import TraceWriter
from hil.studies.fuzz import frames

pytestmark = pytest.mark.vcan

N_FRAMES = 6000
TIMELESS = {"stale_ticks": 1_000_000, "lag_ticks": 0, "status_period_us": 100_000_000,
            "counter_timeout_us": 100_000_000}
ANSWER_TIMEOUT_S = 30.0          # a loaded guest is slow, never this slow


def _answers(bus, n: int, deadline_s: float) -> list[tuple[int, bytes]]:
    got = []
    end = time.monotonic() + deadline_s
    while len(got) < n:
        msg = bus.recv(timeout=max(0.0, end - time.monotonic()))
        if msg is None:
            break
        got.append((msg.arbitration_id, bytes(msg.data)))
    return got


def _summary(text: str) -> dict:
    line = [ln for ln in text.splitlines() if ln.startswith("fw-node-c: ticks=")][-1]
    out = {k: int(v) for k, v in re.findall(r"\b(ticks|drops|duplicates|lost|foreign|"
                                           r"pose_rejected|faults|overflows|superseded)=(\d+)",
                                           line)}
    out["history"] = re.search(r"faults=\d+ \(([^)]*)\)", line).group(1)
    return out


def test_fuzzed_frames_over_vcan_answer_as_firmware_py(paper_flut, tmp_path):
    import can

    from firmware_py.controller import FAULT_NAMES
    require(None if shutil.which("gcc") else "gcc is not installed (bash .ci/sysdeps)")
    exe = str(node_c.executable())
    table = paper_flut.read_bytes()
    py = Firmware(table, dataclasses.replace(FirmwareConfig(), **TIMELESS))
    argv = [exe, "--channel", CHANNEL, "--table", str(paper_flut),
            "--trace", str(tmp_path / "c.csv")]
    for name, value in TIMELESS.items():
        argv += ["--" + name.replace("_", "-"), str(value)]
    bus = can.Bus(interface="socketcan", channel=CHANNEL)
    node = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    trace = TraceWriter(tmp_path / "py.csv")
    try:
        # the node's first timer work: its status; from then on it hears the bus
        want = py.on_timer(0)
        assert _answers(bus, len(want), ANSWER_TIMEOUT_S) == want
        now, sent, left_out, unconfirmed_enc = 0, 0, 0, False
        for i, (arb, data) in enumerate(frames(23, N_FRAMES)):
            if arb == wire.WHEEL_ENC and unconfirmed_enc:
                left_out += 1
                continue
            now += 1000
            want = py.on_frame(arb, data, now)
            row = py.trace_row()
            if row is not None:
                trace.write(row)
            bus.send(can.Message(arbitration_id=arb, data=data, is_extended_id=False))
            sent += 1
            got = _answers(bus, len(want), ANSWER_TIMEOUT_S)
            assert got == want, f"frame {i} id=0x{arb:X} data={data.hex()}"
            if arb == wire.WHEEL_ENC:
                unconfirmed_enc = not want
            elif want:
                unconfirmed_enc = False
        # nothing more: an answer the reference did not give would be here
        assert _answers(bus, 1, 0.5) == []
    finally:
        node.send_signal(signal.SIGTERM)
        out, err = node.communicate(timeout=30)
        bus.shutdown()
        trace.close()
    assert node.returncode == 0, err
    s = _summary(out)
    assert s["superseded"] == 0
    assert {k: s[k] for k in ("ticks", "drops", "duplicates", "lost", "foreign",
                              "pose_rejected", "faults", "overflows")} == {
        "ticks": py.ticks, "drops": py.drops, "duplicates": py.drop_reasons["duplicate"],
        "lost": py.lost, "foreign": py.foreign, "pose_rejected": py.pose_rejected,
        "faults": py.faults, "overflows": py.sat.count}
    history = list(py.fault_history)[-5:]
    assert s["history"] == (",".join(FAULT_NAMES[c] for c in history) if history else "none")
    assert (tmp_path / "c.csv").read_bytes() == (tmp_path / "py.csv").read_bytes()
    # the run fuzzed what it is for: frames refused for every reason, ticks, faults
    assert sent > N_FRAMES // 2 and py.ticks > 0 and py.faults > 0
    assert all(py.drop_reasons[r] > 0 for r in ("length", "crc", "counter"))
