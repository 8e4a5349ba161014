"""`hil tune` throughput: trials per second of a small search with 1 and 2 Dask worker
processes, the cost of a trial split into its table build and its runs, and the wall time
of the target search (>= 300 trials over >= 4 cases of the full 30 s paper_mixed) estimated
from those measured figures (not run: the machine is shared).

    .venv/bin/python bench/tune.py            # -> bench/results/tune.json

Each worker count runs the same small search (same seed and batch: the same trials) in a
fresh folder; the classical front is computed before the clock starts, so the rate is the
trials' own. Timings on a shared 2-core machine are noisy: the load average is recorded."""
from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from hil.commands import tune as cmd_tune  # noqa: E402
from hil.studies import tune  # noqa: E402
from hil.cli import build_parser  # noqa: E402

RESULT = ROOT / "bench" / "results" / "tune.json"


def _search(args, out: Path):
    a = build_parser().parse_args(
        ["tune", "--scenario", str(ROOT / args.scenario), "--mc", str(args.mc), "--seed", "1",
         "--duration", str(args.duration), "--budget", str(args.trials), "--batch", str(args.batch),
         "--classical-scale", "0.5:2:3", "--spec", str(ROOT / "specs" / "paper_fis.toml"),
         "--out", str(out), "--workers", "0", "--quiet"])
    return cmd_tune.make_search(a)


def _mean(study, key: str) -> float:
    vals = [t.user_attrs["result"][key] for t in study.trials
            if key in t.user_attrs.get("result", {})]
    return sum(vals) / len(vals)


def rate(args, workers: int) -> dict:
    from distributed import Client, LocalCluster
    out = Path(tempfile.mkdtemp(prefix=f"tune-bench-{workers}-"))
    try:
        search = _search(args, out)
        t0 = time.perf_counter()
        with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                          dashboard_address=":0", silence_logs=40) as cluster, Client(cluster) as client:
            client.wait_for_workers(workers)
            startup = time.perf_counter() - t0
            tune.open_study(search)
            tune.classical_fronts(search, client, lambda m: None)   # not timed
            t1 = time.perf_counter()
            study = tune.search_run(search, args.trials, client=client, progress=False,
                                    log=lambda m: None)
            wall = time.perf_counter() - t1
        rows = tune.trial_rows(study, search)
        ok = [r for r in rows if r["state"] == tune.STATE_COMPLETE]
        return {"workers": workers, "trials": len(rows), "failed": len(rows) - len(ok),
                "wall_s": wall, "trials_per_s": len(rows) / wall, "cluster_startup_s": startup,
                "build_s_mean": sum(r["build_s"] for r in ok) / len(ok),
                "run_s_mean_per_trial": sum(r["run_s"] for r in ok) / len(ok),
                "build_cpu_s_mean": _mean(study, "build_cpu_s"),
                "run_cpu_s_mean_per_trial": _mean(study, "run_cpu_s"),
                "best_value": min(r["value"] for r in ok)}
    finally:
        shutil.rmtree(out, ignore_errors=True)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", default="scenarios/paper_mixed.toml")
    p.add_argument("--duration", type=float, default=3.0, help="seconds of each run (default 3)")
    p.add_argument("--mc", type=int, default=2, help="cases (default 2)")
    p.add_argument("--trials", type=int, default=8, help="trials per measurement (default 8)")
    p.add_argument("--batch", type=int, default=4)
    p.add_argument("--target-trials", type=int, default=300)
    p.add_argument("--target-cases", type=int, default=4)
    p.add_argument("--target-duration", type=float, default=30.0)
    args = p.parse_args()
    load0 = os.getloadavg()
    one = rate(args, 1)
    two = rate(args, 2)
    load1 = os.getloadavg()
    # one trial of the target search, from the measured split: a build, plus the runs scaled
    # by cases and by simulated seconds (a run's cost is linear in its ticks)
    run_per_case_s = one["run_s_mean_per_trial"] / args.mc
    per_trial_s = one["build_s_mean"] + run_per_case_s * args.target_cases * (args.target_duration / args.duration)
    eff = two["trials_per_s"] / (2 * one["trials_per_s"])
    est_1 = args.target_trials * per_trial_s
    est_2 = est_1 / (2 * eff)
    # the same from CPU seconds: what two free cores would take (ideal scaling)
    cpu_trial_s = (one["build_cpu_s_mean"] + one["run_cpu_s_mean_per_trial"] / args.mc
                   * args.target_cases * (args.target_duration / args.duration))
    est_free = args.target_trials * cpu_trial_s / 2
    res = {
        "machine": platform.machine(), "cpus": os.cpu_count(),
        "load_average_before_after": [load0, load1],
        "small_search": {"scenario": args.scenario, "duration_s": args.duration, "cases": args.mc,
                         "trials": args.trials, "batch": args.batch, "kind": "exact"},
        "dask_1_worker": one, "dask_2_workers": two,
        "scaling_efficiency_2_workers": eff,
        "target": {"trials": args.target_trials, "cases": args.target_cases,
                   "duration_s": args.target_duration,
                   "estimated_per_trial_s_1_worker": per_trial_s,
                   "estimated_wall_s_1_worker": est_1, "estimated_wall_s_2_workers": est_2,
                   "estimated_wall_min_2_workers": est_2 / 60,
                   "estimated_cpu_s_per_trial": cpu_trial_s,
                   "estimated_wall_min_2_free_cores": est_free / 60,
                   "note": "extrapolated from the measured build and per-case run cost of the "
                           "small search (run cost scaled by simulated seconds), and the measured "
                           "2-worker efficiency; not run"},
    }
    RESULT.write_text(json.dumps(res, indent=2, sort_keys=True) + "\n")
    print(json.dumps({"1_worker_trials_per_s": one["trials_per_s"],
                      "2_workers_trials_per_s": two["trials_per_s"],
                      "target_estimate_min_2_workers": est_2 / 60,
                      "target_estimate_min_2_free_cores": est_free / 60}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
