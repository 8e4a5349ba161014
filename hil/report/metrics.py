"""Run metrics on a per-tick trace: tracking (peaks, delay, settling, RMS, ripple), effort,
saturation, bus load and timing. Pure numpy; every definition is written out in
docs/metrics.md, and the function docstrings repeat the one they implement."""
from __future__ import annotations

import dataclasses
import math

import numpy as np

# Fraction of the peak that defines "half way down" (delay time) and the settling band.
DELAY_FRACTION = 0.5
BAND_FRACTION = 0.02


@dataclasses.dataclass(frozen=True)
class Bands:
    """Settling band parameters: band = max(fraction * peak, floor) per error signal.

    The floors keep the band above what the sensors can resolve and the quantization of the
    firmware's arithmetic (1/4096 m, 2 pi/4096 rad for the pose fix): a band below them
    would make "settled" depend on quantization noise."""
    fraction: float = BAND_FRACTION
    floor_m: float = 0.001
    floor_rad: float = 0.005
    # What a sustained disturbance leaves (the paper's noise runs to the end): the band is
    # also at least `tail_margin` x max |e| over the last `tail_fraction` of the window, so
    # "settled" means "the start-up transient is over", not "the noise stopped".
    tail_fraction: float = 0.5
    tail_margin: float = 1.25


def _as_arrays(t, e):
    t = np.asarray(t, dtype=float)
    e = np.asarray(e, dtype=float)
    if t.ndim != 1 or e.shape != t.shape:
        raise ValueError(f"t and e must be 1-D of the same length, got {t.shape} and {e.shape}")
    if t.size == 0:
        raise ValueError("empty signal")
    return t, e


def peak(t, e) -> tuple[float, float]:
    """Peak |e| and the first time it is reached."""
    t, e = _as_arrays(t, e)
    a = np.abs(e)
    i = int(np.argmax(a))
    return float(a[i]), float(t[i])


def delay_time(t, e, fraction: float = DELAY_FRACTION) -> float | None:
    """Time from the start of the run until |e|, after reaching its peak, first falls to
    `fraction` of that peak (None if it never does).

    When the run starts at its largest error (an initial offset) the peak is e(0) and this is
    the textbook "time to fall to 50 % of the initial error". When the run starts at zero
    error (the paper's case: robot at rest, reference moving), it is the length of the
    start-up transient, rise included."""
    t, e = _as_arrays(t, e)
    a = np.abs(e)
    i_pk = int(np.argmax(a))
    if a[i_pk] == 0.0:
        return None
    below = np.nonzero(a[i_pk:] <= fraction * a[i_pk])[0]
    if below.size == 0:
        return None
    return float(t[i_pk + below[0]] - t[0])


def settling_time(t, e, band: float) -> float | None:
    """Earliest time after which |e| stays within `band` to the end of the signal (None if
    it is outside the band at the last sample). Measured from the start of the signal."""
    t, e = _as_arrays(t, e)
    outside = np.nonzero(np.abs(e) > band)[0]
    if outside.size == 0:
        return 0.0
    last = int(outside[-1])
    if last == t.size - 1:
        return None
    return float(t[last + 1] - t[0])


def rms(e) -> float:
    e = np.asarray(e, dtype=float)
    return float(np.sqrt(np.mean(e * e))) if e.size else float("nan")


def ripple(e) -> float:
    """Peak-to-peak of e (max - min): the amplitude of what is left once the transient is over."""
    e = np.asarray(e, dtype=float)
    return float(e.max() - e.min()) if e.size else float("nan")


def tail_level(t, e, fraction: float) -> float:
    """max |e| over the last `fraction` of the run's duration."""
    t, e = _as_arrays(t, e)
    tail = np.abs(e[t >= t[-1] - fraction * (t[-1] - t[0])])
    return float(tail.max())


def settling_band(t, e, band_floor: float, bands: Bands = Bands()) -> float:
    """band = max(bands.fraction * peak, band_floor, bands.tail_margin * tail level)."""
    pk, _ = peak(t, e)
    return max(bands.fraction * pk, band_floor,
               bands.tail_margin * tail_level(t, e, bands.tail_fraction))


def error_metrics(t, e, band_floor: float, bands: Bands = Bands(),
                  steady_from: float | None = None, band: float | None = None,
                  transient_end: float | None = None) -> dict:
    """All tracking figures of one error signal.

    Two windows. The start-up transient is t < transient_end (the whole run if None): its
    peak, delay time and settling time are taken there, with band = settling_band(...) of
    that window unless `band` is given (a comparison passes one common band to both
    controllers so neither is judged by its own ripple). The whole run gives the peak, the
    total RMS and, over the steady window, RMS after settling and ripple; the steady window
    starts at `steady_from` if given, else at the settling time, else (never settled) at
    transient_end, else half way through the run; its start is reported as
    "steady_window_start" so a reader knows which."""
    t, e = _as_arrays(t, e)
    pk, t_pk = peak(t, e)
    win = t < transient_end if transient_end is not None else np.ones(t.size, dtype=bool)
    if not win.any():
        raise ValueError("transient window is empty")
    tw, ew = t[win], e[win]
    spk, st_pk = peak(tw, ew)
    if band is None:
        band = settling_band(tw, ew, band_floor, bands)
    ts = settling_time(tw, ew, band)
    if steady_from is not None:
        start = float(steady_from)
    elif ts is not None:
        start = t[0] + ts
    elif transient_end is not None:
        start = float(transient_end)
    else:
        start = t[0] + 0.5 * (t[-1] - t[0])
    steady = e[t >= start]
    return {
        "peak": pk,
        "t_peak": t_pk,
        "startup_peak": spk,
        "startup_t_peak": st_pk,
        "delay_time": delay_time(tw, ew),
        "band": band,
        "settling_time": ts,
        "transient_end": float(tw[-1] - tw[0] + (t[1] - t[0] if t.size > 1 else 0.0)),
        "steady_window_start": float(start),
        "rms_after_settling": rms(steady),
        "rms_total": rms(e),
        "ripple": ripple(steady),
    }


