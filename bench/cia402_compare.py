"""The CiA 402 profiles against the native one on a scenario (default paper_mixed), in
process on the in-order bus of tests/test_cia402_support.py, with the real gain table:
native; cia402 with one single-axis drive per wheel; cia402 with one dual-axis drive
(--axes-per-node 2). Each run's bus is recorded as a candump log (--logs), and the bus load
at the control rate is read back from that log by hil's own code (hil.report.buslog, as `hil run`
reports it): worst-case bit stuffing, and the exact stuffing of each frame's own bits
(hil.bus.timing, what can-utils' `canbusload -e` counts). Also per profile: the tracking
(the true RMS position error against the reference, and the firmware's e_x/e_y) and the
pose deviation from the native run. Written to bench/results/cia402.json.

With --over-vcan, also each profile as `hil run` (fuzzy, lockstep) with fw-node and
plant-sim as processes on vcan0, the three in one `hil sandbox` boot (a guest where the
host has no CAN: minutes per run in User-Mode Linux, far longer under QEMU/TCG), and the
bus load `hil run` reads from its recorded bus.log, under "over_vcan".

    .venv/bin/python bench/cia402_compare.py [--scenario S] [--table build/paper.flut] [--over-vcan]
"""
from __future__ import annotations

import argparse
import json
import math
import shlex
import subprocess
import sys
import time
from pathlib import Path

import can
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))

from firmware_py import controller as ctl          # noqa: E402
from firmware_py.lut import load_artifact          # noqa: E402
from hil.report import buslog  # noqa: E402
from test_cia402_support import Pump               # noqa: E402

# name -> (Pump profile, Cia402Config overrides), and the same as `hil run` flags
PROFILES = {"native": ("native", {}), "cia402": ("cia402", {}),
            "cia402_dual_axis": ("cia402", {"axes_per_node": 2})}
HIL_FLAGS = {"native": [], "cia402": ["--profile", "cia402"],
             "cia402_dual_axis": ["--profile", "cia402", "--axes-per-node", "2"]}
BUDGET = 0.35             # of 1 Mbit/s at the control rate, every drive profile


def _shown(path: Path) -> str:
    path = path.resolve()
    return str(path.relative_to(ROOT) if path.is_relative_to(ROOT) else path)


def record(run, path: Path) -> list[can.Message]:
    """The run's bus as a candump log (timestamps: the simulated clock), read back."""
    with can.Logger(str(path)) as w:
        for _, cid, data, t_us in run.bus:
            w.on_message_received(can.Message(timestamp=t_us / 1e6, arbitration_id=cid,
                                              data=data, is_extended_id=False))
    return buslog.read_log(path)


def bus_load(messages, ticks: int, dt: float, log: Path) -> dict:
    load = buslog.bus_load_per_tick(messages, ticks, dt)
    counts = {}
    for m in messages:
        counts.setdefault(f"0x{m.arbitration_id:03X}", [0, m.dlc])[0] += 1
    return {"log": _shown(log),
            "bus_load_worst_case": round(load["bus_load"], 4),
            "bus_load_exact": round(load["bus_load_exact"], 4),
            "bits_per_tick_worst_case": round(load["bits_per_tick"], 1),
            "frames_per_tick": round(load["frames_per_tick"], 3),
            "within_budget": load["bus_load"] <= BUDGET,
            "frames_by_id": {k: {"count": n, "dlc": dlc} for k, (n, dlc) in sorted(counts.items())}}


def tracking(run) -> dict:
    ref = run.sc.reference()
    err = np.array([math.hypot(ref.at(r.t).x - r.x, ref.at(r.t).y - r.y) for r in run.rows])
    rows = [r for r in run.fw_rows if r[1] == ctl.STATE_ARMED]
    ex = np.array([r[10] / 65536 for r in rows])
    ey = np.array([r[11] / 65536 for r in rows])
    return {"plant_ticks": len(run.rows), "rms_position_error_m": float(np.sqrt(np.mean(err ** 2))),
            "max_position_error_m": float(err.max()),
            "peak_ex_m": float(abs(ex).max()), "peak_ey_m": float(abs(ey).max()),
            "rms_ex_m": float(np.sqrt(np.mean(ex ** 2))), "rms_ey_m": float(np.sqrt(np.mean(ey ** 2))),
            "faults": run.core.fault_history}


def deviation(a, b) -> dict:
    n = min(len(a.rows), len(b.rows))
    pairs = list(zip(a.rows[:n], b.rows[:n]))
    return {"max_pose_deviation_m": max(math.hypot(x.x - y.x, x.y - y.y) for x, y in pairs),
            "max_heading_deviation_rad": max(abs(math.remainder(x.theta - y.theta, 2 * math.pi))
                                             for x, y in pairs),
            "same_torques": all((x.tau_r, x.tau_l) == (y.tau_r, y.tau_l) for x, y in pairs)}


