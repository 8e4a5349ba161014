"""Authenticated commands over a bus between processes: a keyed `hil run` (the harness's
session signing its commands to fw-node and to fw-node-c processes), and the attacks of
hil/studies/attack.py against each process. The vcan cases need SocketCAN:
`hil sandbox -- .venv/bin/python -m pytest -m vcan tests/test_auth_vcan.py`.

That a keyed run is authenticated and an attack refused does not depend on the bus: the
whole keyed run, and every attack against each process, runs over python-can's
udp_multicast in a private network namespace (hil/sandbox/netns.py, on every machine, at
native speed). Over vcan, where each tick and each process start costs an emulated guest
dearly, the keyed run's first 500 ticks, and two attacks that show the processes under
attack on SocketCAN: the flood (a full transmit queue is SocketCAN's) and the forged ARM
(the never-authenticated path)."""
from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest
import two_buses
from short_runs import smoke_copy
from vcan_channels import CHANNEL

from hil.bus import wire
from hil.bus.secoc import SEC_AUTH, read_key_file
from hil.report import buslog
from hil.run import runner
from hil.sandbox import netns
from hil.studies.attack import ATTACKS
from specfmt.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent
SECURED = ROOT / "scenarios" / "secured_smoke.toml"


def _need_c(firmware):
    if firmware == "c":
        from firmware_c.node_c import NodeCError, executable
        try:
            executable()
        except NodeCError as exc:
            pytest.skip(str(exc))


BUSES = [pytest.param("vcan", marks=pytest.mark.vcan), pytest.param("udp", id="udp_multicast")]
VCAN_RUN_S = 0.5        # of secured_smoke's 2 s: a keyed start, then signed segments


@pytest.mark.parametrize("bus", BUSES)
@pytest.mark.parametrize("firmware", ["py", "c"])
def test_a_keyed_run_over_the_bus_is_authenticated(firmware, bus, paper_flut, tmp_path):
    """The whole secured_smoke run over udp_multicast; its first 500 ticks over vcan."""
    _need_c(firmware)
    out = tmp_path / "run"
    if bus == "vcan":
        scenario = smoke_copy(tmp_path, VCAN_RUN_S, SECURED)
        m = runner.run_processes(str(scenario), "fuzzy", channel=CHANNEL,
                                 interface="socketcan", table=paper_flut, out=out,
                                 progress=False, firmware=firmware)["metrics"]
    else:
        scenario = SECURED
        r = two_buses.run(*two_buses.hil_run("udp", SECURED, out, paper_flut, "--firmware",
                                             firmware), timeout=600)
        assert r.returncode == 0, r.stderr[-2000:]
        m = json.loads((out / "metrics.json").read_text())
    sc = load_scenario(scenario)
    assert m["ticks"] == sc.n_ticks and m["firmware_faults_seen"] == []
    msgs = buslog.read_log(out / "bus.log")
    n_auth = sum(x.arbitration_id == wire.frame_id(SEC_AUTH) for x in msgs)
    assert n_auth > 0
    log = (out / "fw-node.out").read_text()
    assert "commands are authenticated" in log
    got = re.search(r"auth: accepted=(\d+) failed=(\d+) refused=(\d+)", log)
    # every authenticator on the bus verified (the stop's own may come after the node was
    # told to stop), none failed
    assert got and n_auth - 1 <= int(got.group(1)) <= n_auth
    assert got.group(2) == got.group(3) == "0"
    assert read_key_file(sc.key_file).hex() not in log
    assert int((out / "fw.freshness").read_text()) == 65536
    assert m["bus"]["bus_load"] < 0.35


VCAN_ATTACKS = ("forged_arm", "flood")


def _attacks_over_udp(sc, table, firmware: str, out: Path) -> dict:
    """`hil attack --interface udp_multicast` in a network namespace of its own."""
    ok, why = netns.usable()
    if not ok:
        pytest.skip(f"no network namespace here: {why}")
    argv = [sys.executable, "-m", "hil", "attack", "--scenario", str(SECURED), "--table",
            str(table), "--firmware", firmware, "--interface", netns.INTERFACE, "--channel",
            netns.GROUP, "--frames", "40", "--out", str(out)]
    r = subprocess.run(netns.argv(argv), cwd=ROOT, capture_output=True, text=True,
                       timeout=600, check=False)
    assert r.returncode == 0 and "Traceback" not in r.stderr, r.stdout + r.stderr
    return json.loads((out / "attacks.json").read_text())


@pytest.mark.parametrize("bus", BUSES)
@pytest.mark.parametrize("firmware", ["py", "c"])
def test_every_attack_over_the_bus_is_refused(firmware, bus, paper_flut, tmp_path):
    _need_c(firmware)
    sc = load_scenario(SECURED)
    if bus == "vcan":
        from hil.studies.vcan_attack import run_over_can
        attacks = VCAN_ATTACKS
        res = run_over_can(sc, paper_flut, read_key_file(sc.key_file), channel=CHANNEL,
                           frames=40, firmware=firmware, attacks=attacks, out=tmp_path)
    else:
        attacks = ATTACKS
        res = _attacks_over_udp(sc, paper_flut, firmware, tmp_path)
        assert res["interface"] == netns.INTERFACE
    assert set(res["attacks"]) == set(attacks)
    assert res["accepted"] == 0 and not res["state_changed"]
    for name, a in res["attacks"].items():
        assert a["floor_moved"] == 0, name
        assert a["owner_arms_after"] is True, name
        det = a["detected"]
        if name == "forged_arm":
            assert det["auth_unauthenticated"] >= a["tried"] - 1
        else:
            assert det["auth_failed"] > 0, name
    if "restart_replay" in attacks:
        assert res["attacks"]["restart_replay"]["resync_round_trips"] == 1
    assert res["attacks"]["flood"]["detected"]["auth_lockouts"] >= 1
