"""The bus of last resort: python-can's udp_multicast in a private network namespace.

Where no kernel CAN can be had (no host vcan, no guest that boots), fw-node, plant-sim and
the harness can still run as separate processes on python-can's `udp_multicast` interface.
A multicast datagram with TTL 1 still leaves by the default route onto the machine's
network, so every such process runs in a network namespace of its own making that has only
loopback (and a multicast route on it): nothing leaves the machine.
"""
from __future__ import annotations

import os
import subprocess

INTERFACE = "udp_multicast"
GROUP = "239.74.163.2"      # python-can's default IPv4 group
_SETUP = "ip link set lo up && ip route add 224.0.0.0/4 dev lo && exec \"$@\""


def argv(cmd: list[str]) -> list[str]:
    """cmd in a new network namespace with loopback multicast (root, or a user namespace
    where the kernel allows it)."""
    pre = ["unshare", "--net"] + ([] if os.geteuid() == 0 else ["--map-root-user"])
    return [*pre, "sh", "-c", _SETUP, "hil-netns", *cmd]


def env(note: str) -> dict:
    """The environment that points the harness (and the nodes it starts) at that bus."""
    return {"HIL_CAN_INTERFACE": INTERFACE, "HIL_CAN_CHANNEL": GROUP, "HIL_BUS_NOTE": note}


def usable(timeout: float = 10.0) -> tuple[bool, str]:
    try:
        r = subprocess.run(argv(["true"]), capture_output=True, text=True, timeout=timeout)
    except FileNotFoundError:
        return False, "no unshare (util-linux)"
    except subprocess.TimeoutExpired:
        return False, f"unshare did not return within {timeout:g} s"
    if r.returncode != 0:
        line = (r.stderr.strip().splitlines() or [f"exit {r.returncode}"])[0]
        return False, f"cannot make a network namespace: {line}"
    return True, "private network namespace with loopback multicast"
