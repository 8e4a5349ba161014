"""What each CAN sandbox backend costs on this machine, and the firmware in real time.

For every backend that boots here (a fresh probe each):
  - boot_s: the probe boot (vcan up, `true`, status back);
  - bench/hil_rate.py inside one boot of it: the raw two-process vcan round trips/s and
    the lockstep `hil run` ticks/s in that same boot (the target is a ratio >= 0.70);
  - with --demo (default), the wall time of `make demo`'s comparison with that backend
    (`hil compare --sandbox --backend NAME` on scenarios/paper_mixed.toml).
Beside them, the first real-time figure of the firmware: a 1 kHz `hil run --clock
realtime` over python-can udp_multicast on the host (the nodes at native speed in separate
processes, in a private network namespace): deadline misses and round-trip percentiles.

Writes bench/results/sandbox.json.
    .venv/bin/python bench/sandbox.py [--no-demo] [--backends uml,qemu-tcg]
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from hil.sandbox import DEFAULT_CHANNELS, backends, choose, netns  # noqa: E402

PY = sys.executable


def _hil(*args) -> list[str]:
    return [PY, "-m", "hil", *args]


def bench_backend(name: str, table: str, scenario: str, demo: bool, demo_scenario: str) -> dict:
    b = backends.make(name)
    v = choose.probe(b, DEFAULT_CHANNELS)
    res = {"works": v.ok, "why": v.why, "boot_s": v.boot_s}
    if not v.ok:
        return res
    with tempfile.TemporaryDirectory(dir=ROOT / "build") as tmp:
        out = Path(tmp) / "hil.json"
        t0 = time.monotonic()
        r = subprocess.run(_hil("sandbox", "--backend", name, "--", PY, "bench/hil_rate.py",
                                "--scenario", scenario, "--table", table, "-o", str(out)),
                           cwd=ROOT, capture_output=True, text=True)
        res["hil_rate_wall_s"] = time.monotonic() - t0
        if r.returncode != 0 or not out.exists():
            res["hil_rate_error"] = (r.stderr.strip().splitlines() or [f"exit {r.returncode}"])[-1]
        else:
            h = json.loads(out.read_text())
            res["vcan_round_trips_per_s"] = h["raw_round_trip"]["rate_per_s"]
            res["vcan_round_trip_p50_us"] = h["raw_round_trip"]["latency_us"]["p50"]
            res["lockstep_ticks_per_s"] = h["lockstep"]["ticks_per_s"]
            res["lockstep_over_raw"] = h.get("ratio")
            res["hil_rate"] = h
        if demo:
            t0 = time.monotonic()
            r = subprocess.run(_hil("compare", "--sandbox", "--backend", name, "--scenario",
                                    demo_scenario, "--table", table, "--no-progress",
                                    "--out", str(Path(tmp) / "demo")),
                               cwd=ROOT, capture_output=True, text=True)
            res["demo_wall_s"] = time.monotonic() - t0
            res["demo_exit"] = r.returncode
    return res


def realtime_udp(table: str, scenario: str) -> dict:
    ok, why = netns.usable()
    if not ok:
        return {"works": False, "why": why}
    with tempfile.TemporaryDirectory(dir=ROOT / "build") as tmp:
        r = subprocess.run(netns.argv(_hil("run", "--scenario", scenario, "--clock", "realtime",
                                           "--interface", netns.INTERFACE, "--channel",
                                           netns.GROUP, "--table", table, "--no-progress",
                                           "--out", tmp)),
                           cwd=ROOT, capture_output=True, text=True)
        if r.returncode != 0:
            return {"works": False, "why": (r.stderr.strip().splitlines() or ["?"])[-1]}
        m = json.loads((Path(tmp) / "metrics.json").read_text())
    t = m["timing"]
    return {"works": True, "scenario": scenario, "plant_ticks": m["plant_ticks"],
            "firmware_ticks": m["firmware_ticks"], "deadline_misses": t["deadline_misses"],
            "miss_fraction": t["deadline_misses"] / m["plant_ticks"],
            "latency_p50_s": t.get("latency_p50_s"), "latency_p99_s": t.get("latency_p99_s"),
            "firmware_faults_seen": m.get("firmware_faults_seen")}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--backends", default=",".join(backends.ALL))
    p.add_argument("--table", default="build/paper.flut")
    p.add_argument("--scenario", default="scenarios/short_smoke.toml",
                   help="scenario of the lockstep rate and the real-time run")
    p.add_argument("--demo-scenario", default="scenarios/paper_mixed.toml")
    p.add_argument("--no-demo", action="store_true", help="skip the demo wall time per backend")
    p.add_argument("-o", "--output", default=str(ROOT / "bench" / "results" / "sandbox.json"))
    args = p.parse_args(argv)
    (ROOT / "build").mkdir(exist_ok=True)
    if not (ROOT / args.table).exists():
        subprocess.run([PY, "-m", "lut_gen", "build", "specs/paper_fis.toml", "-o", args.table],
                       cwd=ROOT, check=True)
    res = {"machine": backends.machine_key(), "cpus": os.cpu_count(),
           "python": platform.python_version(),
           "when": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
           "backends": {}}
    for name in [n for n in args.backends.split(",") if n]:
        print(f"bench/sandbox: {name}", file=sys.stderr, flush=True)
        res["backends"][name] = bench_backend(name, args.table, args.scenario, not args.no_demo,
                                              args.demo_scenario)
    print("bench/sandbox: realtime over udp_multicast", file=sys.stderr, flush=True)
    res["realtime_udp_multicast_host"] = realtime_udp(args.table, args.scenario)
    Path(args.output).write_text(json.dumps(res, indent=2) + "\n")
    print(json.dumps(res, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
