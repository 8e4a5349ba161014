"""Monte-Carlo sweeps: fuzzy against classical backstepping over many seeded cases, with the
classical controller at the table's [classical] gains (the paper's in specs/paper_fis.toml),
along a line of scaled gains (the Pareto front) and at the scale whose control effort
matches the fuzzy run's (hil.run.classical.match_effort, the search hil compare uses).

One *case* is the scenario with a few fields overridden by values drawn from `--vary` by a
seeded RNG. For every case the sweep runs:

    fuzzy              the fuzzy-scheduled firmware (tables)
    paper              classical at the table's [classical] gains (scale 1)
    front              classical at each scale of --classical-scale (Kc, Kd times the scale)
    matched            classical at the scale where its effort equals the fuzzy run's

Every run is a full closed-loop lockstep run of the integer firmware against the plant,
done by a `simulate(scenario, gains) -> trace` callable (hil's in-process runner in the
product; `gains` is None for fuzzy, (kc_x, kc_y, kc_th, kd) for classical). A case is one
task (all its runs in one process: the case's reference poses are computed once, and the
effort matching's first two runs, at the ends of the scale line, are the front's own), on
a Dask cluster or in a plain loop (`--serial`); both give the same rows. Rows go to
DIR/runs.csv as they arrive (appended and flushed, so an interrupted sweep leaves what it
had), and the file is rewritten in case order at the end, so a finished sweep's bytes depend
only on its inputs.

This module is the engine (tasks, serial and Dask execution); the cases are in
hil.studies.sweep_cases, the rows and runs.csv in hil.studies.sweep_rows, the report in
hil.studies.sweep_report, the command line in hil.commands.sweep.
"""
from __future__ import annotations

import dataclasses
import functools
import math
import os
import sys
from pathlib import Path

from ..report import analysis
from ..run.classical import MATCH_TOL, match_effort, scaled
from .sweep_cases import Case, apply_case
from .sweep_rows import COLUMNS, EFFORT, ROLES, RowWriter, read_rows, trace_metrics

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
    converge_m: float = analysis.CONVERGE_M     # the definition hil compare shares
    converge_rad: float = analysis.CONVERGE_RAD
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


def _classical_metrics(settings: Settings, case: Case, scale: float, bands, done: dict | None):
    """run_one of a classical run, once per scale within a case: `done` (scale -> metrics)
    holds the case's runs so far (all judged by the same fuzzy bands), so the effort
    matching does not run again a scale the front ran."""
    if done is not None and scale in done:
        return done[scale]
    m = run_one(settings, case, scale, bands)
    if done is not None:
        done[scale] = m
    return m


def run_classical(settings: Settings, case: Case, role: str, scale: float,
                  fuzzy_rows: list[dict], done: dict | None = None) -> list[dict]:
    row = _base_row(settings, case, role, scale)
    try:
        row.update(_classical_metrics(settings, case, scale, _common_bands(fuzzy_rows[0]), done))
    except Exception as exc:
        row["error"] = _error_text(exc)
    return [row]


def run_matched(settings: Settings, case: Case, fuzzy_rows: list[dict],
                done: dict | None = None) -> list[dict]:
    fz = fuzzy_rows[0]
    if fz.get("error"):
        row = _base_row(settings, case, "matched", None)
        row["error"] = "fuzzy run failed: nothing to match"
        return [row]
    target = float(fz[EFFORT])
    bands = _common_bands(fz)

    def effort_at(s):
        m = _classical_metrics(settings, case, s, bands, done)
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


def run_case(settings: Settings, case: Case, on_rows=None) -> list[dict]:
    """Every run of one case, in row order: fuzzy first (the classical runs are judged by
    its settling bands and matched to its effort), then paper, the front, matched. Each
    run's row also goes to on_rows as it is done (the serial loop writes it at once)."""
    rows: list[dict] = []

    def out(new):
        rows.extend(new)
        if on_rows is not None:
            on_rows(new)

    fz = run_fuzzy(settings, case)
    out(fz)
    done: dict = {}
    for role, scale in case_rows(settings)[1:]:     # after fuzzy, in row order
        out(run_matched(settings, case, fz, done) if role == "matched"
            else run_classical(settings, case, role, scale, fz, done))
    return rows


def case_rows(settings: Settings) -> list[tuple[str, float | None]]:
    """(role, scale) of each row a case gives, in row order (matched's scale is found)."""
    want = set(settings.roles)
    return ([("fuzzy", None)] + ([("paper", 1.0)] if "paper" in want else [])
            + ([("front", s) for s in settings.scales] if "front" in want else [])
            + ([("matched", None)] if "matched" in want else []))


