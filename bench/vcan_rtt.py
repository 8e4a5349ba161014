"""Raw two-process CAN round trip over vcan0: the yardstick for the lockstep HIL rate.

Runs `python -m hil.bus.vcan_peer echo` in a second process and ping-pongs N frames with it,
one in flight at a time (as lockstep does). Writes bench/results/vcan_rtt.json.
Needs vcan0: `hil sandbox -- .venv/bin/python bench/vcan_rtt.py`.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import can
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from hil.bus.channel import open_bus  # noqa: E402
from hil.bus.vcan_peer import PING_ID, PONG_ID, payload  # noqa: E402


def measure(n: int, channel: str = "vcan0", warmup: int = 200) -> dict:
    bus = open_bus(channel, "socketcan")
    bus.set_filters([{"can_id": PONG_ID, "can_mask": 0x7FF}])
    peer = subprocess.Popen([sys.executable, "-m", "hil.bus.vcan_peer", "echo", "--count",
                             str(n + warmup), "--channel", channel, "--interface", "socketcan"],
                            stdout=subprocess.PIPE, text=True)
    try:
        assert peer.stdout.readline().strip() == "READY"
        lat = []
        t_start = None
        for i in range(n + warmup):
            if i == warmup:
                t_start = time.perf_counter()
            t0 = time.perf_counter()
            bus.send(can.Message(arbitration_id=PING_ID, data=payload(i), is_extended_id=False))
            msg = bus.recv(timeout=5)
            if msg is None:
                raise RuntimeError(f"echo peer stopped answering at frame {i}")
            if i >= warmup:
                lat.append(time.perf_counter() - t0)
        elapsed = time.perf_counter() - t_start
        peer.wait(timeout=10)
    finally:
        if peer.poll() is None:
            peer.kill()
            peer.wait()
        bus.shutdown()
    lat_us = np.array(lat) * 1e6
    return {"round_trips": n, "elapsed_s": elapsed, "rate_per_s": n / elapsed,
            "latency_us": {"p50": float(np.percentile(lat_us, 50)),
                           "p90": float(np.percentile(lat_us, 90)),
                           "p99": float(np.percentile(lat_us, 99)),
                           "max": float(lat_us.max())}}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--count", type=int, default=5000)
    p.add_argument("--channel", default="vcan0")
    p.add_argument("-o", "--output", default=str(Path(__file__).parent / "results" / "vcan_rtt.json"))
    args = p.parse_args(argv)
    res = measure(args.count, args.channel)
    res["where"] = __import__("os").environ.get("HIL_SANDBOX_BACKEND", "host")
    Path(args.output).parent.mkdir(parents=True, exist_ok=True)
    Path(args.output).write_text(json.dumps(res, indent=2) + "\n")
    print(json.dumps(res, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
