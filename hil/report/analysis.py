"""metrics.json of one run: every figure of docs/metrics.md computed from the merged trace
and, when there is one, the bus log."""
from __future__ import annotations

import numpy as np

from . import buslog, lyapunov, metrics

# The start-up transient (delay and settling time) is measured over the first
# TRANSIENT_S seconds: long enough for any of our scenarios' start-up to settle, short
# enough that the reference's first curve (paper_mixed: at 5 s) is not part of it.
TRANSIENT_S = 5.0


def run_metrics(trace: dict, dt: float, torque_limit: float, messages=None,
                bounds: lyapunov.GainBounds = lyapunov.GainBounds(),
                bands: metrics.Bands = metrics.Bands(), band_override=None,
                transient_s: float = TRANSIENT_S) -> dict:
    t = np.asarray(trace["t"], dtype=float)
    out: dict = {"ticks": int(t.size), "duration_s": float(t.size * dt)}
    out["tracking"] = metrics.tracking_metrics(t, trace["ex"], trace["ey"], trace["eth"], bands,
                                               band_override=band_override,
                                               transient_end=t[0] + transient_s)
    out["effort"] = metrics.effort(trace["tau_r"], trace["tau_l"], dt)
    out["effort"]["saturation_time_s"] = metrics.saturation_time(trace["tau_r"], trace["tau_l"],
                                                                 torque_limit, dt)
    out["effort"]["torque_limit_nm"] = torque_limit
    mon = lyapunov.monitor(trace["ex"], trace["ey"], trace["eth"], trace["kx"], trace["ky"],
                           trace["kth"], dt, bounds)
    out["lyapunov"] = {"fractions": mon["fractions"], "V0_max": mon["V0_max"],
                       "V0_final": mon["V0_final"],
                       "k_max": {"kx": bounds.kx_max, "ky": bounds.ky_max, "kth": bounds.kth_max}}
    est = np.hypot(np.asarray(trace["fw_x"]) - trace["x"], np.asarray(trace["fw_y"]) - trace["y"])
    out["estimator"] = {"pose_error_max_m": float(est.max()), "pose_error_rms_m": metrics.rms(est)}
    out["timing"] = {"deadline_misses": int(np.sum(trace["missed"]))}
    faults = np.asarray(trace["fault"])
    out["timing"]["fault_ticks"] = int(np.count_nonzero(faults))
    if messages is not None:
        out["bus"] = buslog.bus_load_per_tick(messages, t.size, dt)
        out["bus"]["frames"] = buslog.frame_counts(messages)
        out["timing"].update(metrics.latency_stats(buslog.round_trip_latencies(messages)))
    return out


# Convergence, the one definition `hil compare`, `hil run` and the sweep's convergence map
# share: the run went its full length without a fault, and its final errors (max |e| over
# the last FINAL_FRACTION of the run) are inside the band.
CONVERGE_M = 0.05
CONVERGE_RAD = 0.1
FINAL_FRACTION = 0.1


def final_errors(trace: dict) -> dict:
    """max |e| over the last FINAL_FRACTION of the trace, per error signal."""
    t = np.asarray(trace["t"], dtype=float)
    tail = t >= t[-1] - FINAL_FRACTION * (t[-1] - t[0])
    return {name: float(np.max(np.abs(np.asarray(trace[col], dtype=float)[tail])))
            for name, col in (("e_x", "ex"), ("e_y", "ey"), ("e_theta", "eth"))}


def converged(final: dict, full: bool, faulted: bool, converge_m: float = CONVERGE_M,
              converge_rad: float = CONVERGE_RAD) -> bool:
    """True when the run went its full length (`full`) without a fault and every final
    error is finite and inside the band (position converge_m, heading converge_rad)."""
    import math
    ok = full and not faulted and all(math.isfinite(v) for v in final.values())
    return bool(ok and final["e_x"] <= converge_m and final["e_y"] <= converge_m
                and final["e_theta"] <= converge_rad)


def ticks_run(trace: dict) -> int:
    """How many of the run's ticks the trace spans: the run's ticks are numbered from 0 by
    the plant, so a trace up to tick k covers k + 1 of them, whatever rows it holds (a
    tick's rows, not the rows' count, say how far a run went; a trace without tick
    numbers, all 0, counts its rows)."""
    ticks = np.asarray(trace["tick"], dtype=float)
    return max(int(ticks[-1]) + 1, int(ticks.size)) if ticks.size else 0


def first_fault(trace: dict) -> tuple[int, int | None]:
    """(code, index into the trace) of the first non-zero fault code, (0, None) if none."""
    codes = np.asarray(trace["fault"], dtype=float)
    nz = np.nonzero(codes)[0]
    return (int(codes[nz[0]]), int(nz[0])) if nz.size else (0, None)


