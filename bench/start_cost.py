"""What a process of the vcan suite costs before its first frame: the CPU seconds of a fresh
Python process that imports and sets up what each kind imports and sets up at start (the
harness's `hil run`, fw-node, plant-sim, `hil gateway`, `hil --help`), on the host and in a
guest (where only QEMU/TCG boots, guest code runs ~40x slower and start-up is most of a
short test). Each kind runs --repeat times, alternating between the checkouts given, and
the least CPU counts (CPU, not wall: less dependent on the machine's load, which is beside
each row; a starved TCG guest still counts stolen time as its processes').

    .venv/bin/python bench/start_cost.py [--trees NAME=DIR,...] [--backend host|qemu-tcg|uml]
                                         [--repeat N] [--out bench/results/start_cost.json]

--trees compares checkouts (e.g. main=/tmp/main-checkout,branch=.): each runs with this
venv's packages and its own sources (this venv's editable-install finder set aside). Every
tree's modules are compiled first, as `make test-vcan` does before a boot."""
from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("specfmt", "lut_gen", "firmware_py", "plant_sim", "hil")

# the tree's own sources first, this venv's editable finder (which maps the packages to
# this checkout) set aside
PRELUDE = """import sys
sys.meta_path[:] = [f for f in sys.meta_path
                    if not (getattr(f, '__module__', '') or '').startswith('__editable__')]
sys.path.insert(0, {tree!r})
"""

KINDS = {
    "python": "pass",
    "hil --help": ("import contextlib, io, runpy\nsys.argv = ['hil', '--help']\n"
                   "with contextlib.redirect_stdout(io.StringIO()), "
                   "contextlib.suppress(SystemExit):\n"
                   "    runpy.run_module('hil', run_name='__main__')"),
    "hil gateway": "from hil.cli import main\nimport hil.bus.gateway",
    "hil run (harness)": "from hil.cli import main\nimport hil.commands.run, hil.run.runner",
    "fw-node": ("from firmware_py import node\n"
                "args = node.build_parser().parse_args(['--channel', 'vcan0'])\n"
                "try:\n    node.open_bus(args).shutdown()\n"
                "except Exception:\n    pass          # no CAN here: opened as far as it goes"),
    "plant-sim": ("from plant_sim import cli, node, wire\n"
                  "from specfmt.scenario import load_scenario\n"
                  "node.PlantNode(load_scenario('scenarios/short_smoke.toml'))\n"
                  "wire.Transmitter(), wire.TorqueReceiver()\n"
                  "try:\n    cli.open_bus('socketcan', 'vcan0', [wire.TORQUE_CMD]).shutdown()\n"
                  "except Exception:\n    pass"),
}


def cpu_of(code: str, tree: Path) -> float:
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    subprocess.run([sys.executable, "-c", PRELUDE.format(tree=str(tree)) + code], cwd=tree,
                   check=True, stdout=subprocess.DEVNULL)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime)


def measure(trees: dict[str, Path], repeat: int) -> dict:
    best = {name: {k: float("inf") for k in KINDS} for name in trees}
    for _ in range(repeat):
        for kind, code in KINDS.items():
            for name, tree in trees.items():
                best[name][kind] = min(best[name][kind], cpu_of(code, tree))
    return {name: {k: round(v, 3) for k, v in kinds.items()} for name, kinds in best.items()}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--trees", default=f"this={ROOT}",
                   help="NAME=DIR,... checkouts to compare (default: this one)")
    p.add_argument("--backend", default="host",
                   help="host, or a `hil sandbox --backend` to measure in its guest")
    p.add_argument("--repeat", type=int, default=5, metavar="N")
    p.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "start_cost.json")
    p.add_argument("--inner", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args()
    trees = {}
    for item in args.trees.split(","):
        name, _, d = item.partition("=")
        trees[name] = Path(d or name).resolve()
    if args.inner:      # inside the guest: the figures on stdout
        print(json.dumps(measure(trees, args.repeat)))
        return 0
    for tree in trees.values():
        subprocess.run([sys.executable, "-m", "compileall", "-q",
                        *[str(tree / pkg) for pkg in PACKAGES]], check=True,
                       stdout=subprocess.DEVNULL)
    load0, t0 = os.getloadavg(), time.time()
    if args.backend == "host":
        cpu = measure(trees, args.repeat)
    else:
        argv = [str(Path(sys.executable).with_name("hil")), "sandbox", "--backend",
                args.backend, "--", sys.executable, str(Path(__file__).resolve()), "--inner",
                "--trees", args.trees, "--repeat", str(args.repeat)]
        done = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True, check=True)
        cpu = json.loads(done.stdout.strip().splitlines()[-1])
    row = {"backend": args.backend, "repeat": args.repeat, "cpu_s": cpu,
           "load_before": [round(x, 2) for x in load0],
           "load_after": [round(x, 2) for x in os.getloadavg()],
           "wall_s": round(time.time() - t0, 1), "trees": {n: str(t) for n, t in trees.items()},
           "measured": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
           "machine": f"{platform.machine()}, {os.cpu_count()} cores"}
    results = json.loads(args.out.read_text()) if args.out.is_file() else {}
    results[args.backend] = row
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=1) + "\n")
    for name in trees:
        print(name, json.dumps(cpu[name]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
