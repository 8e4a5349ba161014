"""The CiA 402 profile against the native one on a scenario (default paper_mixed), in
process on the in-order bus of tests/test_cia402_support.py, with the real gain table:
pose deviation between the two plant trajectories, tracking error figures of each, and
the bus load per control tick (worst-case bit stuffing, 1 Mbit/s), written to
bench/results/cia402.json.

    .venv/bin/python bench/cia402_compare.py [--scenario S] [--table build/paper.flut]
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))

from firmware_py import controller as ctl          # noqa: E402
from firmware_py import wire                       # noqa: E402
from firmware_py.lut import load_artifact          # noqa: E402
from test_cia402_support import Pump               # noqa: E402


def bus_load(run, bitrate=1e6):
    """Frames and worst-case bits per tick over the plant's RUNNING window."""
    first = next(i for i, f in enumerate(run.bus) if f[0] == "pl" and f[1] == wire.PLANT_STATUS
                 and (f[2][1] >> 4) == 1)
    last = max(i for i, f in enumerate(run.bus) if f[0] == "pl" and f[1] == wire.PLANT_STATUS
               and (f[2][1] >> 4) == 2)
    window = run.bus[first:last + 1]
    ticks = len(run.rows)
    bits = sum(wire.frame_bits_worst(len(d)) for _, _, d, _ in window)
    per_id = {}
    for _, cid, d, _ in window:
        per_id.setdefault(f"0x{cid:03X}", [0, len(d)])[0] += 1
    dt = run.sc.control_period_s
    return {"frames_per_tick": round(len(window) / ticks, 3),
            "bits_per_tick": round(bits / ticks, 1),
            "bus_load_at_control_rate": round(bits / ticks / (dt * bitrate), 4),
            "frames_by_id": {k: {"count": n, "dlc": dlc} for k, (n, dlc) in sorted(per_id.items())}}


def tracking(run):
    rows = [r for r in run.fw_rows if r[1] == ctl.STATE_ARMED]
    ex = [r[10] / 65536 for r in rows]
    ey = [r[11] / 65536 for r in rows]
    rms = lambda v: math.sqrt(sum(x * x for x in v) / len(v))   # noqa: E731
    return {"ticks": len(rows), "peak_ex_m": max(map(abs, ex)), "peak_ey_m": max(map(abs, ey)),
            "rms_ex_m": rms(ex), "rms_ey_m": rms(ey), "faults": run.core.fault_history}


def main():
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", default=str(ROOT / "scenarios" / "paper_mixed.toml"))
    ap.add_argument("--table", default=str(ROOT / "build" / "paper.flut"))
    ap.add_argument("--out", default=str(ROOT / "bench" / "results" / "cia402.json"))
    args = ap.parse_args()
    art = load_artifact(Path(args.table).read_bytes())
    result = {"scenario": Path(args.scenario).name, "table": args.table, "modes": {}}
    for mode in (ctl.MODE_FUZZY, ctl.MODE_CLASSICAL):
        runs = {}
        for profile in ("native", "cia402"):
            t0 = time.perf_counter()
            r = Pump(profile, args.scenario, mode=mode, artifact=art)
            r.start()
            r.run(200_000_000)
            runs[profile] = (r, time.perf_counter() - t0)
        a, b = runs["native"][0], runs["cia402"][0]
        n = min(len(a.rows), len(b.rows))
        dev = max(math.hypot(x.x - y.x, x.y - y.y) for x, y in zip(a.rows[:n], b.rows[:n]))
        dth = max(abs(math.remainder(x.theta - y.theta, 2 * math.pi))
                  for x, y in zip(a.rows[:n], b.rows[:n]))
        result["modes"][ctl.MODE_NAMES[mode]] = {
            "plant_ticks": {"native": len(a.rows), "cia402": len(b.rows)},
            "max_pose_deviation_m": dev, "max_heading_deviation_rad": dth,
            "tracking": {"native": tracking(a), "cia402": tracking(b)},
            "bus": {"native": bus_load(a), "cia402": bus_load(b)},
            "wall_s": {k: round(v[1], 2) for k, v in runs.items()},
        }
        m = result["modes"][ctl.MODE_NAMES[mode]]
        print(f"{ctl.MODE_NAMES[mode]}: max pose deviation {dev * 1000:.3f} mm, heading "
              f"{dth:.2e} rad; rms e_y native {m['tracking']['native']['rms_ey_m'] * 1000:.3f} mm "
              f"cia402 {m['tracking']['cia402']['rms_ey_m'] * 1000:.3f} mm; bus load native "
              f"{m['bus']['native']['bus_load_at_control_rate']:.1%} cia402 "
              f"{m['bus']['cia402']['bus_load_at_control_rate']:.1%}")
    Path(args.out).write_text(json.dumps(result, indent=1) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
