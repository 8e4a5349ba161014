"""`hil compare`'s classical Pareto front: the classical controller at a few gain scales
of the table's own gains, run in process, against the compare's fuzzy, classical and
matched-effort runs (OUT/pareto.png). The sweep's front over many cases is hil.studies.sweep's."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..report import analysis, plots
from ..run import classical, runner
from ..report import trace as trace_mod


def _rms_pos(m: dict) -> float:
    return math.hypot(m["tracking"]["e_x"]["rms_total"], m["tracking"]["e_y"]["rms_total"])


def compare_front(sc, runs: dict, out_dir, *, artifact, scales=(0.25, 0.5, 2.0, 4.0),
                  log=None, engine: str = "reference") -> list[dict]:
    """The classical Pareto front for `hil compare`: classical runs at `scales` x the
    table's classical gains (hil.run.classical.at_scale; in process, the integer firmware),
    with the compare's own classical (s = 1) and matched-effort runs, against its fuzzy
    run, as OUT/pareto.png (RMS position error over the run vs effort). `runs` is
    compare's {name: {"trace", "metrics"}}. Returns the front as [{"scale", "gains",
    "effort_int_tau2", "rms_pos_total"}] in scale order."""
    dt, lim = sc.control_period_s, sc.vehicle.torque_limit_nm
    base = classical.gains_of(artifact)
    front = [{"scale": 1.0, "effort_int_tau2": runs["classical"]["metrics"]["effort"]["effort_int_tau2"],
              "rms_pos_total": _rms_pos(runs["classical"]["metrics"]), "gains": list(base)}]
    for s in scales:
        if log:
            log(f"classical front: gains x {s:g}")
        _, fw, plant = runner.simulate(sc, "classical", artifact=classical.at_scale(artifact, s),
                                       engine=engine)
        tr = trace_mod.merge(fw, plant, sc.reference(), dt)
        m = analysis.run_metrics(tr, dt, lim)
        faulted = bool(np.any(np.asarray(tr["fault"])))
        front.append({"scale": float(s), "effort_int_tau2": m["effort"]["effort_int_tau2"],
                      "rms_pos_total": _rms_pos(m), "firmware_fault": faulted,
                      "gains": list(classical.scaled(base, s))})
    front.sort(key=lambda p: p["scale"])
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(7, 5))
    ok = [p for p in front if not p.get("firmware_fault")]
    ax.plot([p["effort_int_tau2"] for p in ok], [p["rms_pos_total"] for p in ok], "-o",
            color="tab:blue", label="classical, gains x s")
    for p in ok:
        ax.annotate(f"s={p['scale']:.3g}", (p["effort_int_tau2"], p["rms_pos_total"]),
                    textcoords="offset points", xytext=(4, 4), fontsize=7, color="tab:blue")
    mf = runs["fuzzy"]["metrics"]
    ax.scatter([mf["effort"]["effort_int_tau2"]], [_rms_pos(mf)], color="tab:red", s=40,
               zorder=5, label="fuzzy")
    if "classical_matched" in runs:
        mm = runs["classical_matched"]["metrics"]
        ax.scatter([mm["effort"]["effort_int_tau2"]], [_rms_pos(mm)], color="tab:green",
                   marker="^", s=40, zorder=5, label="classical, matched effort")
    plots.readable_log_x(ax)
    ax.set_xlabel("control effort  int (tau_r^2 + tau_l^2) dt  [N^2 m^2 s]")
    ax.set_ylabel("RMS position error over the run  [m]")
    ax.set_title(f"{sc.name}: error vs effort (torque limit {lim:g} N*m)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(Path(out_dir) / "pareto.png", dpi=100, metadata={"Software": None})
    plt.close(fig)
    return front
