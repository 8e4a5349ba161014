"""firmware_c against firmware_py, and on the MCUs it is meant for -> bench/results/firmware_c.json.

1. firmware_py runs scenarios/paper_mixed.toml (30 s, 1 kHz) fuzzy and classical in the
   in-process lockstep loop; every call into it (frame or timer, with its time) and every
   frame it answered is recorded (hil/studies/pil.py).
2. Host: the same calls into the C node built for the host (firmware_c/port/host/replay.c,
   gcc -O2) and into a fresh firmware_py, each call timed, in one run: the tick's median and
   p99 for both and their ratio. The C node's answers must equal firmware_py's.
3. Per core (Cortex-M4: QEMU mps2-an386; Cortex-M0+: its build on QEMU microbit, an nRF51
   Cortex-M0, the same ARMv6-M instructions): flash and RAM (arm-none-eabi-size; RAM of the
   firmware without the PIL program's I/O buffers), the worst stack of each entry point
   (gcc's call graph with -fstack-usage) and the deepest stack the run used (a painted
   stack), and the executed instructions of every control tick (the tickcount plugin:
   exact), median and max, fuzzy (rules-kind table) and classical. The PIL answers must
   equal firmware_py's; a run that differs is reported and the bench exits 1.
4. --realtime: the 1 kHz real-time run (`hil run --clock realtime`) with fw-node-c and
   with fw-node, one after the other on the host over python-can's udp_multicast in a
   private network namespace: the plant's deadline misses for each, the load beside them.
5. --fuzz N: hil.studies.fuzz's N frames into firmware_py and the C core side by side (fuzz_twins):
   the differences in answers, counters and fault codes (none expected).

6. The fixed build of each core (cortexm.mk FIXED=1, cores.*.fixed): the recording's
   config, the parsed table and its calibration compiled in; flash, RAM, stack and the PIL
   run of each mode, as above.

Targets (the project's, not tests): M4 fuzzy tick <= 5,000 instructions median, <= 8,000 max;
M0+ <= 20,000 max; flash <= 24 KiB with the rules table, RAM <= 2 KiB, stack <= 1 KiB; host C
tick <= 1/20 of firmware_py's.

    .venv/bin/python bench/firmware_c.py [--scenario S] [--duration-s T] [--realtime] [--fuzz N]
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from firmware_c import cross  # noqa: E402
from hil.studies import pil  # noqa: E402

TARGETS = {"m4_fuzzy_median_insns": 5000, "m4_fuzzy_max_insns": 8000,
           "m0plus_fuzzy_max_insns": 20000, "flash_bytes": 24 * 1024, "ram_bytes": 2048,
           "stack_bytes": 1024, "host_ratio_c_over_py": 1 / 20}
MODES = ("fuzzy", "classical")


def _us(ns_values) -> dict:
    st = pil.stats(ns_values)
    return {"n": st["n"], "median_us": round(st["median"] / 1000, 3),
            "p99_us": round(st["p99"] / 1000, 3), "max_us": round(st["max"] / 1000, 3)}


def py_tick_ns(rec) -> list[int]:
    """The recorded calls into a fresh firmware_py, the ticks' times in ns."""
    from firmware_py.controller import Firmware
    from firmware_py.lut import load_artifact
    fw = Firmware(None, rec.config, artifact=load_artifact(TABLE.read_bytes()))
    clock = time.perf_counter_ns
    out = []
    for kind, now_us, arb_id, data in rec.inputs:
        if kind == pil.KIND_FRAME:
            t0 = clock()
            fw.on_frame(arb_id, data, now_us)
            t1 = clock()
            if fw.trace_row() is not None:
                out.append(t1 - t0)
        else:
            fw.on_timer(now_us)
    return out


def host(recs) -> dict:
    res = {}
    for mode, rec in recs.items():
        c = pil.replay_host(rec, TABLE)
        bad = pil.mismatches(rec, c)
        c_ns = c.tick_insns()                  # ns on the host
        py_ns = py_tick_ns(rec)
        cs, ps = _us(c_ns), _us(py_ns)
        res[mode] = {"c": cs, "firmware_py": ps,
                     "ratio_median_c_over_py": round(cs["median_us"] / ps["median_us"], 4),
                     "answers_identical": not bad, "first_mismatches": bad}
    return res


