"""Time one full firmware control tick in CPython -> bench/results/fw_tick.json.

A tick is Firmware.on_frame(WHEEL_ENC): decode and check the frame, encoder deltas,
odometry, reference integration, error, gain lookup (fuzzy: the table), laws (14),
(19)-(20), (17), saturation, TORQUE_CMD encode, and every telemetry_every-th tick the
status and telemetry frames. The encoder counts come from a small float plant run in
closed loop (outside the timed region), so the tick sees realistic, changing inputs.
Target (DESIGN 9): median <= 50 us.

    .venv/bin/python bench/fw_tick.py [--table build/paper.flut] [--ticks 20000]
"""
from __future__ import annotations

import argparse
import json
import math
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
    times.sort()
    telem = times  # all ticks, telemetry ticks included
    return {"median_us": round(statistics.median(telem), 2),
            "p99_us": round(telem[int(0.99 * (len(telem) - 1))], 2),
            "mean_us": round(statistics.fmean(telem), 2),
            "max_us": round(telem[-1], 2), "ticks": ticks,
            "overflows": fw.overflows, "faults": fw.faults}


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
    ap.add_argument("--ticks", type=int, default=20000)
    ap.add_argument("--out", default=str(ROOT / "bench" / "results" / "fw_tick.json"))
    args = ap.parse_args()
    result = {"python": platform.python_version(), "machine": platform.machine(),
              "target_median_us": 50, "command": "python bench/fw_tick.py"}
    table = Path(args.table)
    if table.exists():
        data = table.read_bytes()
        fw = ctl.Firmware(data)
        if fw.table_error:
            print(f"fw_tick: table {table} rejected: {fw.table_error}", file=sys.stderr)
            return 2
        result["fuzzy"] = bench(fw, ctl.MODE_FUZZY, args.ticks)
        result["classical"] = bench(ctl.Firmware(data), ctl.MODE_CLASSICAL, args.ticks)
        result["table"] = str(table.relative_to(ROOT) if table.is_relative_to(ROOT) else table)
    else:
        print(f"fw_tick: {table} not found (lut-gen build specs/paper_fis.toml -o "
              f"build/paper.flut): classical mode only", file=sys.stderr)
        result["classical"] = bench(ctl.Firmware(None, artifact=ClassicalOnly()),
                                    ctl.MODE_CLASSICAL, args.ticks)
        result["fuzzy"] = None
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=2) + "\n")
    for mode in ("fuzzy", "classical"):
        r = result.get(mode)
        if r:
            print(f"fw_tick {mode}: median {r['median_us']} us, p99 {r['p99_us']} us "
                  f"({r['ticks']} ticks, overflows {r['overflows']})")
    print(f"-> {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