def _case_error_rows(settings: Settings, case: Case, exc: BaseException) -> list[dict]:
    """The rows of a case whose task never returned (a worker died, the scheduler lost it):
    one per run it would have had, each with the error."""
    runs = case_rows(settings)
    rows = []
    for role, scale in runs:
        row = _base_row(settings, case, role, scale)
        row["error"] = _error_text(exc)
        rows.append(row)
    return rows


# ---------------------------------------------------------------- execution


def run_serial(settings: Settings, cases: list[Case], on_rows) -> None:
    for c in cases:
        try:
            run_case(settings, c, on_rows)
        except Exception as exc:          # run_case keeps a run's failure in its row
            on_rows(_case_error_rows(settings, c, exc))


def local_worker_config() -> dict:
    """Dask settings for the worker processes of a local cluster (hil sweep and hil tune
    --workers N): Dask's defaults cost a sweep's runs half again their CPU.
    - Its nanny starts workers with MALLOC_TRIM_THRESHOLD_=65536, which also fixes glibc's
      mmap threshold: every array above 128 KiB (a run's trace rows, the reference poses'
      rows) is then a fresh mapping, its pages faulted in anew at each run (a case took
      1.65x the CPU of the same case in a plain process, a third of it in the kernel).
      The other variables it sets (one thread for numpy's BLAS) stay.
    - Its workers sample their threads' stacks every 10 ms for the profile view of Dask's
      dashboard, which a sweep does not show."""
    import dask
    env = dict(dask.config.get("distributed.nanny.pre-spawn-environ", default={}) or {})
    env.pop("MALLOC_TRIM_THRESHOLD_", None)
    return {"distributed.nanny.pre-spawn-environ": env,
            "distributed.worker.profile.enabled": False}


def run_dask(settings: Settings, cases: list[Case], client, on_rows) -> None:
    """One task per case on any worker; rows are handed over as cases finish."""
    from distributed import as_completed

    token = os.urandom(4).hex()     # keys unique to this sweep on a shared cluster
    owner = {}
    for c in cases:
        fut = client.submit(run_case, settings, c, key=f"sweep-{token}-case-{c.index}",
                            pure=False)
        owner[fut] = c
    try:
        for fut in as_completed(list(owner)):
            try:
                rows = fut.result()
            except Exception as exc:
                rows = _case_error_rows(settings, owner[fut], exc)
            on_rows(rows)
    except BaseException:
        client.cancel(list(owner))
        raise


# ---------------------------------------------------------------- the sweep


def sweep(settings: Settings, cases: list[Case], out_dir, client=None, progress=True,
          report=True, meta: dict | None = None) -> Path:
    """Run every task of `cases` and write DIR/runs.csv (+ summary.md, pareto.png, roa.png
    when report). client = a distributed.Client, or None for the serial loop. Returns the
    path of runs.csv. On Ctrl-C the rows so far stay in runs.csv (in arrival order) and the
    report is written from them before the interrupt propagates."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    writer = RowWriter(out / "runs.csv")
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=len(cases) * len(case_rows(settings)), desc="sweep", unit="run",
                   file=sys.stderr)

    def on_rows(rows):
        writer(rows)
        if bar is not None:
            bar.update(len(rows))
            errs = sum(1 for r in writer.rows if r.get("error"))
            if errs:
                bar.set_postfix(errors=errs)

    finished = False
    try:
        if client is None:
            run_serial(settings, cases, on_rows)
        else:
            run_dask(settings, cases, client, on_rows)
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


# ---------------------------------------------------------------- the in-process runs


@functools.lru_cache(maxsize=4)
def _artifact(table_path: str):
    from ..run import runner
    return runner.load_artifact(table_path)


def simulate_inprocess(scenario, gains, table_path: str, link: str = "direct",
                       engine: str = "reference"):
    """One lockstep run of the real firmware (tables from table_path, loaded once per worker
    process) against the plant, in process: hil.run.runner.simulate_trace. gains None = fuzzy,
    else the classical (kc_x, kc_y, kc_th, kd), put into the artifact's calibration (the
    integers the firmware's classical mode reads). link "direct" (a FIFO) or "virtual"
    (python-can's virtual bus): the same torque bytes (tests/test_hil_inprocess.py), the
    FIFO is about 1.8x faster."""
    from ..run import runner
    return runner.simulate_trace(scenario, gains, artifact=_artifact(table_path), link=link,
                                 engine=engine)
