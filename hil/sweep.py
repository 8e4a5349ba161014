"""Monte-Carlo sweeps: fuzzy against classical backstepping over many seeded cases, with the
classical controller at the table's [classical] gains (the paper's in specs/paper_fis.toml),
along a line of scaled gains (the Pareto front) and at the scale whose control effort
matches the fuzzy run's (hil.classical.match_effort, the search hil compare uses).

One *case* is the scenario with a few fields overridden by values drawn from `--vary` by a
seeded RNG. For every case the sweep runs:

    fuzzy              the fuzzy-scheduled firmware (tables)
    paper              classical at the table's [classical] gains (scale 1)
    front              classical at each scale of --classical-scale (Kc, Kd times the scale)
    matched            classical at the scale where its effort equals the fuzzy run's

Every run is a full closed-loop lockstep run of the integer firmware against the plant,
done by a `simulate(scenario, gains) -> trace` callable (hil's in-process runner in the
product; `gains` is None for fuzzy, (kc_x, kc_y, kc_th, kd) for classical). Runs are
tasks on a Dask cluster, or a plain loop (`--serial`); both give the same rows. Rows go to
DIR/runs.csv as they arrive (appended and flushed, so an interrupted sweep leaves what it
had), and the file is rewritten in case order at the end, so a finished sweep's bytes depend
only on its inputs.
"""
from __future__ import annotations

import argparse
import csv
import dataclasses
import functools
import math
import os
import sys
from pathlib import Path

import numpy as np

from . import analysis
from . import trace as trace_mod
from .classical import MATCH_TOL, gains_of, match_effort, scaled
from .errors import UserError

# --vary names -> (scenario section, field). noise.period is the name for the
# scenario's disturbance.noise.period_s; mismatch.m the plant's mass factor.
VARY_FIELDS = {
    "noise.amplitude": ("noise", "amplitude"),
    "noise.period": ("noise", "period_s"),
    "start.e_x": ("start", "e_x"),
    "start.e_y": ("start", "e_y"),
    "start.e_theta": ("start", "e_theta"),
    "mismatch.m": ("mismatch", "mass_kg"),
}

ROLES = ("fuzzy", "paper", "front", "matched")
EFFORT = "effort.effort_int_tau2"      # the column effort matching equalises

# What a run row holds, in file order. Case columns first (the drawn values of every --vary
# field, blank where not varied), then the controller, then every figure of
# hil.analysis.run_metrics (flattened: "tracking.e_y.settling_time"), then the sweep's own
# (final errors, convergence, effort matching), then the error text of a failed run.
CASE_COLUMNS = ("case", "pose_seed") + tuple(VARY_FIELDS)
RUN_COLUMNS = ("controller", "role", "scale", "kc_x", "kc_y", "kc_th", "kd")
SWEEP_COLUMNS = ("final.e_x", "final.e_y", "final.e_theta", "rms_pos_total", "fw_fault",
                 "converged", "match.iterations", "match.effort_ratio")


