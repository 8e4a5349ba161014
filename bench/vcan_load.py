"""The vcan suite (or any command) in the sandbox while the host is loaded 2x: twice as many
busy processes as the host has cores, started before and ended after the command. A busy
machine must slow the runs over the bus down, never cut them short (hil/run/stall.py).

Writes bench/results/vcan_load.json: the command's exit status and wall time, loaded and
(with --also-unloaded) not, and the load average beside each.
    .venv/bin/python bench/vcan_load.py [--factor 2] [--also-unloaded] [-- CMD...]
Default CMD: `hil sandbox -- python -m pytest -m vcan -q -n auto` (every vcan test).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PY = sys.executable
DEFAULT = [PY, "-m", "hil", "sandbox", "--channels", ",".join(f"vcan{i}" for i in range(8)),
           "--", PY, "-m", "pytest", "-m", "vcan", "-q", "-p", "no:cacheprovider",
           "--timeout=1200", "-n", "auto", "--dist", "loadscope"]
SPIN = "import time\nend = time.monotonic() + {s}\nwhile time.monotonic() < end: pass\n"


def run(cmd, hogs: int, limit_s: float) -> dict:
    spinners = [subprocess.Popen([PY, "-c", SPIN.format(s=limit_s)]) for _ in range(hogs)]
    try:
        time.sleep(1.0 if hogs else 0.0)
        before = [round(x, 2) for x in os.getloadavg()]
        t0 = time.monotonic()
        rc = subprocess.call(cmd, cwd=ROOT, env=dict(os.environ, CI="true"))
        wall = time.monotonic() - t0
        after = [round(x, 2) for x in os.getloadavg()]
    finally:
        for p in spinners:
            p.kill()
            p.wait()
    return {"busy_processes": hogs, "rc": rc, "wall_s": round(wall, 1), "load_before": before,
            "load_after": after}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--factor", type=float, default=2.0,
                   help="busy processes per host core (default 2)")
    p.add_argument("--also-unloaded", action="store_true", help="run the command unloaded too")
    p.add_argument("--limit-s", type=float, default=3600.0,
                   help="the busy processes end by themselves after this long (default 3600)")
    p.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "vcan_load.json")
    p.add_argument("cmd", nargs="*", help="command (after --; default: the vcan suite)")
    args = p.parse_args(argv)
    cmd = args.cmd or DEFAULT
    hogs = max(1, round(args.factor * (os.cpu_count() or 1)))
    rows = []
    if args.also_unloaded:
        rows.append(run(cmd, 0, args.limit_s))
    rows.append(run(cmd, hogs, args.limit_s))
    doc = {"cmd": cmd, "cpus": os.cpu_count(), "factor": args.factor, "runs": rows,
           "when": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
           "note": "load: 1, 5, 15 min averages; the machine may also carry other work"}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(doc, indent=1) + "\n")
    for r in rows:
        print(f"vcan_load: {r['busy_processes']} busy processes: exit {r['rc']}, "
              f"{r['wall_s']} s, load {r['load_before'][0]} -> {r['load_after'][0]}")
    return 0 if all(r["rc"] == 0 for r in rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
