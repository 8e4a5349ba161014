"""Plant speed: simulated seconds per wall second, with and without the CAN node.

    .venv/bin/python bench/plant_step.py [--scenario scenarios/paper_mixed.toml] [--seconds 5]

Writes bench/results/plant.json. Three figures, each for `--seconds` simulated seconds,
best of `--repeat` runs (median beside it):
  model       Plant.step + encoder_counts + pose_fix per tick (the in-process oracle path)
  node_core   PlantNode in lockstep with a fake firmware answering in-process: adds the
              frame packing (cantools + CRC) of WHEEL_ENC/POSE_FIX and the TORQUE_CMD checks
  virtual_bus PlantNode.run on python-can's virtual bus against a fake firmware thread
              (both in one process: shares the GIL, so a lower bound for two processes)
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import threading
import time
import uuid
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import can  # noqa: E402

from plant_sim import wire  # noqa: E402
from plant_sim.model import Plant  # noqa: E402
from plant_sim.node import PlantNode, run  # noqa: E402
from specfmt.scenario import load_scenario  # noqa: E402

DB = wire.database()
_TC = DB.get_message_by_frame_id(wire.TORQUE_CMD)
_FS = DB.get_message_by_frame_id(wire.FW_STATUS)


def torque(cnt, echo):
    return wire.seal(wire.TORQUE_CMD, _TC.encode(
        {"CRC": 0, "CNT": cnt & 15, "ECHO": echo, "TAU_R": 1500, "TAU_L": 1000}, scaling=False))


ARMED = wire.seal(wire.FW_STATUS, _FS.encode(
    {"CRC": 0, "CNT": 0, "STATE": 1, "MODE": 0, "FAULT": 0, "DROPS": 0, "OVERFLOWS": 0,
     "TICK": 0}, scaling=False))


def bench_model(sc):
    p = Plant(None, sc)
    t = time.perf_counter()
    while not p.finished:
        p.encoder_counts()
        p.pose_fix()
        p.step(1.5, 1.0)
    return time.perf_counter() - t


def bench_core(sc):
    node = PlantNode(sc)
    node.start(0.0)
    node.handle(wire.FW_STATUS, ARMED, 0.0)
    answers = [torque(k, k & 15) for k in range(16)]   # precomputed: measure the plant
    k = 0
    t = time.perf_counter()
    while not node.done:
        node.handle(wire.TORQUE_CMD, answers[k & 15], 0.0)
        k += 1
    return time.perf_counter() - t


def bench_virtual(sc):
    ch = f"bench-{uuid.uuid4().hex}"
    plant_bus = can.Bus(interface="virtual", channel=ch)
    fw_bus = can.Bus(interface="virtual", channel=ch)
    answers = [torque(k, k & 15) for k in range(16)]

    def fw():
        k = 0
        fw_bus.send(can.Message(arbitration_id=wire.FW_STATUS, data=ARMED, is_extended_id=False))
        while True:
            m = fw_bus.recv(timeout=2.0)
            if m is None:
                return
            if m.arbitration_id == wire.WHEEL_ENC:
                fw_bus.send(can.Message(arbitration_id=wire.TORQUE_CMD, data=answers[k & 15],
                                        is_extended_id=False))
                k += 1
            elif m.arbitration_id == wire.PLANT_STATUS and m.data[1] >> 4 == 2:
                return

    th = threading.Thread(target=fw, daemon=True)
    node = PlantNode(sc, lockstep_timeout_s=1.0)
    t = time.perf_counter()
    th.start()
    run(node, plant_bus, time.monotonic)
    elapsed = time.perf_counter() - t
    th.join(5)
    plant_bus.shutdown()
    fw_bus.shutdown()
    return elapsed


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", default="scenarios/paper_mixed.toml")
    ap.add_argument("--seconds", type=float, default=5.0, help="simulated seconds per figure")
    ap.add_argument("--repeat", type=int, default=3,
                    help="runs per figure; the best is reported (the machine is shared)")
    ap.add_argument("--out", default="bench/results/plant.json")
    args = ap.parse_args()
    import dataclasses
    sc = load_scenario(args.scenario)
    sc = dataclasses.replace(sc, run=dataclasses.replace(sc.run, duration_s=args.seconds))
    results = {}
    for name, fn in (("model", bench_model), ("node_core", bench_core), ("virtual_bus", bench_virtual)):
        walls = sorted(fn(sc) for _ in range(max(1, args.repeat)))
        wall = walls[0]
        results[name] = {"wall_s": round(wall, 4), "wall_s_median": round(walls[len(walls) // 2], 4),
                         "sim_s": args.seconds,
                         "sim_s_per_wall_s": round(args.seconds / wall, 3),
                         "us_per_tick": round(wall / sc.n_ticks * 1e6, 2)}
        print(f"{name:12s} {results[name]['sim_s_per_wall_s']:8.3f} sim s / wall s"
              f"  ({results[name]['us_per_tick']:.1f} us/tick)")
    doc = {"scenario": args.scenario, "control_rate_hz": sc.run.control_rate_hz,
           "substeps": sc.run.substeps, "python": platform.python_version(),
           "machine": platform.machine(), "repeat": args.repeat,
           "load_average_1min": round(os.getloadavg()[0], 2), "results": results}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(doc, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
