"""Time one full firmware control tick in CPython -> bench/results/fw_tick.json.

A tick is Firmware.on_frame(WHEEL_ENC): decode and check the frame, encoder deltas,
odometry, reference integration, error, gain lookup (fuzzy: the table), laws (14),
(19)-(20), (17), saturation, TORQUE_CMD encode, and every telemetry_every-th tick the
status and telemetry frames. The encoder counts come from a small float plant run in
closed loop (outside the timed region), so the tick sees realistic, changing inputs.
Target (DESIGN 9): median <= 50 us.

    .venv/bin/python bench/fw_tick.py [--table build/paper.flut] [--ticks 20000] [--repeat 3]
"""
from __future__ import annotations

import argparse
import json
import math
import os
import platform
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from firmware_py import controller as ctl  # noqa: E402
from firmware_py import wire  # noqa: E402

P = {"r": 0.1, "R": 0.4, "d": 0.5, "m": 30.0, "I": 15.0, "cpr": 65536, "bits": 24}


class Plant:
    def __init__(self):
        self.s = [0.0] * 7          # x y th v w phi_r phi_l

    def counts(self):
        m = (1 << P["bits"]) - 1
        return tuple(int(math.floor(phi / (2 * math.pi) * P["cpr"])) & m for phi in self.s[5:])

    def step(self, tr, tl, dt=1e-3, n=4):
        x, y, th, v, w, pr, pl = self.s
        h = dt / n
        for _ in range(n):
            dv = ((tr + tl) / P["r"] + P["m"] * P["d"] * w * w) / P["m"]
            dw = (P["R"] * (tr - tl) / P["r"] - P["m"] * P["d"] * w * v) / P["I"]
            x, y, th = x + h * v * math.cos(th), y + h * v * math.sin(th), th + h * w
            pr, pl = pr + h * (v + P["R"] * w) / P["r"], pl + h * (v - P["R"] * w) / P["r"]
            v, w = v + h * dv, w + h * dw
        self.s = [x, y, th, v, w, pr, pl]


class Counter:
    def __init__(self):
        self.c = {}

    def frame(self, arb_id, **v):
        c = self.c.get(arb_id, 0)
        self.c[arb_id] = (c + 1) & 0xF
        return wire.pack(arb_id, c, **v)


def bench(fw, mode: int, ticks: int) -> dict:
    tx = Counter()
    q12 = lambda x: int(round(x * 4096))  # noqa: E731
    segs = [(1000, 0.0, 0.0, 0.5, 0.0), (4000, 0.5, 0.0, 0.0, 0.3), (4000, 0.5, 1.2, 0.0, -0.3),
            (60000, 0.5, 0.0, 0.0, 0.0)]
    fw.on_frame(wire.REF_ORIGIN, tx.frame(wire.REF_ORIGIN, Y=q12(0.05)), 0)
    for seq, (dur, v, w, a, al) in enumerate(segs):
        fw.on_frame(wire.REF_SEG_A, tx.frame(wire.REF_SEG_A, SEQ=seq, DUR=dur, V_R=q12(v),
                                             W_R=q12(w)), 0)
        fw.on_frame(wire.REF_SEG_B, tx.frame(wire.REF_SEG_B, SEQ=seq, A_R=q12(a),
                                             ALPHA_R=q12(al)), 0)
    fw.on_frame(wire.FW_CMD, tx.frame(wire.FW_CMD, CMD=ctl.CMD_ARM, MODE=mode), 0)
    assert fw.state == ctl.STATE_ARMED, fw.table_error
    plant = Plant()
    times = []
    clock = time.perf_counter_ns
    for k in range(ticks):
        er, el = plant.counts()
        data = tx.frame(wire.WHEEL_ENC, ENC_R=er, ENC_L=el)
        now = k * 1000
        t0 = clock()
        out = fw.on_frame(wire.WHEEL_ENC, data, now)
        t1 = clock()
        times.append((t1 - t0) / 1000)
        _, sig = wire.unpack(wire.TORQUE_CMD, out[0][1])
        plant.step(sig["TAU_R"] / 1000, sig["TAU_L"] / 1000)
    assert fw.state == ctl.STATE_ARMED, fw.summary()
    return {"times": times, "overflows": fw.overflows, "faults": fw.faults}


