"""Lockstep HIL rate over vcan against the raw two-process round-trip rate, same boot.

1. the yardstick: bench/vcan_rtt.py's ping-pong (one frame in flight, two processes);
2. `hil run` of a scenario in lockstep with fw-node and plant-sim as processes, recording
   every frame; its rate is ticks / (last TORQUE_CMD - first WHEEL_ENC) on the recorder's
   timestamps, so process start-up and arming are not counted;
3. the same run unrecorded (the harness's socket filtered to the frames it acts on):
   ticks / (ARMED .. FINISHED) on the harness's clock;
4. for scale, the in-process lockstep loop (no bus, no processes) in the same boot: what
   the two nodes' computation alone allows.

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

from hil.bus import wire  # noqa: E402
from hil.report import buslog  # noqa: E402
from hil.run import runner  # noqa: E402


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


def unrecorded_rate(scenario: str, mode: str, table: str, channel: str) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        res = runner.run_processes(scenario, mode, channel=channel, interface="socketcan",
                                   table=table, out=tmp, progress=False, record=False)
    m = res["metrics"]
    return {"ticks": m["ticks"], "loop_s": m["loop_wall_s"],
            "ticks_per_s": m["ticks"] / m["loop_wall_s"], "misses": m["timing"]["deadline_misses"]}


def inprocess_rate(scenario: str, mode: str, table: str) -> dict:
    import time

    from specfmt.scenario import load_scenario
    sc = load_scenario(scenario)
    art = runner.load_artifact(table)
    t0 = time.perf_counter()
    runner.simulate(sc, mode, artifact=art, link="direct")
    dt = time.perf_counter() - t0
    return {"ticks": sc.n_ticks, "loop_s": dt, "ticks_per_s": sc.n_ticks / dt}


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
    bare = unrecorded_rate(args.scenario, args.mode, args.table, args.channel)
    inproc = inprocess_rate(args.scenario, args.mode, args.table)
    res = {"where": os.environ.get("HIL_SANDBOX_BACKEND", "host"),
           "raw_round_trip": rtt, "lockstep": hil, "lockstep_unrecorded": bare,
           "inprocess": inproc,
           "ratio": hil["ticks_per_s"] / rtt["rate_per_s"],
           "ratio_unrecorded": bare["ticks_per_s"] / rtt["rate_per_s"],
           "target_ratio": 0.70}
    Path(args.output).parent.mkdir(parents=True, exist_ok=True)
    Path(args.output).write_text(json.dumps(res, indent=2) + "\n")
    print(json.dumps(res, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
