"""The two multi-process buses of the tests (no tests here): SocketCAN's vcan (`-m vcan`,
inside `hil sandbox`, this worker's channels) and python-can's udp_multicast in a private
network namespace (hil/sandbox/netns.py), which every machine has. What a run over
processes shows whatever carries its frames (a node killed, Ctrl-C, the same torques as in
process) is asserted on both: over udp_multicast at native speed in the host suite, over
vcan once more, short, where each tick of Python nodes costs milliseconds of a guest."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from vcan_channels import CHANNEL, PEER

from hil.sandbox import netns

ROOT = Path(__file__).resolve().parent.parent

BUSES = [pytest.param("vcan", marks=pytest.mark.vcan, id="vcan"),
         pytest.param("udp", id="udp_multicast")]

_ns: dict = {}


def netns_ok() -> tuple[bool, str]:
    if "ok" not in _ns:
        _ns["ok"] = netns.usable()
    return _ns["ok"]


def need_netns() -> None:
    ok, why = netns_ok()
    if not ok:
        pytest.skip(f"no network namespace here: {why}")


def hil_run(bus: str, scenario, out: Path, table, *extra) -> tuple[list[str], dict]:
    """argv and environment of `hil run` over `bus` (udp: in a network namespace of its own)."""
    argv = [sys.executable, "-m", "hil", "run", "--scenario", str(scenario), "--table",
            str(table), "--out", str(out), "--no-progress", *extra]
    env = dict(os.environ)
    if bus == "vcan":
        return argv + ["--interface", "socketcan", "--channel", CHANNEL, "--plant-channel", PEER], env
    need_netns()
    env.update(netns.env("test"))
    return netns.argv(argv + ["--interface", netns.INTERFACE, "--channel", netns.GROUP]), env


def run(argv, env, timeout=900) -> subprocess.CompletedProcess:
    return subprocess.run(argv, env=env, cwd=ROOT, capture_output=True, text=True, check=False,
                          timeout=timeout)
