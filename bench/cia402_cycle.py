"""CPython cost of the firmware's side of one control cycle, native vs the cia402 profiles
-> bench/results/cia402_cycle.json.

native: Firmware.on_frame(WHEEL_ENC) (decode, tick, TORQUE_CMD). cia402: the two TPDO1
frames into Cia402Firmware.on_frame, the second of which runs the same control tick and
builds both RPDOs (plus, in the adapter, the WHEEL_ENC frame it hands the core).
cia402_dual_axis (--axes-per-node 2): the one TPDO2 with both positions (and the statusword
TPDO1 of the cycles that have one), one RPDO1. Runs the first --ticks of the scenario closed
loop on the in-order bus of tests/test_cia402_support.py with the real table; only the
firmware calls are timed.

    .venv/bin/python bench/cia402_cycle.py [--ticks 5000] [--table build/paper.flut]
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))

from firmware_py import cia402 as p402      # noqa: E402
from firmware_py import controller as ctl   # noqa: E402
from firmware_py import wire                # noqa: E402
from firmware_py.lut import load_artifact   # noqa: E402
from test_cia402_support import Pump        # noqa: E402


def timed(run, ids):
    """Wrap the firmware's frame entry so that frames of `ids` are timed, per tick."""
    samples = []
    if run.fw is not None:
        inner = run.fw.on_frame
        holder = run.fw
    else:
        inner = run.core.on_frame
        holder = run.core
    acc = [0.0]

    def on_frame(cid, data, now):
        if cid not in ids:
            return inner(cid, data, now)
        t0 = time.perf_counter()
        out = inner(cid, data, now)
        acc[0] += time.perf_counter() - t0
        if cid == ids[-1]:
            samples.append(acc[0])
            acc[0] = 0.0
        return out

    holder.on_frame = on_frame
    return samples


def main():
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", default=str(ROOT / "scenarios" / "paper_mixed.toml"))
    ap.add_argument("--table", default=str(ROOT / "build" / "paper.flut"))
    ap.add_argument("--ticks", type=int, default=5000)
    ap.add_argument("--out", default=str(ROOT / "bench" / "results" / "cia402_cycle.json"))
    args = ap.parse_args()
    art = load_artifact(Path(args.table).read_bytes())
    res = {"scenario": Path(args.scenario).name, "ticks": args.ticks, "python": sys.version.split()[0]}
    for name, profile, ids, cfg in (
            ("native", "native", (wire.WHEEL_ENC,), {}),
            ("cia402", "cia402", (p402.TPDO1_BASE + 2, p402.TPDO1_BASE + 3), {}),
            ("cia402_dual_axis", "cia402", (p402.TPDO1_BASE + 2, p402.TPDO2_BASE + 2),
             {"axes_per_node": 2})):
        run = Pump(profile, args.scenario, mode=ctl.MODE_FUZZY, artifact=art, **cfg)
        samples = timed(run, ids)
        run.start()
        run.run_until(lambda: len(run.rows) >= args.ticks, 10 ** 9)
        us = sorted(s * 1e6 for s in samples[10:])
        res[name] = {"cycles": len(us), "median_us": round(statistics.median(us), 1),
                     "p90_us": round(us[int(0.9 * len(us))], 1),
                     "p99_us": round(us[int(0.99 * len(us))], 1)}
        print(name, res[name])
    Path(args.out).write_text(json.dumps(res, indent=1) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