def core_figures(core: str, recs) -> dict:
    b = cross.build(core, TABLE)
    fig = cross.figures(b)
    fast = cross.figures(cross.build(core, TABLE, opt="-O2"))
    small = cross.figures(cross.build(core, TABLE, opt="-Os"))
    out = {"machine": pil.MACHINES[core],
           "opt": "mixed: the tick's files (cortexm.mk HOT) -O2, the rest -Os",
           "flash_bytes": fig["flash_bytes"], "flash_by_part": fig["flash_by_part"],
           "flash_bytes_O2": fast["flash_bytes"], "flash_by_part_O2": fast["flash_by_part"],
           "flash_bytes_Os": small["flash_bytes"], "flash_by_part_Os": small["flash_by_part"],
           "ram_bytes": fig["ram_bytes"] - fig["pil_buffers_bytes"],
           "ram_bytes_with_pil_buffers": fig["ram_bytes"],
           "fw_node_t_bytes": fig.get("fw_node_t_bytes"),
           "stack_worst_bytes_static": fig["stack_worst_bytes"],
           "stack_by_entry": {k: {"bytes": v["bytes"], "path": v["path"],
                                  "callees_without_frame_size": v["no_frame_size"]}
                              for k, v in fig["stack"].items()},
           "forbidden_symbols": fig["forbidden_symbols"], "modes": {}}
    for mode, rec in recs.items():
        t = time.monotonic()
        r = pil.run(rec, core, b.elf, profile=(mode == "fuzzy"))
        bad = pil.mismatches(rec, r)
        st = pil.stats(r.tick_insns())
        timer = [n for (k, *_), n in zip(rec.inputs, r.insns) if k == pil.KIND_TIMER]
        m = {"ticks": st["n"], "insns_per_tick_median": st["median"],
             "insns_per_tick_p99": st["p99"], "insns_per_tick_max": st["max"],
             "insns_per_tick_min": st["min"],
             "insns_per_timer_call_max": max(timer) if timer else None,
             "stack_used_bytes_measured": r.stack_bytes,
             "answers_identical": not bad, "first_mismatches": bad,
             "torque_frames": len(rec.torque_frames()), "qemu_wall_s": round(time.monotonic() - t, 1)}
        if r.profile:
            total = sum(r.profile.values())
            m["profile_top"] = {k: {"insns_per_tick": round(v / max(st["n"], 1)),
                                    "share": round(v / total, 4)}
                                for k, v in list(r.profile.items())[:12]}
        out["modes"][mode] = m
        print(f"  {core} {mode}: median {st['median']} max {st['max']} instructions per tick, "
              f"identical={not bad}", file=sys.stderr, flush=True)
    out["fixed"] = fixed_figures(core, recs)
    return out


def fixed_figures(core: str, recs) -> dict:
    """The fixed build (cortexm.mk FIXED=1): the recording's config, the parsed table and
    its calibration compiled in; one image per mode, since the mode is part of the config
    (its initial mode). Flash, RAM and stack of the fuzzy one, PIL of each."""
    out = {"what": "cortexm.mk FIXED=1: config, parsed table, calibration and supervision "
                   "computed at build time and compiled in; LTO; files at -O2: "
                   + (" ".join(f"{h}" for h in cross.hot_fixed(core)) or "none (all -Os)"),
           "modes": {}}
    for mode, rec in recs.items():
        b = cross.build(core, TABLE, fixed=rec.config)
        if mode == "fuzzy":
            fig = cross.figures(b)
            out.update({"fixed_config": cross.fixed_args(rec.config),
                        "flash_bytes": fig["flash_bytes"], "flash_by_part": fig["flash_by_part"],
                        "ram_bytes": fig["ram_bytes"] - fig["pil_buffers_bytes"],
                        "fw_node_t_bytes": fig.get("fw_node_t_bytes"),
                        "stack_worst_bytes_static": fig["stack_worst_bytes"],
                        "forbidden_symbols": fig["forbidden_symbols"]})
        r = pil.run(rec, core, b.elf)
        bad = pil.mismatches(rec, r)
        st = pil.stats(r.tick_insns())
        out["modes"][mode] = {"ticks": st["n"], "insns_per_tick_median": st["median"],
                              "insns_per_tick_p99": st["p99"], "insns_per_tick_max": st["max"],
                              "stack_used_bytes_measured": r.stack_bytes,
                              "answers_identical": not bad, "first_mismatches": bad}
        print(f"  {core} fixed {mode}: flash {out['flash_bytes']} B, median {st['median']} "
              f"max {st['max']} instructions per tick, identical={not bad}", file=sys.stderr,
              flush=True)
    return out


