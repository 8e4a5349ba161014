"""The in-process engines side by side (hil.engine), in one run of this script so that both
see the same machine: closed-loop ticks per CPU second of the reference engine
(firmware_py, or the C core through its binding, with plant_sim in Python, frame by frame)
and of the fast engine (one C call a run); both engines' throughput on 1 and 2 Dask worker
processes; one 30 s paper_mixed closed loop's CPU time; `hil sweep --mc 60` of
lateral_offset over 8 s (and the same sweep's first cases on both engines: the ratio,
and the same rows); and, with --tune, the 300 trials x 4 cases x 30 s `hil tune` (measured, minutes).

The machine is shared: every timed part records the load average before and after it and
is labelled "quiet" (load at most QUIET per core at both ends) or "loaded"; wall times
come with the CPU seconds of the command and its workers, which the load disturbs far
less. `targets` puts every target of the project beside its figure.

    .venv/bin/python bench/engine.py [--tune] [--only PARTS]   # -> bench/results/engine.json

Targets (the project's): 30 s closed loop <= 0.15 s CPU; the sweep <= 30 s; the tune
<= 10 min on 2 cores; the fast engine >= 50x the reference's ticks per CPU second."""
from __future__ import annotations

import argparse
import hashlib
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

from hil.run import runner
from hil.run.fw_twin import shortened

RESULT = ROOT / "bench" / "results" / "engine.json"
TABLE = ROOT / "build" / "paper.flut"
PAPER = ROOT / "scenarios" / "paper_mixed.toml"
SWEEP_VARY = "start.e_y=-0.1:0.1,start.e_theta=-0.3:0.3"
TUNE_VARY = "noise.amplitude=0.02:0.08,noise.period=1:4,mismatch.m=0.8:1.2"


QUIET = 1.0        # load average per core at or below which a part counts as quiet


def _load():
    return os.getloadavg()[0]


def _machine(before: float, after: float) -> str:
    return "quiet" if max(before, after) <= QUIET * (os.cpu_count() or 1) else "loaded"


def _timed(part: dict) -> dict:
    """part with its load label (part has load_before and load_after)."""
    part["machine"] = _machine(part["load_before"], part["load_after"])
    return part


def _cpu_per_run(sc, art, n, **kw) -> float:
    best = float("inf")
    for _ in range(n):
        t = time.process_time()
        runner.simulate(sc, "fuzzy", artifact=art, **kw)
        best = min(best, time.process_time() - t)
    return best


def ticks_per_s(art) -> dict:
    """CPU ticks/s of each engine (best of a few runs: the least disturbed by the load)."""
    sc_short = shortened(runner.load_scenario(PAPER), 3.0)
    sc_full = runner.load_scenario(PAPER)
    out = {"load_before": _load()}
    ref_py = _cpu_per_run(sc_short, art, 2, firmware="py")
    ref_c = _cpu_per_run(sc_short, art, 2, firmware="c")
    runner.simulate(sc_full, "fuzzy", artifact=art, engine="fast")      # builds libengine.so
    fast = _cpu_per_run(sc_full, art, 5, engine="fast")
    out.update({
        "reference_firmware_py_ticks_per_s": sc_short.n_ticks / ref_py,
        "reference_firmware_c_ticks_per_s": sc_short.n_ticks / ref_c,
        "fast_ticks_per_s": sc_full.n_ticks / fast,
        "closed_loop_30s_paper_mixed_cpu_s": fast,
        "closed_loop_30s_target_cpu_s": 0.15,
        "speedup_vs_reference_firmware_py": (ref_py / sc_short.n_ticks) / (fast / sc_full.n_ticks),
        "speedup_vs_reference_firmware_c": (ref_c / sc_short.n_ticks) / (fast / sc_full.n_ticks),
        "load_after": _load()})
    return _timed(out)


def _one_run(seed: int, engine: str, duration_s: float) -> int:
    import dataclasses

    from hil.run import runner as r
    sc = shortened(r.load_scenario(str(PAPER)), duration_s)
    sc = dataclasses.replace(sc, pose_sensor=dataclasses.replace(sc.pose_sensor, seed=seed))
    r.simulate(sc, "fuzzy", artifact=r.load_artifact(str(TABLE)), engine=engine)
    return sc.n_ticks


# (runs, seconds a run) per engine: the reference engine is ~50x slower a tick
DASK_RUNS = {"fast": (16, 30.0), "reference": (4, 3.0)}


