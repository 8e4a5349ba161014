"""Each fault against the clean run, in the in-process lockstep loop (deterministic):
detection latency in control ticks and the tracking-error penalty; then the supervision
(docs/safety.md): which fault each supervision case ends in, at which tick, and the
controlled stop's time and distance. Writes bench/results/faults.json.

    .venv/bin/python bench/faults.py [--scenario scenarios/short_smoke.toml]
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from firmware_py.controller import FAULT_NAMES, Firmware  # noqa: E402
from hil import faults, inprocess, runner  # noqa: E402
from specfmt.reference import Reference  # noqa: E402

CASES = {
    "clean": ({}, None),
    "drop 2 %": ({"drop": "0.02"}, None),
    "delay 2 ms": ({"delay_ms": "2"}, None),
    "duplicate 5 %": ({"dup": "0.05"}, None),
    "reorder 5 %": ({"reorder": "0.05"}, None),
    "corrupt 5 %": ({"corrupt": "0.05"}, None),
    "silence 0.3 s at 1 s": ({"silence": "1.0:0.3"}, 1.0),
    "babble 0x7FF at 2 kHz": ({"babble": "0x7ff:2000"}, None),
}


def run_case(sc, art, items, stale_ticks):
    cfg = dataclasses.replace(runner.firmware_config(sc, "fuzzy"), stale_ticks=stale_ticks)
    fw = Firmware(None, cfg, artifact=art)
    r = inprocess.InProcessRun(sc, fw, "fuzzy", faults=faults.parse_bus_faults(items, seed=1))
    r.run()
    ref = Reference(sc.segments, sc.reference_origin())
    err = np.array([np.hypot(ref.at(p.t).x - p.x, ref.at(p.t).y - p.y) for p in r.plant_rows])
    # the first FW_STATUS that reports a fault, on the simulated clock
    from hil import wire
    fault_t = None
    for m in r.messages:
        if m.arbitration_id == wire.frame_id(wire.FW_STATUS) and m.data[2]:
            fault_t = m.timestamp
            break
    return r, fw, err, fault_t


def supervision_cases(art) -> dict:
    """heading_opp with fuzzy gains (the robot spins away: TRACKING_LOST), and lateral_offset
    with classical gains and the wheel-speed limit lowered to 10 rad/s with no margin
    (OVERSPEED): where the run ended, and the controlled stop from the plant's trace."""
    from hil import analysis
    from hil import trace as trace_mod
    from specfmt.scenario import load_scenario
    out = {}
    limited = inprocess.ScaledClassical(art, (20.0, 20.0, 5.0, 30.0))
    limited.calibration["max_wheel_speed_rad_s"] = 10 << 16
    limited.calibration_frac_bits["max_wheel_speed_rad_s"] = 16
    cases = {"heading_opp fuzzy": ("scenarios/heading_opp.toml", "fuzzy", art, {}),
             "heading_opp classical": ("scenarios/heading_opp.toml", "classical", art, {}),
             "lateral_offset classical, limit 10 rad/s, margin 0":
                 ("scenarios/lateral_offset.toml", "classical", limited,
                  {"overspeed_margin_pct": 0})}
    for name, (path, mode, a, cfg_over) in cases.items():
        sc = load_scenario(ROOT / path)
        cfg = dataclasses.replace(runner.firmware_config(sc, mode), **cfg_over)
        fw = Firmware(None, cfg, artifact=a)
        r = inprocess.InProcessRun(sc, fw, mode)
        t0 = time.perf_counter()
        r.run()
        fw_tr = _fw_trace(r)
        pl = {c: np.array([getattr(rec, c) for rec in r.plant_rows], dtype=float)
              for c in trace_mod.PLANT_COLUMNS}
        tr = trace_mod.merge(fw_tr, pl, sc.reference(), sc.control_period_s)
        end = analysis.run_end(tr, sc.n_ticks, sc.control_period_s, plant=pl)
        v = sc.vehicle
        wheel = np.max((np.abs(pl["v"]) + v.half_track_m * np.abs(pl["omega"])) / v.wheel_radius_m)
        out[name] = {"end": end["summary"], "fault": end["fault"], "at_tick": end["at_tick"],
                     "stop": end.get("stop"), "stop_result": fw.stop_result,
                     "max_wheel_speed_rad_s": float(wheel), "wall_s": time.perf_counter() - t0}
        st = end.get("stop") or {}
        print(f"{name:50s} {end['summary']}; stop {st.get('time_s')} s, "
              f"{st.get('distance_m')} m; max wheel {wheel:.1f} rad/s", flush=True)
    return out


def _fw_trace(r) -> dict:
    from firmware_py.controller import TRACE_COLUMNS
    return {c: np.array([row[i] for row in r.fw_rows], dtype=float)
            for i, c in enumerate(TRACE_COLUMNS)}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", default=str(ROOT / "scenarios/short_smoke.toml"))
    p.add_argument("--table", default=str(ROOT / "build/paper.flut"))
    p.add_argument("--stale-ticks", type=int, default=50)
    p.add_argument("-o", "--output", default=str(ROOT / "bench/results/faults.json"))
    args = p.parse_args(argv)
    sc = runner.load_scenario(args.scenario)
    art = runner.load_artifact(args.table)
    period = sc.control_period_s
    results = {}
    clean_rms = None
    for name, (items, start_s) in CASES.items():
        t0 = time.perf_counter()
        r, fw, err, fault_t = run_case(sc, art, items, args.stale_ticks)
        rms = float(np.sqrt(np.mean(err ** 2)))
        clean_rms = rms if name == "clean" else clean_rms
        res = {"faults": [FAULT_NAMES[f] for f in fw.fault_history], "drops": fw.drops,
               "drop_reasons": dict(fw.drop_reasons), "lost": fw.lost,
               "plant_misses": r.plant.summary()["misses"],
               "watchdog_trips": r.plant.summary()["watchdog_trips"],
               "rms_position_error_m": rms, "max_position_error_m": float(err.max()),
               "rms_penalty_vs_clean": rms / clean_rms if clean_rms else None,
               "wall_s": time.perf_counter() - t0}
        if hasattr(r.link, "counters"):
            res["injected"] = r.link.counters()
        if start_s is not None and fault_t is not None:
            res["detection_latency_ticks"] = int(round((fault_t - start_s) / period))
        if fw.fault_history:
            res["rms_penalty_vs_clean"] = None   # the run stopped: error after FAULT is not tracking
        results[name] = res
        print(f"{name:24s} faults={res['faults']} drops={res['drops']} "
              f"rms={rms * 1e3:.2f} mm detection={res.get('detection_latency_ticks')}", flush=True)
    out = {"scenario": sc.name, "stale_ticks": args.stale_ticks, "cases": results,
           "supervision": supervision_cases(art)}
    Path(args.output).parent.mkdir(parents=True, exist_ok=True)
    Path(args.output).write_text(json.dumps(out, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
