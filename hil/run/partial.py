"""A run cut short: why (the `cut` record of analysis.run_end), and how `hil run` ends after
writing what ran.

Whatever stops a run early (Ctrl-C or SIGTERM of the harness, a node process dying, the
run stalling), the runner writes the merged trace and metrics of the ticks both nodes
traced, marked interrupted with one of these records, then ends as the cause asks:
KeyboardInterrupt for a stop that was asked for (`hil` exits 130; 143 for SIGTERM), RunCut naming the cause
for a failure (exit 3), or, when nothing ran (the plant never ticked: a node that failed to
start), the plain error (exit 2). A run the plant ticked in is cut short mid-run (exit 3)
even when no tick of it is in both traces: a firmware that went silent or faulted before
its first traced tick, which on a starved real-time run is a matter of timing, fw-node's
and fw-node-c's alike."""
from __future__ import annotations

import sys

from ..errors import RunCut, UserError, interrupt_for
from .procs import ChildDied, exit_text


def interrupted(signal_name: str | None) -> dict:
    sig = signal_name or "SIGINT"
    why = "Ctrl-C, SIGINT" if sig == "SIGINT" else f"stopped by {sig}"
    return {"reason": "interrupted", "signal": sig, "why": why}


def died(exc: ChildDied) -> dict:
    return {"reason": "node died", "node": exc.name, "exit_status": exc.rc,
            "how": exit_text(exc.rc), "last_output": exc.last_line, "why": exc.one_line()}


def failed(exc: Exception) -> dict:
    return {"reason": "run failed", "why": str(exc)}


def conclude(cut: dict, metrics: dict | None, out, why_no_metrics: str = "",
             plant_ticks: int = 0) -> None:
    """Raise what ends a cut run. metrics: the partial run's metrics.json as written, None
    when there was nothing to merge (why_no_metrics says why); plant_ticks: the ticks the
    plant traced (0: the run never started)."""
    if metrics is not None:
        kept = (f"{out}/trace.csv and metrics.json hold the {metrics['ticks']} ticks both "
                "nodes ran, marked interrupted")
    else:
        kept = f"no tick both nodes traced ({why_no_metrics}); the node outputs are in {out}"
    if cut["reason"] == "interrupted":
        if metrics is not None:
            print(f"hil run: {metrics['end']['summary']}; {kept}", file=sys.stderr, flush=True)
        raise interrupt_for(cut.get("signal"))
    if metrics is None and plant_ticks > 0:
        raise RunCut(f"{cut['why']}; the run is cut short after {plant_ticks} plant ticks: "
                     f"{kept}")
    if metrics is None:
        if cut["reason"] == "node died":
            raise UserError(f"{cut['why']} (see {out}/{cut['node']}.out)")
        raise UserError(cut["why"])
    at = metrics["end"]["at_tick"]
    raise RunCut(f"{cut['why']}; the run is cut short after tick {at} of "
                 f"{metrics['end']['scenario_ticks']}: {kept}")