def dask_rates(fast_runs: int) -> dict:
    """Wall-clock ticks/s of paper_mixed runs on 1 and 2 worker processes, each engine (the
    reference engine with firmware_py, as `--engine reference` runs it)."""
    from distributed import Client, LocalCluster
    out = {}
    for engine, (runs, seconds) in DASK_RUNS.items():
        runs = fast_runs if engine == "fast" else runs
        for workers in (1, 2):
            with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                              dashboard_address=":0", silence_logs=40) as cluster, \
                    Client(cluster) as client:
                client.wait_for_workers(workers)
                client.gather(client.map(_one_run, range(workers), [engine] * workers,
                                         [0.5] * workers, pure=False))      # warm up
                load = _load()
                t = time.perf_counter()
                ticks = sum(client.gather(client.map(
                    _one_run, range(100, 100 + runs), [engine] * runs, [seconds] * runs,
                    pure=False)))
                wall = time.perf_counter() - t
            out[f"{engine}_{workers}_workers"] = _timed({
                "runs": runs, "run_s": seconds, "wall_s": wall, "ticks_per_s": ticks / wall,
                "load_before": load, "load_after": _load()})
    for workers in (1, 2):
        out[f"fast_over_reference_{workers}_workers"] = (
            out[f"fast_{workers}_workers"]["ticks_per_s"]
            / out[f"reference_{workers}_workers"]["ticks_per_s"])
    return out


def _hil(args: list[str]) -> tuple[float, float, str]:
    """(wall s, CPU s of the command and its worker processes, its stderr)"""
    import resource
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "hil", *args], check=True, cwd=ROOT,
                          stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    wall = time.perf_counter() - t
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    sys.stderr.write(done.stderr)
    return wall, (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime), done.stderr


def sweep_wall(engine: str, cases: int = 60) -> dict:
    with tempfile.TemporaryDirectory(prefix="engine-sweep-") as d:
        load = _load()
        cmd = ["sweep", "--scenario", "scenarios/lateral_offset.toml", "--mc", str(cases),
               "--duration", "8", "--vary", SWEEP_VARY, "--table", str(TABLE), "--workers", "2",
               "--quiet", "--engine", engine, "--out", d]
        wall, cpu, err = _hil(cmd)
        rows = (Path(d) / "runs.csv").read_bytes()
        from hil.studies.sweep_rows import read_rows
        failed = sum(1 for r in read_rows(Path(d) / "runs.csv") if r.get("error"))
    # a hash that differs from another run's is explained here first: rows that are a
    # failure's text (a worker lost under load), or runs the fast engine handed over
    return _timed({"command": "hil " + " ".join(cmd[:-1] + ["DIR"]), "wall_s": wall,
                   "cpu_s": cpu, "runs": len(rows.splitlines()) - 1, "failed_runs": failed,
                   "engine_notes": [ln for ln in err.splitlines() if ln.startswith("hil: engine")],
                   "runs_csv_sha256": hashlib.sha256(rows).hexdigest(),
                   "target_s": 30.0 if cases == 60 else None, "load_before": load,
                   "load_after": _load()})


def sweep_both(cases: int) -> dict:
    """The same small sweep on each engine: the ratio, and whether the rows are the same."""
    ref, fast = sweep_wall("reference", cases), sweep_wall("fast", cases)
    return {"reference": ref, "fast": fast,
            "cpu_ratio_reference_over_fast": ref["cpu_s"] / fast["cpu_s"],
            "wall_ratio_reference_over_fast": ref["wall_s"] / fast["wall_s"],
            "same_rows": ref["runs_csv_sha256"] == fast["runs_csv_sha256"]}


TUNE_CMD = ["tune", "--scenario", "scenarios/paper_mixed.toml", "--mc", "4", "--seed", "1",
            "--vary", TUNE_VARY, "--budget", "300", "--workers", "2", "--quiet"]


def trial_figures(out: str) -> dict:
    """From a tune's own study: trials finished, the span from the first start to the last
    end, and each trial's median CPU seconds (its table build, its 4 runs), which the load
    of a shared machine disturbs far less than wall time."""
    import statistics

    import optuna
    from optuna.storages import JournalStorage
    from optuna.storages.journal import JournalFileBackend
    optuna.logging.set_verbosity(optuna.logging.ERROR)
    study = optuna.load_study(study_name="tune", storage=JournalStorage(
        JournalFileBackend(str(Path(out) / "study.log"))))
    done = [t for t in study.trials if t.state.is_finished()]
    res = [t.user_attrs.get("result", {}) for t in done]
    med = {k: statistics.median(r[k] for r in res if k in r)
           for k in ("build_cpu_s", "run_cpu_s") if any(k in r for r in res)}
    span = (max(t.datetime_complete for t in done) - min(t.datetime_start for t in done)
            ).total_seconds() if done else 0.0
    return {"trials_finished": len(done), "trials_span_s": span,
            "trial_median_build_cpu_s": med.get("build_cpu_s"),
            "trial_median_runs_cpu_s": med.get("run_cpu_s")}


