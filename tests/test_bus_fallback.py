"""Where no CAN socket can be had: the nodes still run as processes, on python-can's
udp_multicast bus, in private network namespaces that hold only loopback."""
import json
import subprocess
import sys
from pathlib import Path

import pytest

from hil.sandbox import backends, netns

ROOT = Path(__file__).resolve().parent.parent
HIL = [sys.executable, "-m", "hil"]
SMOKE = ROOT / "scenarios" / "short_smoke.toml"

needs_netns = pytest.mark.skipif(not netns.usable()[0], reason="no network namespace here: "
                                 + netns.usable()[1])


@needs_netns
def test_the_namespace_has_only_loopback_and_the_bus_in_the_environment(tmp_path):
    r = subprocess.run(netns.argv(["sh", "-c", "ip -o link; echo ROUTES; ip route"]),
                       capture_output=True, text=True, timeout=30)
    assert r.returncode == 0, r.stderr
    links = [ln.split(":")[1].strip() for ln in r.stdout.splitlines() if ": " in ln and "link/" in ln]
    assert links == ["lo"], r.stdout
    routes = r.stdout.split("ROUTES", 1)[1]
    assert "224.0.0.0/4 dev lo" in routes and "default" not in routes and "eth" not in routes


@needs_netns
@pytest.mark.skipif(backends.host_can_socket()[0], reason="this kernel has CAN: --backend host "
                    "takes the host's vcan, not the fallback")
def test_compare_without_any_can_runs_the_nodes_over_udp_multicast_and_says_so(tmp_path, paper_flut):
    out = tmp_path / "cmp"
    r = subprocess.run(HIL + ["compare", "--sandbox", "--backend", "host", "--scenario", str(SMOKE),
                              "--table", str(paper_flut), "--out", str(out), "--no-oracle",
                              "--no-matched", "--no-progress"],
                       cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    lines = r.stdout.strip().splitlines()
    for line in (lines[0], lines[-1]):
        assert "udp_multicast" in line and "not SocketCAN" in line and "host: " in line
    md = (out / "compare.md").read_text()
    assert "udp_multicast between processes in private network namespaces" in md
    for mode in ("fuzzy", "classical"):
        m = json.loads((out / mode / "metrics.json").read_text())
        assert m["runner"] == "processes" and m["can_bus"].startswith("udp_multicast")
        assert m["ticks"] == m["plant_ticks"] > 0
    # the bus log holds the harness's own frames too (udp_multicast does not echo them)
    ids = {ln.split()[2].split("#")[0] for ln in (out / "fuzzy" / "bus.log").read_text().splitlines()}
    assert {"010", "200"} <= ids, sorted(ids)       # FW_CMD and REF_SEG_A, sent by the harness


@needs_netns
def test_a_recorder_on_udp_multicast_gets_the_big_receive_buffer():
    """A loaded machine leaves the harness unscheduled for a moment: a recorder on
    udp_multicast then loses datagrams to a full socket buffer, as on SocketCAN, unless its
    buffer is grown as a SocketCAN recorder's is."""
    code = ("import socket; from hil.bus.channel import open_bus, RECORDER_BUFFER_BYTES as N\n"
            "for rec in (False, True):\n"
            "    b = open_bus(None, 'udp_multicast', record_all=rec)\n"
            "    print(b._multicast._socket.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF) >= N)\n"
            "    b.shutdown()\n")
    r = subprocess.run(netns.argv([sys.executable, "-c", code]), capture_output=True, text=True, check=False,
                       timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["False", "True"]


def test_where_only_qemu_tcg_boots_the_bus_runs_go_over_udp_unless_the_guest_is_named(monkeypatch):
    """An emulated CPU runs the nodes many times slower than the host: `hil compare
    --sandbox` takes udp_multicast on the host then and says why; a backend asked for by
    name, or a profile that needs SocketCAN, still gets the guest."""
    from hil.studies import bus_runs
    from hil.sandbox import choose
    tried = [choose.Verdict("host", False, "the kernel has no CAN", None),
             choose.Verdict("uml", False, "userspace - ptrace set fp regs failed", 3.0,
                            booted=True),
             choose.Verdict("qemu-tcg", True, "booted in 20.0 s", 20.0, booted=True)]
    monkeypatch.setattr(choose, "select", lambda names, *a, **k: (backends.make("qemu-tcg"), tried))
    monkeypatch.setattr(netns, "usable", lambda *a, **k: (True, "ok"))
    p = bus_runs.plan("auto")
    assert p.where == "udp_multicast" and p.backend is None
    assert "QEMU/TCG" in p.line and "--backend qemu-tcg" in p.line and "uml: userspace" in p.line
    for named in ("qemu-tcg", "qemu"):
        assert bus_runs.plan(named).where == "qemu-tcg"
    assert bus_runs.plan("auto", socketcan_only=True).where == "qemu-tcg"
    monkeypatch.setattr(netns, "usable", lambda *a, **k: (False, "no unshare"))
    assert bus_runs.plan("auto").where == "qemu-tcg"