def flatten(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(flatten(v, f"{prefix}{k}."))
        else:
            out[prefix + k] = v
    return out


def _metric_columns() -> tuple[str, ...]:
    """The columns run_metrics gives, found by running it on a tiny synthetic trace, so a
    figure added to hil.analysis shows up in runs.csv without a list kept here."""
    n = 8
    z = np.zeros(n)
    tr = {c: z for c in trace_mod.COLUMNS}
    tr["t"] = np.arange(n) * 0.001
    tr["ky"] = np.ones(n)
    return tuple(k for k, v in flatten(analysis.run_metrics(tr, 0.001, 1.0)).items()
                 if not (v is None and k.startswith("lyapunov.k_max")))


METRIC_COLUMNS = _metric_columns() + SWEEP_COLUMNS
COLUMNS = CASE_COLUMNS + RUN_COLUMNS + METRIC_COLUMNS + ("error",)


# ---------------------------------------------------------------- user input


def parse_scales(text: str) -> tuple[float, ...]:
    """"LO:HI:N" -> N scales spaced geometrically from LO to HI (gains live on a log scale:
    the step from 0.25 to 0.5 matters as much as the one from 2 to 4)."""
    parts = text.split(":")
    try:
        if len(parts) != 3:
            raise ValueError
        lo, hi, n = float(parts[0]), float(parts[1]), int(parts[2])
    except ValueError:
        raise UserError(f"--classical-scale: expected LO:HI:N (e.g. 0.25:4:9), got {text!r}") from None
    if not (0 < lo < hi and math.isfinite(hi)):
        raise UserError(f"--classical-scale: need 0 < LO < HI, got {text!r}")
    if not 2 <= n <= 1000:
        raise UserError(f"--classical-scale: N must be 2..1000, got {n}")
    return tuple(float(f"{v:.12g}") for v in np.geomspace(lo, hi, n))   # 2.0, not 1.9999999999999998


def parse_vary(text: str | None) -> dict[str, tuple[float, float]]:
    """"noise.amplitude=0:0.1,start.e_y=-0.5:0.5" -> {name: (a, b)}, uniform on [a, b]."""
    out: dict[str, tuple[float, float]] = {}
    if not text:
        return out
    for item in text.split(","):
        item = item.strip()
        if not item:
            continue
        name, eq, rng = item.partition("=")
        name = name.strip()
        if name not in VARY_FIELDS:
            raise UserError(f"--vary: unknown field {name!r} (expected one of: "
                            f"{', '.join(VARY_FIELDS)})")
        if not eq:
            raise UserError(f"--vary: {name}: expected {name}=A:B")
        ab = rng.split(":")
        try:
            if len(ab) != 2:
                raise ValueError
            a, b = float(ab[0]), float(ab[1])
        except ValueError:
            raise UserError(f"--vary: {name}: expected A:B with two numbers, got {rng!r}") from None
        if not (math.isfinite(a) and math.isfinite(b)) or a > b:
            raise UserError(f"--vary: {name}: need finite A <= B, got {rng!r}")
        if name in out:
            raise UserError(f"--vary: {name} given twice")
        out[name] = (a, b)
    return out


# ---------------------------------------------------------------- cases


@dataclasses.dataclass(frozen=True)
class Case:
    index: int
    pose_seed: int
    values: tuple[tuple[str, float], ...]     # (vary name, drawn value), in VARY_FIELDS order

    def as_columns(self) -> dict:
        row = {"case": self.index, "pose_seed": self.pose_seed}
        row.update({name: "" for name in VARY_FIELDS})
        row.update(dict(self.values))
        return row


def make_cases(n: int, seed: int, vary: dict[str, tuple[float, float]]) -> list[Case]:
    """n cases drawn from one seeded generator. Each case's draws come from its own child
    stream (SeedSequence.spawn), so case i is the same whatever n is and whichever fields
    are varied; every case also gets its own pose-sensor noise seed."""
    if n < 1:
        raise UserError(f"--mc: need at least 1 case, got {n}")
    children = np.random.SeedSequence(seed).spawn(n)
    cases = []
    for i, ss in enumerate(children):
        rng = np.random.default_rng(ss)
        # One draw per possible field, always in the same order, so adding a field to
        # --vary does not shift the others' values.
        u = rng.random(len(VARY_FIELDS))
        pose_seed = int(rng.integers(0, 2**31 - 1))
        vals = tuple((name, float(a + (b - a) * u[j]))
                     for j, name in enumerate(VARY_FIELDS) if name in vary
                     for a, b in [vary[name]])
        cases.append(Case(i, pose_seed, vals))
    return cases


def apply_case(scenario, case: Case, duration_s: float | None = None):
    """The scenario with the case's values put in (a new frozen Scenario)."""
    sc = scenario.with_seed(case.pose_seed)
    if duration_s is not None:
        sc = dataclasses.replace(sc, run=dataclasses.replace(sc.run, duration_s=float(duration_s)))
    by_section: dict[str, dict] = {}
    for name, value in case.values:
        section, field = VARY_FIELDS[name]
        by_section.setdefault(section, {})[field] = value
    for section, fields in by_section.items():
        current = getattr(sc, section)
        if current is None:
            raise UserError(f"{scenario.path}: --vary sets {section}.* but the scenario has no "
                            f"[disturbance.{section}] table to vary (add one)")
        sc = dataclasses.replace(sc, **{section: dataclasses.replace(current, **fields)})
    return sc


# --vary name -> where the field sits in a scenario file
_TOML_PATH = {
    "noise.amplitude": ("disturbance", "noise", "amplitude"),
    "noise.period": ("disturbance", "noise", "period_s"),
    "start.e_x": ("start", "e_x"),
    "start.e_y": ("start", "e_y"),
    "start.e_theta": ("start", "e_theta"),
    "mismatch.m": ("mismatch", "mass_kg"),
}


def write_case_scenario(scenario_path, case: Case, dest, duration_s: float | None = None) -> Path:
    """The case as a scenario file of its own (so `hil run --scenario DEST` reproduces one
    row of a sweep): the original file with the case's values, pose seed and duration put
    in, and the vehicle path made absolute."""
    import tomli_w
    from specfmt.specfile import read_toml
    src = Path(scenario_path).resolve()
    doc = read_toml(src)
    veh = doc.get("vehicle")
    if isinstance(veh, str):
        doc["vehicle"] = str((src.parent / veh).resolve())
    for name, value in case.values:
        *parents, leaf = _TOML_PATH[name]
        node = doc
        for key in parents:
            node = node.setdefault(key, {})
        node[leaf] = value
    doc.setdefault("sensors", {}).setdefault("pose", {})["seed"] = case.pose_seed
    if duration_s is not None:
        doc.setdefault("run", {})["duration_s"] = float(duration_s)
    dest = Path(dest)
    dest.write_bytes(tomli_w.dumps(doc).encode())
    return dest


# ---------------------------------------------------------------- metrics of one run


def trace_metrics(trace: dict, dt: float, torque_limit: float, band_override=None,
                  converge_m: float = 0.05, converge_rad: float = 0.1,
                  transient_s: float = analysis.TRANSIENT_S, n_ticks: int | None = None) -> dict:
    """The row's metrics from a run's merged trace (hil.trace columns): run_metrics
    flattened, plus `final.<e>` = max |e| over the last 10 % of the run, the RMS of the
    position error over the whole run, `fw_fault` = the name of the first firmware fault
    (blank if none: a fault is a result, the firmware failing safe, not a harness error;
    the trace, and so every metric, ends at the faulting tick), and `converged` = 1 when
    the run went the full n_ticks without a fault and its final position errors are within
    converge_m and the heading error within converge_rad (0 otherwise, or on any NaN)."""
    from .wire import FAULT_NAMES
    m = flatten(analysis.run_metrics(trace, dt, torque_limit, band_override=band_override,
                                     transient_s=transient_s))
    row = {k: m.get(k) for k in METRIC_COLUMNS if k not in SWEEP_COLUMNS}
    t = np.asarray(trace["t"], dtype=float)
    tail = t >= t[-1] - 0.1 * (t[-1] - t[0])
    final = {}
    for name, col in (("e_x", "ex"), ("e_y", "ey"), ("e_theta", "eth")):
        final[name] = float(np.max(np.abs(np.asarray(trace[col], dtype=float)[tail])))
        row[f"final.{name}"] = final[name]
    row["rms_pos_total"] = math.hypot(m["tracking.e_x.rms_total"], m["tracking.e_y.rms_total"])
    codes = np.asarray(trace["fault"], dtype=float)
    first = codes[np.nonzero(codes)[0][0]] if np.any(codes) else 0
    row["fw_fault"] = (FAULT_NAMES[int(first)] if 0 < first < len(FAULT_NAMES)
                       else f"fault {int(first)}") if first else ""
    full = n_ticks is None or t.size >= n_ticks
    ok = full and not first and all(math.isfinite(v) for v in final.values())
    row["converged"] = int(ok and final["e_x"] <= converge_m and final["e_y"] <= converge_m
                           and final["e_theta"] <= converge_rad)
    return row


# ---------------------------------------------------------------- tasks


@dataclasses.dataclass(frozen=True)
class Settings:
    """Everything a worker needs besides the case: picklable, no open files."""
    scenario_path: str
    simulate: object                   # callable(scenario, gains) -> trace dict
    scales: tuple[float, ...]
    classical: tuple[float, ...]       # (kc_x, kc_y, kc_th, kd) at scale 1: the table's own
    duration_s: float | None = None
    roles: tuple[str, ...] = ROLES     # which runs each case gets; fuzzy always runs
    match_tol: float = MATCH_TOL
    converge_m: float = 0.05
    converge_rad: float = 0.1
    transient_s: float = analysis.TRANSIENT_S


@functools.lru_cache(maxsize=8)
def _load(path: str):
    from specfmt.scenario import load_scenario
    return load_scenario(path)


def _base_row(settings: Settings, case: Case, role: str, scale) -> dict:
    row = {c: "" for c in COLUMNS}
    row.update(case.as_columns())
    row["role"] = role
    row["controller"] = "fuzzy" if role == "fuzzy" else "classical"
    if scale is not None:
        row["scale"] = scale
        row["kc_x"], row["kc_y"], row["kc_th"], row["kd"] = scaled(settings.classical, scale)
    return row


def run_one(settings: Settings, case: Case, scale, band_override=None) -> dict:
    """The metrics of one closed-loop run: the case's scenario, fuzzy (scale None) or
    classical at scale x the table's classical gains."""
    sc = apply_case(_load(settings.scenario_path), case, settings.duration_s)
    gains = None if scale is None else scaled(settings.classical, scale)
    trace = settings.simulate(sc, gains)
    return trace_metrics(trace, sc.control_period_s, sc.vehicle.torque_limit_nm, band_override,
                         settings.converge_m, settings.converge_rad, settings.transient_s,
                         sc.n_ticks)


def _error_text(exc: BaseException) -> str:
    text = f"{type(exc).__name__}: {exc}"
    return " ".join(text.split())[:500]


def run_fuzzy(settings: Settings, case: Case) -> list[dict]:
    row = _base_row(settings, case, "fuzzy", None)
    try:
        row.update(run_one(settings, case, None))
    except Exception as exc:                  # a failing case is a row, not a lost sweep
        row["error"] = _error_text(exc)
    return [row]


def _common_bands(fuzzy_row: dict):
    """Classical runs of a case are judged by the fuzzy run's settling bands, so both
    controllers' settling times mean the same band (neither is judged by its own ripple)."""
    if fuzzy_row.get("error"):
        return None
    return {sig: fuzzy_row[f"tracking.{sig}.band"] for sig in ("e_x", "e_y", "e_theta")}


def run_classical(settings: Settings, case: Case, role: str, scale: float,
                  fuzzy_rows: list[dict]) -> list[dict]:
    row = _base_row(settings, case, role, scale)
    try:
        row.update(run_one(settings, case, scale, _common_bands(fuzzy_rows[0])))
    except Exception as exc:
        row["error"] = _error_text(exc)
    return [row]


def run_matched(settings: Settings, case: Case, fuzzy_rows: list[dict]) -> list[dict]:
    fz = fuzzy_rows[0]
    if fz.get("error"):
        row = _base_row(settings, case, "matched", None)
        row["error"] = "fuzzy run failed: nothing to match"
        return [row]
    target = float(fz[EFFORT])
    bands = _common_bands(fz)

    def effort_at(s):
        m = run_one(settings, case, s, bands)
        # a run the firmware aborted (e.g. int32 overflow at high gains) is no candidate:
        # it counts as "too much gain", which is where such faults happen
        return (math.inf if m["fw_fault"] else m[EFFORT]), m

    try:
        s, e, m, n = match_effort(effort_at, target, min(settings.scales), max(settings.scales),
                                  settings.match_tol)
    except Exception as exc:
        row = _base_row(settings, case, "matched", None)
        row["error"] = _error_text(exc)
        return [row]
    row = _base_row(settings, case, "matched", s)
    row.update(m)
    row["match.iterations"] = n
    row["match.effort_ratio"] = e / target
    return [row]


@dataclasses.dataclass(frozen=True)
class Task:
    key: str
    fn: object
    args: tuple
    depends: str | None = None     # key of the fuzzy task whose rows are the last argument


def plan(settings: Settings, cases: list[Case]) -> list[Task]:
    """Every task, a case's fuzzy run before the classical runs that need its bands and
    effort."""
    tasks = []
    want = set(settings.roles)
    for c in cases:
        fk = f"fuzzy-{c.index}"
        tasks.append(Task(fk, run_fuzzy, (settings, c)))
        if "paper" in want:
            tasks.append(Task(f"paper-{c.index}", run_classical, (settings, c, "paper", 1.0), fk))
        if "front" in want:
            for j, s in enumerate(settings.scales):
                tasks.append(Task(f"front-{c.index}-{j}", run_classical,
                                  (settings, c, "front", s), fk))
        if "matched" in want:
            tasks.append(Task(f"matched-{c.index}", run_matched, (settings, c), fk))
    return tasks


def _task_error_rows(task: Task, exc: BaseException) -> list[dict]:
    """Rows for a task that never returned (a worker died, the scheduler lost it)."""
    settings, case = task.args[0], task.args[1]
    role = task.args[2] if task.fn is run_classical else task.key.split("-")[0]
    scale = task.args[3] if task.fn is run_classical else None
    row = _base_row(settings, case, role, scale)
    row["error"] = _error_text(exc)
    return [row]


# ---------------------------------------------------------------- execution


def run_serial(tasks: list[Task], on_rows) -> None:
    done: dict[str, list[dict]] = {}
    for t in tasks:
        args = t.args + ((done[t.depends],) if t.depends else ())
        try:
            rows = t.fn(*args)
        except Exception as exc:
            rows = _task_error_rows(t, exc)
        if t.fn is run_fuzzy:
            done[t.key] = rows
        on_rows(rows)


def run_dask(tasks: list[Task], client, on_rows) -> None:
    """Submit every task (a classical task gets its case's fuzzy future as an argument, so
    Dask runs it after the fuzzy run, on any worker) and hand rows over as tasks finish."""
    from distributed import as_completed

    token = os.urandom(4).hex()     # keys unique to this sweep on a shared cluster
    futures = {}
    owner = {}
    for t in tasks:
        args = t.args + ((futures[t.depends],) if t.depends else ())
        fut = client.submit(t.fn, *args, key=f"sweep-{token}-{t.key}", pure=False)
        futures[t.key] = fut
        owner[fut.key] = t
    try:
        for fut in as_completed(list(futures.values())):
            try:
                rows = fut.result()
            except Exception as exc:
                rows = _task_error_rows(owner[fut.key], exc)
            on_rows(rows)
    except BaseException:
        client.cancel(list(futures.values()))
        raise


# ---------------------------------------------------------------- rows on disk


def _cell(v) -> str:
    """repr of a float round-trips exactly: the file holds the very numbers the run gave."""
    if v is None or (isinstance(v, str) and v == ""):
        return ""
    if isinstance(v, (bool, np.bool_)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return repr(float(v))
    return str(v)


class RowWriter:
    """runs.csv, appended and flushed row by row."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self.rows: list[dict] = []
        self._f = self.path.open("w", newline="")
        self._w = csv.writer(self._f, lineterminator="\n")
        self._w.writerow(COLUMNS)
        self._f.flush()

    def __call__(self, rows) -> None:
        for r in rows:
            self.rows.append(r)
            self._w.writerow([_cell(r.get(c, "")) for c in COLUMNS])
        self._f.flush()

    def close(self, sort: bool) -> None:
        self._f.close()
        if sort:
            write_rows(self.path, sorted(self.rows, key=row_order))


def row_order(r: dict):
    scale = r.get("scale")
    return (int(r["case"]), ROLES.index(r["role"]), float(scale) if scale not in ("", None) else -1.0)


def write_rows(path, rows) -> None:
    tmp = Path(str(path) + ".tmp")
    with tmp.open("w", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(COLUMNS)
        for r in rows:
            w.writerow([_cell(r.get(c, "")) for c in COLUMNS])
    os.replace(tmp, path)


def read_rows(path) -> list[dict]:
    """runs.csv back as dicts: numbers as float (int for case/pose_seed), blanks as None."""
    with Path(path).open(newline="") as f:
        reader = csv.DictReader(f)
        out = []
        for r in reader:
            row = {}
            for k, v in r.items():
                if k in ("controller", "role", "error", "fw_fault"):
                    row[k] = v
                elif v == "" or v is None:
                    row[k] = None
                elif k in ("case", "pose_seed"):
                    row[k] = int(v)
                else:
                    row[k] = float(v)
            out.append(row)
    return out


# ---------------------------------------------------------------- the sweep


def sweep(settings: Settings, cases: list[Case], out_dir, client=None, progress=True,
          report=True, meta: dict | None = None) -> Path:
    """Run every task of `cases` and write DIR/runs.csv (+ summary.md, pareto.png, roa.png
    when report). client = a distributed.Client, or None for the serial loop. Returns the
    path of runs.csv. On Ctrl-C the rows so far stay in runs.csv (in arrival order) and the
    report is written from them before the interrupt propagates."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    tasks = plan(settings, cases)
    writer = RowWriter(out / "runs.csv")
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=len(tasks), desc="sweep", unit="task", file=sys.stderr)

    def on_rows(rows):
        writer(rows)
        if bar is not None:
            bar.update(1)
            errs = sum(1 for r in writer.rows if r.get("error"))
            if errs:
                bar.set_postfix(errors=errs)

    finished = False
    try:
        if client is None:
            run_serial(tasks, on_rows)
        else:
            run_dask(tasks, client, on_rows)
        finished = True
    finally:
        if bar is not None:
            bar.close()
        writer.close(sort=finished)
        if report:
            from . import sweep_report
            sweep_report.write_report(out, read_rows(out / "runs.csv"),
                                      complete=finished, meta=meta)
    return out / "runs.csv"


# ---------------------------------------------------------------- the command


@functools.lru_cache(maxsize=4)
def _artifact(table_path: str):
    from . import runner
    return runner.load_artifact(table_path)


def simulate_inprocess(scenario, gains, table_path: str, link: str = "direct"):
    """One lockstep run of the real firmware (tables from table_path, loaded once per worker
    process) against the plant, in process: hil.runner.simulate_trace. gains None = fuzzy,
    else the classical (kc_x, kc_y, kc_th, kd), put into the artifact's calibration (the
    integers the firmware's classical mode reads). link "direct" (a FIFO) or "virtual"
    (python-can's virtual bus): the same torque bytes (tests/test_hil_inprocess.py), the
    FIFO is about 1.8x faster."""
    from . import runner
    return runner.simulate_trace(scenario, gains, artifact=_artifact(table_path), link=link)


def _start_client(args):
    """(client, cluster) for the Dask path, or (None, None) for the serial loop."""
    if args.serial or (args.workers == 0 and not args.scheduler):
        return None, None
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        raise UserError("Dask is not installed: pip install 'dask[distributed]' "
                        "(or run with --serial)") from None
    if args.scheduler:
        try:
            return Client(args.scheduler, timeout=args.connect_timeout), None
        except (OSError, TimeoutError) as exc:
            raise UserError(f"--scheduler {args.scheduler}: cannot connect ({exc})") from None
    cluster = LocalCluster(n_workers=args.workers, threads_per_worker=1, processes=True,
                           dashboard_address=":0", silence_logs=40)
    return Client(cluster), cluster


def _positive_int(text):
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {v}")
    return v


_DESCRIPTION = """\
Run the fixed-point firmware against the plant, in process and in lockstep, for --mc
seeded cases of a scenario (values drawn uniformly from --vary), each with:
  fuzzy     the fuzzy-scheduled gains (tables)
  paper     classical backstepping at the table's [classical] gains (scale 1; the
            paper's Kc = [20 20 5], Kd = 30 in specs/paper_fis.toml)
  front     classical at every scale of --classical-scale (Kc and Kd times the scale)
  matched   classical at the scale whose control effort int tau^2 dt equals the fuzzy
            run's (bisection on the scale, within --match-tol)
Runs are Dask tasks on a LocalCluster of --workers processes (started and stopped here),
on an existing cluster (--scheduler), or a plain loop (--serial); all give the same rows.

Writes DIR/runs.csv (one row per run: case values, controller, every metric; appended as
runs finish, so Ctrl-C leaves what was done, then sorted when the sweep completes),
DIR/summary.md (fuzzy/classical ratios: median, 5/95 %, share of cases fuzzy wins),
DIR/pareto.png (error vs effort) and DIR/roa.png (convergence over e_y(0) x e_theta(0)).
A run that fails is a row with its error text; the sweep goes on."""


def add_parser(sub) -> None:
    p = sub.add_parser(
        "sweep",
        help="Monte-Carlo comparison: fuzzy vs classical (paper gains, a gain line, and "
             "matched effort) over seeded cases, on Dask",
        description=_DESCRIPTION,
        epilog="examples:\n"
               "  hil sweep --scenario scenarios/paper_mixed.toml --mc 20 --seed 1 \\\n"
               "      --vary noise.amplitude=0.02:0.08,start.e_y=-0.2:0.2\n"
               "  hil sweep --scenario scenarios/short_smoke.toml --mc 4 --serial --out /tmp/sw\n"
               "  hil sweep --scenario scenarios/paper_mixed.toml --scheduler tcp://10.0.0.5:8786\n"
               f"\n--vary fields: {', '.join(VARY_FIELDS)}\n"
               "  (noise.period = disturbance.noise.period_s, mismatch.m = the plant's mass factor)",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", required=True, metavar="S", help="scenario file (scenarios/*.toml)")
    p.add_argument("--spec", default=None, metavar="SPEC",
                   help="FIS spec the tables are built from when --table is not given "
                        "(default specs/paper_fis.toml)")
    p.add_argument("--table", default=None, metavar="FLUT",
                   help="compiled tables (.flut); default: build them from --spec into DIR/")
    p.add_argument("--classical-scale", default="0.25:4:9", metavar="LO:HI:N",
                   help="classical gain scales for the Pareto front, N values spaced "
                        "geometrically from LO to HI (default 0.25:4:9); its ends are also "
                        "the first bracket of the effort matching")
    p.add_argument("--mc", type=int, default=20, metavar="N", help="number of cases (default 20)")
    p.add_argument("--seed", type=int, default=0, metavar="K",
                   help="seed of the case draws and pose-noise seeds (default 0)")
    p.add_argument("--vary", default="", metavar="FIELD=A:B,...",
                   help="fields drawn uniformly per case (default: none, cases then differ "
                        "only in the pose-sensor noise seed)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="use an existing Dask scheduler, e.g. tcp://HOST:8786 (its workers "
                        "need this package installed and the scenario and table files at "
                        "the same absolute paths)")
    p.add_argument("--connect-timeout", type=float, default=10.0, metavar="S",
                   help="seconds to wait for --scheduler (default 10)")
    p.add_argument("--workers", type=_positive_int, default=os.cpu_count() or 1, metavar="N",
                   help=f"local Dask worker processes, 1 thread each (default: one per core, "
                        f"{os.cpu_count()}); 0 = serial")
    p.add_argument("--serial", action="store_true", help="run in a plain loop in this process")
    p.add_argument("--out", default=None, metavar="DIR",
                   help="output folder (default out/<scenario name>/sweep)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="override the scenario's run.duration_s (shorter runs for a quick look)")
    p.add_argument("--controllers", default=",".join(ROLES), metavar="LIST",
                   help="which runs each case gets, from fuzzy,paper,front,matched (default: "
                        "all; fuzzy always runs). E.g. fuzzy,paper for a quick convergence map")
    p.add_argument("--match-tol", type=float, default=MATCH_TOL, metavar="F",
                   help=f"effort matching tolerance, relative (default {MATCH_TOL:g} = "
                        f"{MATCH_TOL * 100:g} %%, as hil compare)")
    p.add_argument("--converge-m", type=float, default=0.05, metavar="M",
                   help="a run converged if max |e_x|, |e_y| over its last 10 %% are within "
                        "this (default 0.05 m) ...")
    p.add_argument("--converge-rad", type=float, default=0.1, metavar="RAD",
                   help="... and max |e_theta| within this (default 0.1 rad)")
    p.add_argument("--transient-s", type=float, default=analysis.TRANSIENT_S, metavar="S",
                   help="start-up window for delay and settling time "
                        f"(default {analysis.TRANSIENT_S:g} s, as hil run)")
    p.add_argument("--link", default="direct", choices=("direct", "virtual"),
                   help="how frames travel between the in-process nodes: direct (a FIFO, "
                        "default) or virtual (python-can's virtual bus); same torque bytes, "
                        "the FIFO is faster")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd)


def _cmd(args) -> int:
    from specfmt.specfile import SpecError
    from specfmt.scenario import load_scenario

    try:
        scenario = load_scenario(args.scenario)
    except SpecError as exc:
        raise UserError(str(exc)) from None
    except OSError as exc:
        raise UserError(f"--scenario: {exc}") from None
    scales = parse_scales(args.classical_scale)
    vary = parse_vary(args.vary)
    if args.mc < 1:
        raise UserError(f"--mc: need at least 1 case, got {args.mc}")
    if args.duration is not None and not 0 < args.duration <= 3600:
        raise UserError(f"--duration: need 0 < S <= 3600, got {args.duration}")
    if not 0 < args.match_tol < 0.5:
        raise UserError(f"--match-tol: need 0 < F < 0.5, got {args.match_tol}")
    roles = tuple(r.strip() for r in args.controllers.split(",") if r.strip())
    unknown = [r for r in roles if r not in ROLES]
    if unknown or not roles:
        raise UserError(f"--controllers: expected names from {', '.join(ROLES)}, got {args.controllers!r}")
    roles = tuple(r for r in ROLES if r in roles or r == "fuzzy")
    cases = make_cases(args.mc, args.seed, vary)
    for c in cases:
        apply_case(scenario, c, args.duration)      # a bad --vary for this scenario fails here
    out = Path(args.out) if args.out else Path("out") / scenario.name / "sweep"
    table = _table(args, out)
    base = gains_of(_artifact(str(table)))      # the table's [classical] gains, scale 1
    settings = Settings(scenario_path=str(Path(args.scenario).resolve()),
                        simulate=functools.partial(simulate_inprocess, table_path=str(table),
                                                   link=args.link),
                        scales=scales, classical=base, duration_s=args.duration, roles=roles,
                        match_tol=args.match_tol,
                        converge_m=args.converge_m, converge_rad=args.converge_rad,
                        transient_s=args.transient_s)
    # every case as a scenario file of its own: `hil run --scenario DIR/cases/case-N.toml`
    # reproduces that case's fuzzy run (or classical at s = 1) over a real bus
    (out / "cases").mkdir(parents=True, exist_ok=True)
    for c in cases:
        write_case_scenario(args.scenario, c, out / "cases" / f"case-{c.index}.toml", args.duration)
    meta = {"scenario": scenario.name, "table": str(table), "vary": args.vary,
            "seed": args.seed, "torque_limit_nm": scenario.vehicle.torque_limit_nm,
            "scales": ", ".join(f"{s:.3g}" for s in scales), "match_tol": args.match_tol,
            "classical": base}
    client, cluster = _start_client(args)
    try:
        runs = sweep(settings, cases, out, client=client, progress=not args.quiet, meta=meta)
    finally:
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()
    rows = read_rows(runs)
    errors = sum(1 for r in rows if r.get("error"))
    print(f"{len(rows)} runs ({errors} failed) -> {out}/runs.csv, summary.md, pareto.png, roa.png")
    return 0


def _table(args, out: Path) -> Path:
    """The .flut to run: --table; else built from --spec into DIR/; else build/paper.flut."""
    if args.table or not args.spec:
        p = Path(args.table or "build/paper.flut")
        if not p.is_file():
            raise UserError(f"--table {p}: no such file (build it: lut-gen build "
                            f"{args.spec or 'specs/paper_fis.toml'} -o {p}, or pass --spec)")
        return p.resolve()
    spec = Path(args.spec)
    if not spec.is_file():
        raise UserError(f"--spec {spec}: no such file")
    out.mkdir(parents=True, exist_ok=True)
    dest = out / (spec.stem + ".flut")
    import subprocess
    lut_gen = Path(sys.executable).with_name("lut-gen")
    argv = ([str(lut_gen)] if lut_gen.exists() else [sys.executable, "-m", "lut_gen"])
    done = subprocess.run(argv + ["build", str(spec), "-o", str(dest)], capture_output=True,
                          text=True)
    if done.returncode != 0:
        raise UserError(f"lut-gen build {spec} failed: "
                        f"{(done.stderr or done.stdout).strip().splitlines()[-1:]}")
    return dest.resolve()