def tune_wall() -> dict:
    with tempfile.TemporaryDirectory(prefix="engine-tune-") as d:
        load = _load()
        cmd = [*TUNE_CMD, "--out", d]
        wall, cpu, _ = _hil(cmd)
        trials = trial_figures(d)
    return _timed({"command": "hil " + " ".join(cmd[:-1] + ["DIR"]), "wall_s": wall,
                   "cpu_s": cpu, **trials,
                   "target_s": 600.0, "load_before": load, "load_after": _load()})


def targets(res: dict) -> list[dict]:
    """Every target of the project beside its figure (None where not measured)."""
    eng, sw, tune = res.get("engines", {}), res.get("sweep_mc60_lateral_offset_8s", {}), \
        res.get("tune_300x4x30s", {})

    def row(what, figure, target, unit, part, cpu=None):
        return {"target": what, "figure": figure, "limit": target, "unit": unit,
                "met": None if figure is None else figure <= target,
                "cpu_s": cpu, "machine": part.get("machine")}
    speed = eng.get("speedup_vs_reference_firmware_py")
    return [
        row("one 30 s paper_mixed closed loop, CPU", eng.get("closed_loop_30s_paper_mixed_cpu_s"),
            0.15, "s", eng),
        row("hil tune 300 trials x 4 cases x 30 s, 2 workers, wall", tune.get("wall_s"), 600.0,
            "s", tune, tune.get("cpu_s")),
        row("hil sweep --mc 60 lateral_offset 8 s, 2 workers, wall", sw.get("wall_s"), 30.0,
            "s", sw, sw.get("cpu_s")),
        {"target": "a tick of the fast engine <= 1/50 of the reference's (firmware_py), CPU",
         "figure": None if speed is None else 1.0 / speed, "limit": 1 / 50, "unit": "ratio",
         "met": None if speed is None else speed >= 50, "speedup": speed,
         "machine": eng.get("machine")},
    ]


PARTS = ("engines", "sweep", "dask", "both", "tune")


def _save(res: dict) -> None:
    """Written after every part: a run stopped part-way keeps what it measured."""
    res["targets"] = targets(res)
    RESULT.parent.mkdir(parents=True, exist_ok=True)
    RESULT.write_text(json.dumps(res, indent=2, sort_keys=True) + "\n")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tune", action="store_true", help="also time the 300-trial tune (minutes)")
    ap.add_argument("--only", default=",".join(p for p in PARTS if p != "tune"),
                    help=f"the parts to measure, of {','.join(PARTS)} (default all but tune); "
                         "the others are kept from the last results file, each with its "
                         "own date and load")
    ap.add_argument("--dask-runs", type=int, default=16, help="fast runs per Dask measurement")
    ap.add_argument("--both-cases", type=int, default=2,
                    help="cases of the sweep run on both engines (the reference is ~50x slower)")
    a = ap.parse_args()
    parts = set(a.only.split(",")) | ({"tune"} if a.tune else set())
    if parts - set(PARTS):
        ap.error(f"--only: unknown part {min(parts - set(PARTS))!r}")
    if not TABLE.exists():
        subprocess.run([sys.executable, "-m", "lut_gen", "build", "specs/paper_fis.toml",
                        "-o", str(TABLE)], check=True, cwd=ROOT, capture_output=True)
    art = runner.load_artifact(TABLE)
    res = json.loads(RESULT.read_text()) if RESULT.exists() else {}
    res.pop("dask_fast", None)           # the old name of "dask"
    res.update({"machine": {"cpus": os.cpu_count(), "python": platform.python_version(),
                            "platform": platform.platform()},
                "note": ("CPU and wall times on a shared 2-core machine; each part's 1-min "
                         "load average before and after it; 'quiet' = at most "
                         f"{QUIET:g} per core; 'measured' is the part's date")})
    todo = [("engines", "engines", lambda: ticks_per_s(art)),
            ("sweep", "sweep_mc60_lateral_offset_8s", lambda: sweep_wall("fast")),
            ("dask", "dask", lambda: dask_rates(a.dask_runs)),
            ("both", "sweep_both_engines", lambda: sweep_both(a.both_cases)),
            ("tune", "tune_300x4x30s", tune_wall)]
    for part, key, fn in todo:
        if part in parts:
            res[key] = {**fn(), "measured": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())}
            _save(res)
            print(f"{key}: {json.dumps(res[key], sort_keys=True)}", flush=True)
    _save(res)
    return 0


if __name__ == "__main__":
    sys.exit(main())
