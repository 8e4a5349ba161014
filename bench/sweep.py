"""Sweep throughput: closed-loop runs per second with 1 and 2 Dask worker processes, the
scaling efficiency, the serial in-process cost of one run, the estimated wall time of a
1,000-run sweep of a 20 s scenario on this machine, and (with --vcan, inside
`hil sandbox`) the cost of the same run as `hil run` over vcan0 with fw-node and plant-sim
as processes.

    .venv/bin/python bench/sweep.py                        # host part
    .venv/bin/hil sandbox -- .venv/bin/python bench/sweep.py --vcan   # adds the vcan part

Writes bench/results/sweep.json (the --vcan part is merged into an existing file). Timings
on a shared 2-core machine are noisy: each figure is the best of --repeat attempts."""
from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from hil.run import classical, runner  # noqa: E402
from hil.studies import sweep, sweep_cases  # noqa: E402

RESULT = ROOT / "bench" / "results" / "sweep.json"


def _settings(args):
    import functools
    return sweep.Settings(scenario_path=str((ROOT / args.scenario).resolve()),
                          simulate=functools.partial(sweep.simulate_inprocess,
                                                     table_path=str((ROOT / args.table).resolve())),
                          scales=(0.5, 2.0), duration_s=args.duration,
                          classical=classical.gains_of(runner.load_artifact(ROOT / args.table)))


def _jobs(n):
    """n runs, alternating fuzzy and classical at the paper's gains, distinct pose seeds."""
    return [(sweep_cases.Case(i, 1000 + i, ()), None if i % 2 == 0 else 1.0) for i in range(n)]


def cpu_run(st, case, scale) -> float:
    """One run; returns the CPU seconds it took in its process (less sensitive to other
    load on the machine than wall time)."""
    c0 = time.process_time()
    sweep.run_one(st, case, scale)
    return time.process_time() - c0


def serial_cost(args) -> dict:
    st = _settings(args)
    best = cpu_best = None
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        cpu = sum(cpu_run(st, case, scale) for case, scale in _jobs(2)) / 2
        dt = (time.perf_counter() - t0) / 2
        best = dt if best is None else min(best, dt)
        cpu_best = cpu if cpu_best is None else min(cpu_best, cpu)
    return {"per_run_s": best, "per_run_cpu_s": cpu_best}


def dask_rate(args, workers: int) -> dict:
    from distributed import Client, LocalCluster, wait
    st = _settings(args)
    t0 = time.perf_counter()
    with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                      dashboard_address=":0", silence_logs=40) as cluster, Client(cluster) as client:
        client.wait_for_workers(workers)
        # warm-up: imports and the table load on every worker, not timed
        warm = [client.submit(cpu_run, st, sweep_cases.Case(0, 1, ()), None, pure=False,
                              workers=[w]) for w in client.scheduler_info()["workers"]]
        wait(warm)
        startup = time.perf_counter() - t0
        best = None
        for _ in range(args.repeat):
            jobs = _jobs(args.runs)
            t1 = time.perf_counter()
            futs = [client.submit(cpu_run, st, c, s, pure=False) for c, s in jobs]
            res = client.gather(futs)
            wall = time.perf_counter() - t1
            assert len(res) == len(jobs)
            if best is None or wall < best:
                best, cpu = wall, sum(res)
    return {"workers": workers, "runs": args.runs, "wall_s": best, "runs_per_s": args.runs / best,
            "cpu_s_per_run": cpu / args.runs,
            # share of the workers' wall time spent computing: < 1 when the machine is busy
            "cpu_share_of_wall": cpu / (best * workers),
            "cluster_startup_s": startup}


def vcan_cost(args) -> dict:
    """`hil run` (fw-node and plant-sim as processes over vcan0, lockstep) against the same
    run in process, both timed here (inside the sandbox, where vcan0 exists)."""
    out = ROOT / "out" / "bench_sweep_vcan"
    scen = ROOT / args.scenario
    if args.duration is not None:
        # hil run has no --duration: write the shortened scenario next to the original so its
        # relative paths (vehicle file) still resolve
        text = scen.read_text()
        import re
        text, n = re.subn(r"(?m)^duration_s\s*=\s*[0-9.]+\s*$", f"duration_s = {args.duration}",
                          text, count=1)
        scen = scen.with_name(f".bench_{scen.stem}_{args.duration:g}s.toml")
        scen.write_text(text)
    try:
        best_vcan = None
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            subprocess.run([str(ROOT / ".venv" / "bin" / "hil"), "run", "--scenario", str(scen),
                            "--table", str(ROOT / args.table), "--out", str(out), "--no-progress"],
                           check=True, cwd=ROOT, stdout=subprocess.DEVNULL)
            dt = time.perf_counter() - t0
            best_vcan = dt if best_vcan is None else min(best_vcan, dt)
    finally:
        if args.duration is not None:
            scen.unlink(missing_ok=True)
    inproc = serial_cost(args)["per_run_s"]
    return {"hil_run_vcan_s": best_vcan, "inprocess_same_host_s": inproc,
            "vcan_over_inprocess": best_vcan / inproc}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", default="scenarios/paper_mixed.toml")
    ap.add_argument("--duration", type=float, default=20.0,
                    help="run length in s (default 20: a 20 s scenario)")
    ap.add_argument("--table", default="build/paper.flut")
    ap.add_argument("--runs", type=int, default=8, help="runs per Dask measurement (default 8)")
    ap.add_argument("--repeat", type=int, default=1, help="attempts per figure, best kept")
    ap.add_argument("--vcan", action="store_true",
                    help="measure `hil run` over vcan0 (run inside hil sandbox) and merge")
    args = ap.parse_args(argv)
    RESULT.parent.mkdir(parents=True, exist_ok=True)
    res = json.loads(RESULT.read_text()) if RESULT.exists() else {}
    load_before = os.getloadavg()
    if args.vcan:
        res["vcan"] = vcan_cost(args)
        res["vcan"]["load_average_before_after"] = [load_before, os.getloadavg()]
        res["vcan"]["where"] = platform.uname().release
        print(json.dumps(res["vcan"], indent=2))
    else:
        one = dask_rate(args, 1)
        two = dask_rate(args, 2)
        ser = serial_cost(args)
        eff = two["runs_per_s"] / (2 * one["runs_per_s"])
        est = 1000 / two["runs_per_s"]
        # the same from CPU seconds: what 2 free cores would take
        est_cpu = 1000 * two["cpu_s_per_run"] / 2
        res.update({
            "scenario": args.scenario, "duration_s": args.duration, "cpus": os.cpu_count(),
            "serial_inprocess": ser, "dask_1_worker": one, "dask_2_workers": two,
            "speedup_1_to_2": two["runs_per_s"] / one["runs_per_s"],
            "scaling_efficiency": eff,
            "estimate_1000_runs_s": est,
            "estimate_1000_runs_h": est / 3600,
            "estimate_1000_runs_2_free_cores_s": est_cpu,
            "target_speedup": 1.7,
            "runs_counted_as": "closed-loop lockstep runs of the firmware against the plant "
                               "(half fuzzy, half classical at s = 1), in-process FIFO link",
            "load_average_before_after": [load_before, os.getloadavg()],
        })
        print(json.dumps({k: v for k, v in res.items() if k != "vcan"}, indent=2))
    RESULT.write_text(json.dumps(res, indent=2, sort_keys=True) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