def realtime(scenario: str) -> dict:
    """hil run --clock realtime with each firmware, one after the other, on the host over
    python-can's udp_multicast, each run in a private network namespace of its own
    (hil/sandbox/netns.py): native speed and the host's timers, where User-Mode Linux's
    faulted every run. The 1-minute load average before and after each run beside it."""
    from hil.sandbox import netns
    ok, why = netns.usable()
    if not ok:
        return {"scenario": scenario, "error": f"no network namespace here: {why}"}
    out = ROOT / "out" / "bench_firmware_c_rt"
    shutil.rmtree(out, ignore_errors=True)      # no metrics of an earlier run pass for these
    res = {"scenario": scenario, "clock": "realtime", "mode": "fuzzy",
           "where": "host, python-can udp_multicast in a private network namespace per run "
                    "(loopback only)", "cpus": os.cpu_count(), "niceness": os.nice(0)}
    for fw in ("c", "py"):
        argv = [sys.executable, "-m", "hil", "run", "--scenario", scenario, "--mode", "fuzzy",
                "--clock", "realtime", "--firmware", fw, "--interface", netns.INTERFACE,
                "--channel", netns.GROUP, "--table", str(TABLE), "--no-progress",
                "--out", str(out / fw)]
        load0, t0 = os.getloadavg()[0], time.monotonic()
        p = subprocess.run(netns.argv(argv), cwd=ROOT, capture_output=True, text=True,
                           check=False)
        wall, load1 = time.monotonic() - t0, os.getloadavg()[0]
        f = out / fw / "metrics.json"
        row = {"load_average_1min_before": round(load0, 2),
               "load_average_1min_after": round(load1, 2), "wall_s": round(wall, 1),
               "exit": p.returncode}
        if f.exists():
            m = json.loads(f.read_text())
            row.update({"deadline_misses": m["timing"]["deadline_misses"],
                        "plant_ticks": m["plant_ticks"], "firmware_ticks": m["firmware_ticks"],
                        "deadline_miss_fraction": round(m["timing"]["deadline_misses"]
                                                        / max(1, m["plant_ticks"]), 5),
                        "latency_p50_s": m["timing"].get("latency_p50_s"),
                        "latency_p99_s": m["timing"].get("latency_p99_s"),
                        "faults_seen": m.get("firmware_faults_seen"),
                        "end": m.get("end")})
        else:
            row["error"] = f"no metrics: {(p.stderr.strip().splitlines() or [''])[-1]}"
        node = out / fw / "fw-node.out"
        if node.exists():
            row["firmware_said"] = node.read_text().strip().splitlines()[-1:]
        res[fw] = row
    return res


