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