def over_vcan(scenario: str, table: str, out: Path) -> dict:
    """The three profiles as `hil run` in one sandbox boot; their bus figures and tracking."""
    hil = [sys.executable, "-m", "hil"]
    runs = [shlex.join([*hil, "run", "--scenario", scenario, "--table", table, "--mode", "fuzzy",
                        "--no-progress", *HIL_FLAGS[k], "--out", str(out / k)]) for k in PROFILES]
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    r = subprocess.run([*hil, "sandbox", "--rwdir", str(out), "--", "sh", "-c", " && ".join(runs)],
                       cwd=ROOT, stdout=sys.stderr, check=False)
    if r.returncode != 0:
        sys.exit(f"cia402_compare: the runs over vcan failed (exit {r.returncode}); see above")
    res = {"wall_s": round(time.monotonic() - t0, 1)}
    for k in PROFILES:
        m = json.loads((out / k / "metrics.json").read_text())
        b = m["bus"]
        res[k] = {"bus_load_worst_case": round(b["bus_load"], 4),
                  "bus_load_exact": round(b["bus_load_exact"], 4),
                  "bits_per_tick_worst_case": round(b["bits_per_tick"], 1),
                  "log_complete": m["bus_log"]["complete"], "ticks": m["ticks"],
                  "deadline_misses": m["timing"]["deadline_misses"],
                  "can_bus": m["can_bus"], "log": _shown(out / k / "bus.log")}
    return res


def main():
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", default=str(ROOT / "scenarios" / "paper_mixed.toml"))
    ap.add_argument("--table", default=str(ROOT / "build" / "paper.flut"))
    ap.add_argument("--out", default=str(ROOT / "bench" / "results" / "cia402.json"))
    ap.add_argument("--logs", default=str(ROOT / "out" / "bench" / "cia402"),
                    help="folder for the recorded bus logs (candump .log; default: %(default)s)")
    ap.add_argument("--over-vcan", action="store_true",
                    help="also run each profile as `hil run` over vcan0 in `hil sandbox`")
    args = ap.parse_args()
    try:
        art = load_artifact(Path(args.table).read_bytes())
    except (OSError, ValueError) as exc:
        sys.exit(f"cia402_compare: cannot use the table {args.table}: {exc} (build it with "
                 "`lut-gen build specs/paper_fis.toml -o build/paper.flut`)")
    logs = Path(args.logs)
    logs.mkdir(parents=True, exist_ok=True)
    result = {"scenario": Path(args.scenario).name, "table": _shown(Path(args.table)),
              "bitrate": 1_000_000, "budget": BUDGET, "modes": {}}
    for mode in (ctl.MODE_FUZZY, ctl.MODE_CLASSICAL):
        name = ctl.MODE_NAMES[mode]
        runs, res = {}, {"tracking": {}, "bus": {}, "wall_s": {}}
        for key, (profile, cfg) in PROFILES.items():
            t0 = time.perf_counter()
            r = Pump(profile, args.scenario, mode=mode, artifact=art, **cfg)
            r.start()
            r.run(200_000_000)
            res["wall_s"][key] = round(time.perf_counter() - t0, 2)
            runs[key] = r
            log = logs / f"{name}_{key}.log"
            res["bus"][key] = bus_load(record(r, log), len(r.rows), r.sc.control_period_s, log)
            res["tracking"][key] = tracking(r)
            print(f"{name} {key}: bus load {res['bus'][key]['bus_load_worst_case']:.1%} worst "
                  f"case, {res['bus'][key]['bus_load_exact']:.1%} exact; rms position error "
                  f"{res['tracking'][key]['rms_position_error_m'] * 1e3:.3f} mm",
                  file=sys.stderr, flush=True)
        native = res["tracking"]["native"]["rms_position_error_m"]
        res["rms_position_error_vs_native"] = {
            k: res["tracking"][k]["rms_position_error_m"] / native - 1 for k in PROFILES}
        res["deviation_from_native"] = {k: deviation(runs["native"], runs[k])
                                        for k in PROFILES if k != "native"}
        res["dual_axis_vs_one_axis"] = deviation(runs["cia402"], runs["cia402_dual_axis"])
        result["modes"][name] = res
        print(f"{name}: rms position error vs native "
              + ", ".join(f"{k} {v:+.4%}" for k, v in res["rms_position_error_vs_native"].items()
                          if k != "native"), file=sys.stderr)
    if args.over_vcan:
        result["over_vcan"] = over_vcan(args.scenario, args.table, logs / "vcan")
    Path(args.out).write_text(json.dumps(result, indent=1) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