def effort(tau_r, tau_l, dt: float) -> dict:
    """Control effort: integral of (tau_r^2 + tau_l^2) dt with the torque held over each
    tick (zero-order hold, which is what the drive applies), and the peak |tau|."""
    tr = np.asarray(tau_r, dtype=float)
    tl = np.asarray(tau_l, dtype=float)
    return {
        "effort_int_tau2": float(np.sum(tr * tr + tl * tl) * dt),
        "peak_torque": float(max(np.max(np.abs(tr)), np.max(np.abs(tl)))) if tr.size else 0.0,
    }


def saturation_time(tau_r, tau_l, limit: float, dt: float, tol: float = 1e-3) -> float:
    """Seconds during which either wheel's command was at the torque limit (within tol,
    the 1 mN*m resolution of TORQUE_CMD)."""
    tr = np.abs(np.asarray(tau_r, dtype=float))
    tl = np.abs(np.asarray(tau_l, dtype=float))
    sat = (tr >= limit - tol) | (tl >= limit - tol)
    return float(np.count_nonzero(sat) * dt)


def can_frame_bits_worst(dlc: int, extended: bool = False) -> int:
    """Bits on the wire of one classic CAN data frame with worst-case bit stuffing.

    Unstuffed: 47 + 8 n bits for an 11-bit id (67 + 8 n for 29-bit). Stuff bits can only
    occur from SOF to the end of the CRC (34 + 8 n bits, 54 + 8 n extended) and at worst one
    every 4 bits after the first 5: floor((g - 1) / 4) with g that region's length
    (Davis, Burns, Bril, Lukkien 2007). An 8-byte standard frame is 135 bits."""
    if not 0 <= dlc <= 8:
        raise ValueError(f"classic CAN DLC must be 0..8, got {dlc}")
    g = (54 if extended else 34) + 8 * dlc
    fixed = (67 if extended else 47) + 8 * dlc
    return fixed + (g - 1) // 4


def bus_load(dlcs, duration_s: float, bitrate: float = 1e6, extended=None) -> float:
    """Fraction of the bus capacity used: worst-case stuffed bits of every frame / (duration
    * bitrate). `extended` is an optional sequence of per-frame flags."""
    if duration_s <= 0:
        raise ValueError("duration must be positive")
    dlcs = list(dlcs)
    ext = list(extended) if extended is not None else [False] * len(dlcs)
    bits = sum(can_frame_bits_worst(d, x) for d, x in zip(dlcs, ext))
    return bits / (duration_s * bitrate)


def latency_stats(latencies_s) -> dict:
    """p50 / p99 / max of a set of latencies in seconds (None when there are none)."""
    a = np.asarray(latencies_s, dtype=float)
    if a.size == 0:
        return {"latency_p50_s": None, "latency_p99_s": None, "latency_max_s": None, "n": 0}
    return {
        "latency_p50_s": float(np.percentile(a, 50)),
        "latency_p99_s": float(np.percentile(a, 99)),
        "latency_max_s": float(a.max()),
        "n": int(a.size),
    }


def wrap_angle(a):
    """Wrap to (-pi, pi]."""
    a = np.asarray(a, dtype=float)
    w = np.mod(a + math.pi, 2 * math.pi) - math.pi
    return np.where(w == -math.pi, math.pi, w)


ERRORS = (("e_x", "floor_m"), ("e_y", "floor_m"), ("e_theta", "floor_rad"))


def tracking_metrics(t, ex, ey, eth, bands: Bands = Bands(), steady_from=None,
                     band_override: dict | None = None, transient_end=None) -> dict:
    """error_metrics of e_x, e_y, e_theta; band_override maps a signal name to its band."""
    band_override = band_override or {}
    out = {}
    for (name, floor), sig in zip(ERRORS, (ex, ey, eth)):
        out[name] = error_metrics(t, sig, getattr(bands, floor), bands, steady_from,
                                  band_override.get(name), transient_end)
    return out


def clean_json(o):
    """Non-finite floats (an infinite ratio, a NaN RMS of an empty window) become null:
    metrics.json stays strict JSON."""
    if isinstance(o, dict):
        return {k: clean_json(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [clean_json(v) for v in o]
    if isinstance(o, float) and not math.isfinite(o):
        return None
    return o
