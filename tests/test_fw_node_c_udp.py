"""fw-node-c on python-can's udp_multicast bus, in a private network namespace (loopback
only, hil/sandbox/netns.py): its datagrams are python-can's own framing byte for byte (the
timestamp apart, which python-can's receiver replaces), a datagram that is no frame is
skipped and never stops it, and a lockstep run is fw-node's, trace for trace."""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from test_fwc_support import require

from firmware_c import node_c
from hil.sandbox import netns

ROOT = Path(__file__).resolve().parent.parent
SMOKE = ROOT / "scenarios" / "short_smoke.toml"

needs_netns = pytest.mark.skipif(not netns.usable()[0], reason="no network namespace here: "
                                 + netns.usable()[1])


@pytest.fixture(scope="module")
def exe():
    require(None if shutil.which("gcc") else "gcc is not installed (bash .ci/sysdeps)")
    return str(node_c.executable())


# In the namespace: fw-node-c on the group; a raw listener (python-can's own socket class)
# and a python-can bus that sends it a garbage datagram, an extended frame and FW_CMD
# REARM. Prints one JSON line: the raw datagrams fw-node-c sent, and its summary.
PROBE = r"""
import json, subprocess, sys, time
import can
from can.interfaces.udp_multicast.bus import GeneralPurposeUdpMulticastBus
from can.interfaces.udp_multicast.utils import unpack_message
from firmware_py import wire
exe, table, group = sys.argv[1:4]
raw = GeneralPurposeUdpMulticastBus(group, 43113, 1)
bus = can.Bus(interface="udp_multicast", channel=group)
node = subprocess.Popen([exe, "--interface", "udp_multicast", "--channel", group,
                         "--table", table], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
try:
    got, deadline = [], time.monotonic() + 20
    while time.monotonic() < deadline and len(got) < 2:      # FW_STATUS at 10 Hz
        r = raw.recv(0.5)
        if r is not None:
            got.append(bytes(r[0]).hex())
    raw.send(b"\xc1 not msgpack")                              # counted, not a crash
    raw.send(b"\x93\x01\x02\x03")                              # an array, no map
    bus.send(can.Message(arbitration_id=0x10, is_extended_id=True, data=b"\0" * 8))
    after, deadline = 0, time.monotonic() + 20
    while time.monotonic() < deadline and after < 2:           # still answering
        r = raw.recv(0.5)
        try:
            m = unpack_message(r[0], check=True) if r is not None else None
        except Exception:                                      # the garbage, echoed
            m = None
        if m is not None and m.arbitration_id == wire.FW_STATUS and not m.is_extended_id:
            after += 1
finally:
    bus.shutdown()
    node.terminate()
    out, err = node.communicate(timeout=20)
print(json.dumps({"datagrams": got, "after": after, "rc": node.returncode,
                  "summary": out.strip(), "stderr": err.strip()}))
"""


@needs_netns
def test_its_datagrams_are_python_cans_framing_and_garbage_does_not_stop_it(exe, paper_flut):
    import can
    import msgpack
    from can.interfaces.udp_multicast.utils import pack_message, unpack_message
    r = subprocess.run(netns.argv([sys.executable, "-c", PROBE, exe, str(paper_flut), netns.GROUP]),
                       cwd=ROOT, capture_output=True, text=True, timeout=120, check=False)
    assert r.returncode == 0, r.stderr[-2000:]
    res = json.loads(r.stdout.strip().splitlines()[-1])
    assert len(res["datagrams"]) == 2 and res["after"] == 2, res
    for hexed in res["datagrams"]:
        raw = bytes.fromhex(hexed)
        msg = unpack_message(raw, check=True)
        fields = msgpack.unpackb(raw, raw=False)
        assert fields["timestamp"] == 0.0
        # python-can packs the same Message (timestamp 0.0) to the same bytes
        same = can.Message(timestamp=0.0, arbitration_id=msg.arbitration_id,
                           is_extended_id=False, dlc=msg.dlc, data=msg.data)
        assert pack_message(same) == raw
    assert res["rc"] == 0 and "ticks=0" in res["summary"], res
    # the two datagrams and the extended frame, counted in its summary as fw-node counts them
    assert res["summary"].endswith(" skipped=3"), res