def run_end(trace: dict, n_ticks: int, dt: float, *, cut: dict | None = None, plant=None,
            converge_m: float = CONVERGE_M, converge_rad: float = CONVERGE_RAD,
            faults_seen=()) -> dict:
    """How a run ended and whether it converged. `ended` is "completed" (all n_ticks),
    "fault" (the firmware faulted: `fault` names the code, `at_tick` / `at_s` where; the
    trace ends there) or "interrupted" (stopped short without a fault).
    `cut` (None for a run that was not stopped from outside) says why the run was cut
    short, as the runner saw it: {"reason": "interrupted" (Ctrl-C, SIGTERM) | "node died"
    | "run failed", "why": one line for the summary, and for a dead node "node",
    "exit_status", "last_output"}; it is kept as `cut`, and a cut run is never completed.
    `plant` (the plant's own trace, which runs on after a fault) adds `stop`: how far and
    how long the robot moved after the fault before standing still (|v| < 1 mm/s and
    |omega| < 0.005 rad/s to the end of the run), and whether it stands still at the end.
    `faults_seen`: the fault codes the firmware reported (its status frames, or in process
    its own history). A fault its timer raised between control ticks (the stale-encoder
    guard in a bus silence) has no trace row: the first of them is then the run's fault,
    after the last traced tick (`between_ticks` true)."""
    from ..bus.wire import FAULT_NAMES
    ticks = np.asarray(trace["tick"], dtype=float)
    code, i = first_fault(trace)
    last = int(ticks[-1]) if ticks.size else -1
    ran = ticks_run(trace)
    between = not code and bool(faults_seen)
    if between:
        code = int(faults_seen[0])
    if code:
        ended = "fault"
        at = last if between else int(ticks[i])
    elif cut is not None or ran < n_ticks:
        ended, at = "interrupted", last
    else:
        ended, at = "completed", last
    name = (FAULT_NAMES[code] if 0 < code < len(FAULT_NAMES) else f"fault {code}") if code else None
    final = final_errors(trace)
    out = {"ended": ended, "fault": name, "at_tick": at, "at_s": float((at + 1) * dt),
           "ticks": ran, "scenario_ticks": int(n_ticks), "final": final,
           "converged": converged(final, ran >= n_ticks, bool(code), converge_m, converge_rad),
           "converge_band": {"position_m": converge_m, "heading_rad": converge_rad},
           "cut": dict(cut) if cut is not None else None}
    if between:
        out["between_ticks"] = True
    out["summary"] = describe_end(out)
    if code and plant is not None:
        out["stop"] = stop_after(plant, at, dt)
    return out


def stop_after(plant: dict, tick: int, dt: float, v_still: float = 1e-3,
               w_still: float = 5e-3) -> dict:
    """The robot's motion after `tick` from the plant trace: time and path length until it
    stands still for good (|v| < v_still, |omega| < w_still from there to the end)."""
    pt = np.asarray(plant["tick"], dtype=float)
    i = int(np.searchsorted(pt, tick))
    v = np.abs(np.asarray(plant["v"], dtype=float)[i:])
    w = np.abs(np.asarray(plant["omega"], dtype=float)[i:])
    if v.size == 0:
        return {"standstill_at_end": None, "time_s": None, "distance_m": None}
    moving = np.nonzero((v >= v_still) | (w >= w_still))[0]
    j = int(moving[-1]) + 1 if moving.size else 0
    still = j < v.size
    x = np.asarray(plant["x"], dtype=float)[i:i + j + 1]
    y = np.asarray(plant["y"], dtype=float)[i:i + j + 1]
    return {"standstill_at_end": bool(still), "time_s": float(j * dt) if still else None,
            "distance_m": float(np.sum(np.hypot(np.diff(x), np.diff(y)))),
            "speed_at_fault_m_s": float(v[0]), "omega_at_fault_rad_s": float(w[0]),
            "speed_at_end_m_s": float(v[-1])}


def describe_end(end: dict) -> str:
    """One line: "FAULT TRACKING_LOST at tick 3458 (3.459 s), did not converge", or
    "interrupted after tick 501 of 2000 (fw-node died, killed by SIGKILL), did not converge"
    (in brackets: why the run was cut short, analysis.run_end's `cut`)."""
    if end["ended"] == "fault" and end.get("between_ticks"):
        how = (f"FAULT {end['fault']} after tick {end['at_tick']} ({end['at_s']:.4g} s; raised by "
               "the firmware's timer, between control ticks)")
    elif end["ended"] == "fault":
        how = f"FAULT {end['fault']} at tick {end['at_tick']} ({end['at_s']:.4g} s)"
    elif end["ended"] == "interrupted":
        how = f"interrupted after tick {end['at_tick']} of {end['scenario_ticks']}"
    else:
        how = f"completed ({end['ticks']} ticks)"
    cut = end.get("cut")
    if cut is not None and cut.get("why"):
        how += f" ({cut['why']})" if end["ended"] == "interrupted" else f", then cut short ({cut['why']})"
    return how + (", converged" if end["converged"] else ", did not converge")


# The figures compare.md puts side by side, as (label, path into the metrics dict, unit).
def headline(m: dict):
    rows = []
    for sig, unit in (("e_x", "m"), ("e_y", "m"), ("e_theta", "rad")):
        tm = m["tracking"][sig]
        rows += [
            (f"peak |{sig}|", tm["peak"], unit),
            (f"time of peak |{sig}|", tm["t_peak"], "s"),
            (f"start-up peak |{sig}|", tm["startup_peak"], unit),
            (f"delay time {sig}", tm["delay_time"], "s"),
            (f"settling time {sig}", tm["settling_time"], "s"),
            (f"RMS {sig} after settling", tm["rms_after_settling"], unit),
            (f"RMS {sig} whole run", tm["rms_total"], unit),
            (f"ripple {sig} (peak-to-peak, steady)", tm["ripple"], unit),
        ]
    e = m["effort"]
    rows += [
        ("control effort int tau^2 dt", e["effort_int_tau2"], "N^2 m^2 s"),
        ("peak torque", e["peak_torque"], "N m"),
        ("time in torque saturation", e["saturation_time_s"], "s"),
    ]
    return rows
