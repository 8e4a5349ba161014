"""Lockstep HIL rate over vcan against the raw two-process round-trip rate, same boot.

1. the yardstick: bench/vcan_rtt.py's ping-pong (one frame in flight, two processes);
2. `hil run` of a scenario in lockstep with fw-node and plant-sim as processes; its rate is
   ticks / (last TORQUE_CMD - first WHEEL_ENC) on the harness's receive timestamps, so
   process start-up and arming are not counted.

Writes bench/results/hil.json (the target is ratio >= 0.70). Needs vcan0:
    hil sandbox -- .venv/bin/python bench/hil_rate.py
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from hil import buslog, runner, wire  # noqa: E402


def lockstep_rate(scenario: str, mode: str, table: str, channel: str) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        res = runner.run_processes(scenario, mode, channel=channel, interface="socketcan",
                                   table=table, out=tmp, progress=False)
        msgs = buslog.read_log(Path(tmp) / "bus.log")
    eid, tid = wire.frame_id(wire.WHEEL_ENC), wire.frame_id(wire.TORQUE_CMD)
    t_first = next(m.timestamp for m in msgs if m.arbitration_id == eid)
    t_last = [m.timestamp for m in msgs if m.arbitration_id == tid][-1]
    ticks = res["metrics"]["ticks"]
    return {"scenario": scenario, "mode": mode, "ticks": ticks,
            "loop_s": t_last - t_first, "ticks_per_s": ticks / (t_last - t_first),
            "misses": res["metrics"]["timing"]["deadline_misses"],
            "round_trip_p50_s": res["metrics"]["timing"]["latency_p50_s"],
            "round_trip_p99_s": res["metrics"]["timing"]["latency_p99_s"]}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", default="scenarios/short_smoke.toml")
    p.add_argument("--mode", default="fuzzy", choices=("fuzzy", "classical"))
    p.add_argument("--table", default="build/paper.flut")
    p.add_argument("--channel", default="vcan0")
    p.add_argument("--rtt-count", type=int, default=5000)
    p.add_argument("-o", "--output", default=str(ROOT / "bench" / "results" / "hil.json"))
    args = p.parse_args(argv)
    import vcan_rtt
    rtt = vcan_rtt.measure(args.rtt_count, args.channel)
    hil = lockstep_rate(args.scenario, args.mode, args.table, args.channel)
    res = {"where": "UML sandbox" if os.environ.get("HIL_SANDBOX") else "host",
           "raw_round_trip": rtt, "lockstep": hil,
           "ratio": hil["ticks_per_s"] / rtt["rate_per_s"], "target_ratio": 0.70}
    Path(args.output).parent.mkdir(parents=True, exist_ok=True)
    Path(args.output).write_text(json.dumps(res, indent=2) + "\n")
    print(json.dumps(res, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