@needs_netns
def test_a_lockstep_run_over_udp_multicast_is_fw_nodes_run(exe, paper_flut, tmp_path):
    """hil run --firmware c and --firmware py over udp_multicast, each in a namespace of its
    own: the firmware traces and the plant traces identical, byte for byte."""
    for fw in ("c", "py"):
        argv = [sys.executable, "-m", "hil", "run", "--scenario", str(SMOKE), "--firmware", fw,
                "--interface", netns.INTERFACE, "--channel", netns.GROUP, "--table",
                str(paper_flut), "--out", str(tmp_path / fw), "--no-progress"]
        p = subprocess.run(netns.argv(argv), cwd=ROOT, capture_output=True, text=True, check=False,
                           timeout=600)
        assert p.returncode == 0, p.stderr[-2000:]
    for name in ("fw_trace.csv", "plant_trace.csv"):
        c, py = (tmp_path / "c" / name).read_bytes(), (tmp_path / "py" / name).read_bytes()
        assert c == py and len(c.splitlines()) > 1000, name
    assert "fw-node-c: ticks=" in (tmp_path / "c" / "fw-node.out").read_text()


# fw-node on the group, as PROBE has fw-node-c: two datagrams that are no frame and an
# extended frame, between two FW_STATUS; the summary it prints at SIGTERM counts the three as
# skipped, as fw-node-c's does.
SKIP_PROBE = r"""
import json, subprocess, sys, time
import can
from can.interfaces.udp_multicast.bus import GeneralPurposeUdpMulticastBus
from firmware_py import wire
group, argv = sys.argv[1], sys.argv[2:]
raw = GeneralPurposeUdpMulticastBus(group, 43113, 1)
bus = can.Bus(interface="udp_multicast", channel=group)
node = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

def status(deadline):
    while time.monotonic() < deadline:
        try:
            m = bus.recv(0.5)
        except can.CanError:        # our own garbage, echoed by the group
            continue
        if m is not None and m.arbitration_id == wire.FW_STATUS and not m.is_extended_id:
            return True
    return False

try:
    up = status(time.monotonic() + 60)          # FW_STATUS at 10 Hz once it is up
    raw.send(b"\xc1 not msgpack")
    raw.send(b"\x93\x01\x02\x03")
    bus.send(can.Message(arbitration_id=0x10, is_extended_id=True, data=b"\0" * 8))
    # two more FW_STATUS: the three went through its loop before the second
    after = status(time.monotonic() + 20) and status(time.monotonic() + 20)
finally:
    bus.shutdown()
    node.terminate()
    out, err = node.communicate(timeout=20)
print(json.dumps({"up": up, "after": after, "rc": node.returncode, "summary": out.strip(),
                  "stderr": err.strip()[-2000:]}))
"""


@needs_netns
def test_fw_node_prints_the_datagrams_it_skipped_as_fw_node_c_does(paper_flut):
    argv = [sys.executable, "-c", SKIP_PROBE, netns.GROUP, sys.executable, "-m", "firmware_py",
            "--interface", "udp_multicast",
            "--channel", netns.GROUP, "--table", str(paper_flut)]
    r = subprocess.run(netns.argv(argv), cwd=ROOT, capture_output=True, text=True, timeout=120,
                       check=False)
    assert r.returncode == 0, r.stderr[-2000:]
    res = json.loads(r.stdout.strip().splitlines()[-1])
    assert res["up"] and res["after"] and res["rc"] == 0, res
    last = res["summary"].splitlines()[-1]
    assert last.endswith(" skipped=3") and "superseded=0" in last, res
