"""Each fault against the clean run, in process (deterministic): detection latency in
control ticks, the tracking-error penalty, and whether the case left a trace: a detected
fault, tracking changed by more than MEASURABLE, or frames that the nodes' own checks
caught and counted (the firmware's drops by reason, lost and foreign-id frames; the
drive's rejected commands and deadline misses), each figure named; then the supervision
(docs/safety.md): which fault each supervision case ends in, at which tick, and the
controlled stop's time and distance. Writes bench/results/faults.json.

    .venv/bin/python bench/faults.py [--scenario scenarios/short_smoke.toml]
                                     [--delay-scenario scenarios/paper_mixed.toml]

Three groups:
  cases       the bus faults on --scenario; lockstep except where a case needs the plant on
              its own clock (a delay, a bus bitrate: hil/run/clocked.py)
  delays      delay_ms 0, 0.5, 1, 2, 5 on --delay-scenario, fuzzy and classical, with the
              plant on its own clock, without bus timing and on a 1 Mbit/s bus; the penalty
              is against delay 0 on the same bus
  starvation  a babbling node on an id below every control frame at a rate that fills a
              1 Mbit/s bus, from 1 s on: ticks until the firmware enters FAULT
  slow bus    the loop on a bus it overloads (125 kbit/s: the encoder frames come ever
              later) and on one it just fills (250 kbit/s: the low ids starve, the loop
              keeps pace a period late)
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
from hil.bus import faults  # noqa: E402
from hil.run import classical, clocked, inprocess, runner  # noqa: E402
from specfmt.reference import Reference  # noqa: E402

MEASURABLE = 1e-3        # a relative change of the RMS position error above this is a trace

# name: (fault items, start of the fault in s or None, bus bitrate or None)
CASES = {
    "clean": ({}, None, None),
    "clean, 1 Mbit/s bus": ({}, None, 1e6),
    "drop 2 %": ({"drop": "0.02"}, None, None),
    "delay 2 ms": ({"delay_ms": "2"}, None, None),
    "duplicate 5 %": ({"dup": "0.05"}, None, None),
    "reorder 5 %": ({"reorder": "0.05"}, None, None),
    "corrupt 5 %": ({"corrupt": "0.05"}, None, None),
    "silence 0.3 s at 1 s": ({"silence": "1.0:0.3"}, 1.0, None),
    "babble 0x7FF at 2 kHz": ({"babble": "0x7ff:2000"}, None, None),
    "babble 0x7FF at 2 kHz, 1 Mbit/s bus": ({"babble": "0x7ff:2000"}, None, 1e6),
    "starvation: babble 0x001 at 10 kHz from 1 s, 1 Mbit/s bus":
        ({"babble": "0x001:10000:1.0"}, 1.0, 1e6),
    "overloaded bus: 125 kbit/s": ({}, 0.0, 125e3),
    "full bus: 250 kbit/s": ({}, None, 250e3),
}
# the firmware's drop reasons and the drive's rejections, as the verdict names them
_REASONS = {"duplicate": "duplicates", "counter": "out of order", "crc": "bad CRC",
            "length": "bad length", "content": "unusable content"}
DELAYS_MS = ("0", "0.5", "1", "2", "5")


def run_case(sc, art, items, stale_ticks, mode="fuzzy", bitrate=None):
    spec = faults.parse_bus_faults(items, seed=1)
    on_clock = runner.clocked(sc, spec, bitrate)
    cfg = dataclasses.replace(
        runner.firmware_config(sc, mode, "realtime" if on_clock else "lockstep"),
        stale_ticks=stale_ticks)
    fw = Firmware(None, cfg, artifact=art)
    if on_clock:
        r = clocked.clocked_run(sc, fw, mode, bitrate=bitrate, faults=spec)
    else:
        r = inprocess.lockstep_run(sc, fw, mode, faults=spec)
    r.run()
    ref = Reference(sc.segments, sc.reference_origin())
    err = np.array([np.hypot(ref.at(p.t).x - p.x, ref.at(p.t).y - p.y) for p in r.plant_rows])
    # when the firmware entered FAULT, on the plant's tick clock (s)
    fault_t = None
    if on_clock:
        if r.fault_events:
            fault_t = (r.fault_events[0][0] - r.run_start_ns) / 1e9
    else:
        from hil.bus import wire
        for m in r.messages:    # the first FW_STATUS that reports a fault
            if m.arbitration_id == wire.frame_id(wire.FW_STATUS) and m.data[2]:
                fault_t = m.timestamp
                break
    return r, fw, err, fault_t, on_clock


def summarise(r, fw, err, on_clock, clean_rms):
    rms = float(np.sqrt(np.mean(err ** 2)))
    s = r.plant.summary()
    res = {"clock": "plant clock" if on_clock else "lockstep",
           "faults": [FAULT_NAMES[f] for f in fw.fault_history], "drops": fw.drops,
           "drop_reasons": dict(fw.drop_reasons), "lost": fw.lost,
           "plant_misses": s["misses"], "watchdog_trips": s["watchdog_trips"],
           "rms_position_error_m": rms, "max_position_error_m": float(err.max()),
           "rms_penalty_vs_clean": rms / clean_rms if clean_rms else None}
    counters = r.counters()
    if counters:
        res["injected"] = counters
    if on_clock and r.link.bitrate:
        rep = r.bus_report()
        res["bus"] = {k: rep[k] for k in ("busy_fraction", "offered_load", "still_queued",
                                          "max_queue", "overloaded")}
    res["counted"] = counted(r, fw)
    res["firmware_foreign"] = fw.foreign
    res["firmware_max_lag_us"] = fw.max_lag_us
    changed = bool(clean_rms) and abs(rms / clean_rms - 1) > MEASURABLE
    if fw.fault_history:
        res["rms_penalty_vs_clean"] = None   # the run stopped: error after FAULT is not tracking
        res["trace"] = "detected: " + ",".join(res["faults"])
    else:
        parts = ([f"tracking changed {100 * (rms / clean_rms - 1):+.2f} %"] if changed else [])
        parts += [f"{who} counted {', '.join(what)}" for who, what in res["counted"].items() if what]
        res["trace"] = "; ".join(parts) if parts else "none"
    return res


def counted(r, fw) -> dict:
    """What each node's own checks caught, as figures: the firmware's drops by reason, the
    frames its counters say were lost, frames of ids outside the protocol; the drive's
    rejected commands, its deadline misses (a tick whose own command had not arrived) and
    watchdog trips. Every figure is zero on the clean run."""
    s = r.plant.summary()
    firmware = [f"{n} {_REASONS[k]}" for k, n in fw.drop_reasons.items() if n]
    firmware += [f"{n} {what}" for n, what in ((fw.lost, "lost (counter gaps)"),
                                               (fw.foreign, "foreign-id frames")) if n]
    drive = [f"{n} rejected ({k})" for k, n in s["rejected"].items() if n]
    drive += [f"{n} {what}" for n, what in ((s["misses"], "deadline misses"),
                                            (s["watchdog_trips"], "watchdog trips")) if n]
    return {"firmware": firmware, "drive": drive}


def supervision_cases(art) -> dict:
    """heading_opp with fuzzy gains (the robot spins away: TRACKING_LOST), and lateral_offset
    with classical gains and the wheel-speed limit lowered to 10 rad/s with no margin
    (OVERSPEED): where the run ended, and the controlled stop from the plant's trace."""
    from hil.report import analysis
    from hil.report import trace as trace_mod
    from specfmt.scenario import load_scenario
    out = {}
    limited = classical.ScaledClassical(art, (20.0, 20.0, 5.0, 30.0))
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
        r = inprocess.lockstep_run(sc, fw, mode)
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
    p.add_argument("--delay-scenario", default=str(ROOT / "scenarios/paper_mixed.toml"))
    p.add_argument("--table", default=str(ROOT / "build/paper.flut"))
    p.add_argument("--stale-ticks", type=int, default=50)
    p.add_argument("--skip-delays", action="store_true", help="only the fault cases")
    p.add_argument("-o", "--output", default=str(ROOT / "bench/results/faults.json"))
    args = p.parse_args(argv)
    sc = runner.load_scenario(args.scenario)
    art = runner.load_artifact(args.table)
    period = sc.control_period_s
    results = {}
    clean_rms = {}          # per bus bitrate: the cases on a timed bus against its clean run
                            # ("clean" cases: no fault, the reference of their bitrate)
    for name, (items, start_s, bitrate) in CASES.items():
        t0 = time.perf_counter()
        r, fw, err, fault_t, on_clock = run_case(sc, art, items, args.stale_ticks,
                                                 bitrate=bitrate)
        # a bitrate without a clean run of its own: against the loop on the 1 Mbit/s bus
        res = summarise(r, fw, err, on_clock, clean_rms.get(bitrate, clean_rms.get(1e6)))
        if name.startswith("clean"):
            clean_rms[bitrate] = res["rms_position_error_m"]
            res["rms_penalty_vs_clean"] = 1.0
            res["trace"] = "-"
        if start_s is not None and fault_t is not None:
            res["detection_latency_ticks"] = int(round((fault_t - start_s) / period))
        res["wall_s"] = time.perf_counter() - t0
        results[name] = res
        print(f"{name:58s} faults={res['faults']} misses={res['plant_misses']} "
              f"rms={res['rms_position_error_m'] * 1e3:.3f} mm "
              f"detection={res.get('detection_latency_ticks')} trace: {res['trace']}", flush=True)
    out = {"scenario": sc.name, "stale_ticks": args.stale_ticks,
           "measurable_rms_change": MEASURABLE, "cases": results,
           "no_trace": [n for n, r in results.items() if r["trace"] == "none"],
           "supervision": supervision_cases(art)}
    if not args.skip_delays:
        dsc = runner.load_scenario(args.delay_scenario)
        delays = {}
        for mode in ("fuzzy", "classical"):
            for bus_name, bitrate in (("no bus timing", None), ("1 Mbit/s", 1e6)):
                base = None
                for d in DELAYS_MS:
                    t0 = time.perf_counter()
                    items = {"delay_ms": d} if d != "0" else {}
                    # delay 0 on the plant's clock too: the same loop as the delayed runs
                    r, fw, err, _, on_clock = run_case(dsc, art, items, args.stale_ticks,
                                                       mode=mode, bitrate=bitrate or 0)
                    if not on_clock:
                        r, fw, err, _, on_clock = _clocked_clean(dsc, art, args.stale_ticks, mode)
                    res = summarise(r, fw, err, on_clock, base)
                    if base is None:
                        base = res["rms_position_error_m"]
                        res["rms_penalty_vs_clean"] = 1.0
                    res["wall_s"] = time.perf_counter() - t0
                    key = f"{mode}, {bus_name}, delay {d} ms"
                    delays[key] = res
                    if d == "0":
                        res["trace"] = "-"
                    print(f"{key:40s} misses={res['plant_misses']} trips={res['watchdog_trips']} "
                          f"rms={res['rms_position_error_m'] * 1e3:.3f} mm "
                          f"penalty={res['rms_penalty_vs_clean']} faults={res['faults']} "
                          f"trace: {res['trace']}", flush=True)
        out["delays"] = {"scenario": dsc.name, "ticks": dsc.n_ticks, "runs": delays}
        out["no_trace"] += [k for k, r in delays.items()
                            if r["trace"] == "none" and not k.endswith("delay 0 ms")]
    Path(args.output).parent.mkdir(parents=True, exist_ok=True)
    Path(args.output).write_text(json.dumps(out, indent=2) + "\n")
    return 0


def _clocked_clean(sc, art, stale_ticks, mode):
    """Delay 0 without bus timing: the plant on its own clock with instant delivery."""
    cfg = dataclasses.replace(runner.firmware_config(sc, mode, "realtime"), stale_ticks=stale_ticks)
    fw = Firmware(None, cfg, artifact=art)
    r = clocked.clocked_run(sc, fw, mode, bitrate=None)
    r.run()
    ref = Reference(sc.segments, sc.reference_origin())
    err = np.array([np.hypot(ref.at(p.t).x - p.x, ref.at(p.t).y - p.y) for p in r.plant_rows])
    return r, fw, err, None, True


if __name__ == "__main__":
    raise SystemExit(main())