def main() -> int:
    global TABLE
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="scenarios/paper_mixed.toml")
    ap.add_argument("--table", default="build/paper.flut")
    ap.add_argument("--duration-s", type=float, default=None,
                    help="only the scenario's first seconds (default: the whole run)")
    ap.add_argument("--realtime", action="store_true",
                    help="also the 1 kHz real-time runs of the scenario, fuzzy, with each "
                         "firmware on the host over udp_multicast in a network namespace")
    ap.add_argument("--fuzz", type=int, default=0, metavar="N",
                    help="also the frame fuzzer's N frames (hil.studies.fuzz, faults included) into "
                         "firmware_py and the C core side by side: every answer, counter "
                         "and fault code compared (200000 for the project's figure)")
    ap.add_argument("--out", default=str(ROOT / "bench" / "results" / "firmware_c.json"))
    a = ap.parse_args()
    TABLE = Path(a.table).resolve()
    if not TABLE.exists():
        subprocess.run([str(Path(sys.executable).parent / "lut-gen"), "build",
                        str(ROOT / "specs" / "paper_fis.toml"), "-o", str(TABLE)], check=True,
                       capture_output=True)
    missing = cross.toolchain() or (None if pil.qemu() else "qemu-system-arm is not installed")
    if missing:
        print(f"bench/firmware_c.py: {missing}", file=sys.stderr)
        return 2
    load = os.getloadavg()[0]
    recs = {}
    for mode in MODES:
        print(f"recording firmware_py, {mode} ...", file=sys.stderr, flush=True)
        recs[mode] = pil.record(a.scenario, mode, TABLE, a.duration_s)
    res = {"python": platform.python_version(), "machine": platform.machine(),
           "cpus": os.cpu_count(), "load_average_1min_before": round(load, 2),
           "command": "python bench/firmware_c.py" + (" --realtime" if a.realtime else "")
                      + (f" --fuzz {a.fuzz}" if a.fuzz else ""),
           "scenario": a.scenario, "table_kind": "rules", "table_bytes": TABLE.stat().st_size,
           "inputs": {m: len(r.inputs) for m, r in recs.items()},
           "instruction_counting": "exact: a QEMU TCG plugin (firmware_c/port/qemu_plugin/"
                                   "tickcount.c) adds one per executed guest instruction and "
                                   "reads the sum at two markers around each call; the "
                                   "markers' own cost (an empty pair) is subtracted. "
                                   "Instructions, not cycles: TCG has no timing model.",
           "targets": TARGETS}
    print("host ...", file=sys.stderr, flush=True)
    res["host"] = host(recs)
    res["cores"] = {}
    for core in cross.CORES:
        print(f"{core} on QEMU {pil.MACHINES[core]} ...", file=sys.stderr, flush=True)
        res["cores"][core] = core_figures(core, recs)
    if a.realtime:
        print("realtime runs over udp_multicast ...", file=sys.stderr, flush=True)
        res["realtime_1khz"] = realtime(a.scenario)
    if a.fuzz:
        from hil.studies.fuzz import fuzz_twins
        print(f"fuzzing both twins, {a.fuzz} frames ...", file=sys.stderr, flush=True)
        t = time.monotonic()
        f = fuzz_twins(1, a.fuzz, TABLE.read_bytes())
        f["identical"] = not f["differences"]
        f["wall_s"] = round(time.monotonic() - t, 1)
        res["fuzz_twins"] = f
    # what this run did not measure is kept from the results file, marked as such (the
    # real-time run needs a quiet machine; the fuzzer takes minutes)
    old = json.loads(Path(a.out).read_text()) if Path(a.out).exists() else {}
    for key in ("realtime_1khz", "fuzz_twins"):
        if key not in res and key in old:
            res[key] = {**old[key], "kept_from_an_earlier_run": True}
    Path(a.out).write_text(json.dumps(res, indent=2) + "\n")
    ok = res.get("fuzz_twins", {}).get("identical", True) and all(
        h["answers_identical"] for h in res["host"].values()) and all(
        m["answers_identical"] for c in res["cores"].values()
        for m in list(c["modes"].values()) + list(c["fixed"]["modes"].values()))
    m4, m0 = res["cores"]["m4"], res["cores"]["m0plus"]
    print(f"host tick median: C {res['host']['fuzzy']['c']['median_us']} us, firmware_py "
          f"{res['host']['fuzzy']['firmware_py']['median_us']} us (fuzzy); M4 fuzzy "
          f"{m4['modes']['fuzzy']['insns_per_tick_median']}/{m4['modes']['fuzzy']['insns_per_tick_max']} "
          f"instructions (median/max), M0+ max {m0['modes']['fuzzy']['insns_per_tick_max']}; "
          f"flash {m4['flash_bytes']} B, RAM {m4['ram_bytes']} B, stack "
          f"{m4['stack_worst_bytes_static']} B (M4); fixed build: flash M4 "
          f"{m4['fixed']['flash_bytes']} B, M0+ {m0['fixed']['flash_bytes']} B, M4 fuzzy "
          f"{m4['fixed']['modes']['fuzzy']['insns_per_tick_median']}/"
          f"{m4['fixed']['modes']['fuzzy']['insns_per_tick_max']}, M0+ max "
          f"{m0['fixed']['modes']['fuzzy']['insns_per_tick_max']}; identical answers: {ok} "
          f"-> {a.out}")
    return 0 if ok else 1


TABLE = ROOT / "build" / "paper.flut"

if __name__ == "__main__":
    sys.exit(main())
