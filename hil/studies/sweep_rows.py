"""The rows of a sweep (DIR/runs.csv): the columns, one run's metrics as a row, and the
file written as runs arrive and read back."""
from __future__ import annotations

import csv
import math
import os
from pathlib import Path

import numpy as np

from ..report import analysis
from ..report import trace as trace_mod
from .sweep_cases import VARY_FIELDS

ROLES = ("fuzzy", "paper", "front", "matched")
EFFORT = "effort.effort_int_tau2"      # the column effort matching equalises

# What a run row holds, in file order. Case columns first (the drawn values of every --vary
# field, blank where not varied), then the controller, then every figure of
# hil.report.analysis.run_metrics (flattened: "tracking.e_y.settling_time"), then the sweep's own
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
    figure added to hil.report.analysis shows up in runs.csv without a list kept here."""
    n = 8
    z = np.zeros(n)
    tr = {c: z for c in trace_mod.COLUMNS}
    tr["t"] = np.arange(n) * 0.001
    tr["ky"] = np.ones(n)
    return tuple(k for k, v in flatten(analysis.run_metrics(tr, 0.001, 1.0)).items()
                 if not (v is None and k.startswith("lyapunov.k_max")))


METRIC_COLUMNS = _metric_columns() + SWEEP_COLUMNS
COLUMNS = CASE_COLUMNS + RUN_COLUMNS + METRIC_COLUMNS + ("error",)


# ---------------------------------------------------------------- metrics of one run


def trace_metrics(trace: dict, dt: float, torque_limit: float, band_override=None,
                  converge_m: float = analysis.CONVERGE_M,
                  converge_rad: float = analysis.CONVERGE_RAD,
                  transient_s: float = analysis.TRANSIENT_S, n_ticks: int | None = None) -> dict:
    """The row's metrics from a run's merged trace (hil.report.trace columns): run_metrics
    flattened, plus `final.<e>` = max |e| over the last 10 % of the run, the RMS of the
    position error over the whole run, `fw_fault` = the name of the first firmware fault
    (blank if none: a fault is a result, the firmware failing safe, not a harness error;
    the trace, and so every metric, ends at the faulting tick), and `converged` = 1 when
    the run went the full n_ticks without a fault and its final position errors are within
    converge_m and the heading error within converge_rad (0 otherwise, or on any NaN)."""
    from ..bus.wire import FAULT_NAMES
    m = flatten(analysis.run_metrics(trace, dt, torque_limit, band_override=band_override,
                                     transient_s=transient_s))
    row = {k: m.get(k) for k in METRIC_COLUMNS if k not in SWEEP_COLUMNS}
    final = analysis.final_errors(trace)      # the definition hil compare reports too
    for name, v in final.items():
        row[f"final.{name}"] = v
    row["rms_pos_total"] = math.hypot(m["tracking.e_x.rms_total"], m["tracking.e_y.rms_total"])
    first, _ = analysis.first_fault(trace)
    row["fw_fault"] = (FAULT_NAMES[int(first)] if 0 < first < len(FAULT_NAMES)
                       else f"fault {int(first)}") if first else ""
    full = n_ticks is None or analysis.ticks_run(trace) >= n_ticks
    row["converged"] = int(analysis.converged(final, full, bool(first), converge_m, converge_rad))
    return row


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
