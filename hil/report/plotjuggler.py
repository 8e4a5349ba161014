"""`hil export RUN_DIR --csv`: the merged trace as PlotJuggler opens a CSV: one time column
first (seconds on the run's clock), then flat names grouped with '/' (PlotJuggler's tree),
the same groups and field names as the MCAP topics (hil.report.fox_topics)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .fox_topics import TICK_TOPICS

CSV_NAME = "plotjuggler.csv"
POSE = (("pose/x", "x"), ("pose/y", "y"), ("pose/theta", "theta"),
        ("reference/x", "xr"), ("reference/y", "yr"), ("reference/theta", "thr"))


def columns() -> list[tuple[str, str]]:
    """(CSV name, trace column) in file order, after the time column."""
    out = [("tick", "tick"), *POSE]
    for topic, fields in TICK_TOPICS.items():
        out += [(f"{topic}/{name}", col) for name, col, _ in fields]
    return out


def write_csv(run_dir, out=None) -> Path:
    from ..errors import UserError
    from .trace import read_csv, write_csv as write_trace
    run_dir = Path(run_dir)
    out = Path(out) if out is not None else run_dir / CSV_NAME
    if not (run_dir / "trace.csv").is_file():
        raise UserError(f"{run_dir / 'trace.csv'} not found: not a run folder")
    tr = read_csv(run_dir / "trace.csv")
    cols = columns()
    flat = {"time": np.asarray(tr["t"], dtype=float)}
    flat.update({name: tr[col] for name, col in cols})
    write_trace(flat, out, columns=("time", *(name for name, _ in cols)))
    return out