def bench_repeated(make_fw, mode: int, ticks: int, repeat: int) -> dict:
    """`repeat` closed-loop runs; all ticks pooled (telemetry ticks included), and the
    least disturbed run's median (the machine is shared: load shows in the pooled p99)."""
    runs = [bench(make_fw(), mode, ticks) for _ in range(repeat)]
    pooled = sorted(t for r in runs for t in r["times"])
    return {"median_us": round(statistics.median(pooled), 2),
            "p99_us": round(pooled[int(0.99 * (len(pooled) - 1))], 2),
            "mean_us": round(statistics.fmean(pooled), 2),
            "best_run_median_us": round(min(statistics.median(r["times"]) for r in runs), 2),
            "run_medians_us": [round(statistics.median(r["times"]), 2) for r in runs],
            "ticks": ticks * repeat, "overflows": sum(r["overflows"] for r in runs),
            "faults": sum(r["faults"] for r in runs)}


class ClassicalOnly:
    """The calibration without tables, for a classical-mode figure when no table is built."""
    frac = dict(ctl.CALIBRATION_Q)

    def __init__(self):
        v = {"wheel_radius_m": 0.1, "half_track_m": 0.4, "com_offset_m": 0.5, "mass_kg": 30,
             "inertia_kgm2": 15, "torque_limit_nm": 15, "counts_per_rev": 65536,
             "counter_bits": 24, "control_period_us": 1000, "kc_x": 20, "kc_y": 20,
             "kc_th": 5, "kd": 30}
        self.calibration = {k: int(round(x * (1 << self.frac[k]))) for k, x in v.items()}
        self.calibration_frac_bits = self.frac

    def gains(self, *e):
        raise RuntimeError("no tables")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--table", default=str(ROOT / "build" / "paper.flut"))
    ap.add_argument("--ticks", type=int, default=20000, help="ticks per run")
    ap.add_argument("--repeat", type=int, default=3, help="runs per mode")
    ap.add_argument("--out", default=str(ROOT / "bench" / "results" / "fw_tick.json"))
    args = ap.parse_args()
    result = {"python": platform.python_version(), "machine": platform.machine(),
              "cpus": os.cpu_count(), "load_average_1min_before": round(os.getloadavg()[0], 2),
              "target_median_us": 50, "command": "python bench/fw_tick.py"}
    table = Path(args.table)
    if table.exists():
        data = table.read_bytes()
        fw = ctl.Firmware(data)
        if fw.table_error:
            print(f"fw_tick: table {table} rejected: {fw.table_error}", file=sys.stderr)
            return 2
        result["fuzzy"] = bench_repeated(lambda: ctl.Firmware(data), ctl.MODE_FUZZY,
                                         args.ticks, args.repeat)
        result["classical"] = bench_repeated(lambda: ctl.Firmware(data), ctl.MODE_CLASSICAL,
                                             args.ticks, args.repeat)
        art = fw.artifact
        n = 2000
        t0 = time.perf_counter_ns()
        for i in range(n):
            art.gains(i * 7, i * 5, i * 31 - 30000)
        result["table_gains_call_us"] = round((time.perf_counter_ns() - t0) / n / 1000, 2)
        result["table"] = str(table.relative_to(ROOT) if table.is_relative_to(ROOT) else table)
    else:
        print(f"fw_tick: {table} not found (lut-gen build specs/paper_fis.toml -o "
              f"build/paper.flut): classical mode only", file=sys.stderr)
        result["classical"] = bench_repeated(lambda: ctl.Firmware(None, artifact=ClassicalOnly()),
                                             ctl.MODE_CLASSICAL, args.ticks, args.repeat)
        result["fuzzy"] = None
    result["load_average_1min_after"] = round(os.getloadavg()[0], 2)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=2) + "\n")
    for mode in ("fuzzy", "classical"):
        r = result.get(mode)
        if r:
            print(f"fw_tick {mode}: median {r['median_us']} us (best run {r['best_run_median_us']}),"
                  f" p99 {r['p99_us']} us ({r['ticks']} ticks, overflows {r['overflows']})")
    print(f"-> {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
