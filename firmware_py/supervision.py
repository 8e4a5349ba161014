"""Supervision of a running controller, integer-only: the following-error window, the
wheel-speed limit, and the controlled stop that both react with (docs/safety.md).

Wheel speeds are in the tick's own units: twice a wheel's encoder counts over the speed
window (the right wheel is sum_s + sum_d, the left sum_s - sum_d), so no division is needed
per tick. Torques are Q16 N*m. The constants come from Supervisor.__init__, computed once
from the calibration and the node's configuration.
"""
from __future__ import annotations

from . import fx


class Supervisor:
    """The integer thresholds of the supervision, derived once."""

    def __init__(self, cal, config):
        lim = cal.tau_limit_q16
        self.lim = lim
        # following-error window, squared (Q32 m^2): no square root per tick
        w = fx.div_round(config.tracking_window_mm << 16, 1000)
        self.window2 = w * w if config.tracking_window_mm else 0
        self.window_us = config.tracking_time_ms * 1000
        # wheel-speed limit: torque shaped over [top - band, top], fault above `over`
        top = cal.wheel_units(cal.max_wheel_q16) if cal.max_wheel_q16 else 0
        self.top = top
        band = top * config.speed_band_pct // 100
        self.start = top - band
        self.shape_k = fx.div_round(lim << 16, band) if band > 0 else 0
        self.over = top * (100 + config.overspeed_margin_pct) // 100
        # controlled stop: brake torque -s * brake_k, saturated at the limit
        full = cal.wheel_units(fx.div_round(config.stop_full_torque_mrad_s << 16, 1000))
        self.brake_k = fx.div_round(lim << 16, full if full > 0 else 1)
        self.stop_us = config.stop_timeout_ms * 1000


def outside_window(ex: int, ey: int, window2: int) -> bool:
    """|e| above the window: ex**2 + ey**2 > window**2, Q16 in, Q32 compared (int64)."""
    return window2 != 0 and ex * ex + ey * ey > window2


def shape_torque(tau: int, s: int, sup: Supervisor) -> int:
    """The torque of one wheel with its measured speed s, shaped so that the wheel stays
    below the limit: in the direction the wheel turns, the torque allowed falls linearly
    from the full limit at sup.start to zero at sup.top, and below zero above it (a brake,
    full at top + band). Against the direction of motion nothing changes. No limit (top 0)
    or a wheel below sup.start: tau unchanged, bit for bit."""
    a = s if s >= 0 else -s
    if sup.top == 0 or a <= sup.start:
        return tau
    lim = sup.lim
    ceil = ((sup.top - a) * sup.shape_k + (1 << 15)) >> 16
    ceil = -lim if ceil < -lim else lim if ceil > lim else ceil
    if s >= 0:
        return tau if tau <= ceil else ceil
    return tau if tau >= -ceil else -ceil


def brake_torque(s: int, sup: Supervisor) -> int:
    """Controlled-stop torque of one wheel: against its motion, proportional to its speed,
    saturated at the drive's limit. The power of both wheels' brake torques is never
    positive, and the model's coupling terms do no work, so the kinetic energy falls
    monotonically to zero (docs/safety.md gives the time and distance bound)."""
    t = -((s * sup.brake_k + (1 << 15)) >> 16)
    lim = sup.lim
    return -lim if t < -lim else lim if t > lim else t
