"""What the node is configured with: FirmwareConfig (what a user tunes at the node, fw-node's
flags, with the range of every field in CONFIG_BOUNDS) and Calibration (the vehicle
constants of the table, and the integer factors derived from them once, so that the tick
only multiplies and shifts).
"""
from __future__ import annotations

import dataclasses

from . import fx
from .codes import MODE_CLASSICAL, MODE_FUZZY

REF_END_POLICIES = ("fault", "hold", "stop")
_US = 1000000

# Calibration fields of the artifact and the Q format the firmware works in (lut.py docs).
CALIBRATION_Q = {
    "wheel_radius_m": 24, "half_track_m": 24, "com_offset_m": 24,
    "mass_kg": 16, "inertia_kgm2": 16, "torque_limit_nm": 16,
    "counts_per_rev": 0, "counter_bits": 0, "control_period_us": 0,
    "kc_x": 16, "kc_y": 16, "kc_th": 16, "kd": 16,
    "max_wheel_speed_rad_s": 16,
}
# Fields a table may lack (older tables): absent means no wheel-speed limit.
CALIBRATION_OPTIONAL = ("max_wheel_speed_rad_s",)
# The classical mode's gains k_x, k_y, k_th, k_d as calibration fields (the fuzzy mode's are
# the tables kx, ky, kth, kd; the damping gain's field has always been plain kd).
CLASSICAL_GAINS = ("kc_x", "kc_y", "kc_th", "kd")


@dataclasses.dataclass(frozen=True)
class FirmwareConfig:
    """What a user may tune at the node (fw-node flags); the vehicle comes from the table."""
    mode: int = MODE_FUZZY            # reported before the first ARM; FW_CMD ARM's MODE wins
    stale_ticks: int = 50             # ARMED and no WHEEL_ENC for this many periods -> FAULT
    lag_ticks: int = 50               # ARMED and the WHEEL_ENC frames this many periods behind
                                      # the node's clock -> FAULT ENCODER_LAG (0 = off)
    lag_tolerance_pct: int = 1        # a period may take this much longer without lag (the
                                      # two nodes' clocks differ)
    telemetry_every: int = 10         # FW_STATUS + FW_TELEM_E + FW_TELEM_K + REF_ACK period
    pose_gain_q16: int = 16384        # x/y complementary gain per POSE_FIX (0.25)
    pose_gain_theta_q16: int = 4096   # heading gain per POSE_FIX (0.0625)
    pose_spread_ticks: int = 10       # apply each fix's correction over this many ticks (the
                                      # ticks between two 100 Hz fixes at 1 kHz)
    pose_gate_mm: int = 200           # a fix farther than this from the estimate is an outlier
    pose_gate_limit: int = 10         # this many outliers in a row: the estimate is lost, FAULT
    speed_window: int = 4             # ticks averaged for the measured v, omega
    queue_depth: int = 8              # reference segments held
    ref_end: str = "fault"            # queue empty at a segment's end: fault | hold | stop
    status_period_us: int = 100000    # FW_STATUS + REF_ACK while not armed (10 Hz)
    counter_timeout_us: int = 1000000  # after this much silence of an id any counter is new
    max_counter_jump: int = 7         # a counter step above this is out of order: dropped
    max_counts_per_tick: int = 1024   # a wheel faster than this (10 m/s at the default
                                      # encoder and 1 kHz) is an encoder glitch: FAULT
    # supervision (docs/safety.md): a following-error window and the wheel-speed limit of
    # the table's calibration, both reacting with a controlled stop
    tracking_window_mm: int = 2000    # |position error| above this for longer than
    tracking_time_ms: int = 1000      # this: FAULT TRACKING_LOST (window 0 = off)
    speed_band_pct: int = 10          # torque shaped over the top 10 % below the limit
    overspeed_margin_pct: int = 20    # a wheel 20 % above the limit: FAULT OVERSPEED
    stop_full_torque_mrad_s: int = 1000   # controlled stop: full brake torque above this
                                          # wheel speed, proportional below
    stop_timeout_ms: int = 3000       # not at standstill by then: zero torque anyway (above
                                      # the bound of docs/safety.md at the defaults)

    def problems(self) -> list[str]:
        p = []
        if self.mode not in (MODE_FUZZY, MODE_CLASSICAL):
            p.append(f"mode must be {MODE_FUZZY} (fuzzy) or {MODE_CLASSICAL} (classical)")
        for name, (lo, hi, why) in CONFIG_BOUNDS.items():
            if not lo <= getattr(self, name) <= hi:
                p.append(f"{name} must be {lo}..{hi}" + (f" ({why})" if why else ""))
        if self.ref_end not in REF_END_POLICIES:
            p.append(f"ref_end must be one of {', '.join(REF_END_POLICIES)}")
        return p


# The range of every integer field of FirmwareConfig: (lo, hi, why), both ends allowed.
# FirmwareConfig.problems() and fw-node's flags check these same numbers.
CONFIG_BOUNDS = {
    "stale_ticks": (1, 1000000, ""),
    "lag_ticks": (0, 1000000, "0 = off"),
    "lag_tolerance_pct": (0, 100, ""),
    "telemetry_every": (1, 1000000, ""),
    "pose_gain_q16": (0, fx.ONE_Q16, "a gain 0..1"),
    "pose_gain_theta_q16": (0, fx.ONE_Q16, "a gain 0..1"),
    "pose_spread_ticks": (1, 10000, ""),
    "pose_gate_mm": (0, 1000000, "0 = no gate"),
    "pose_gate_limit": (1, 1000000, ""),
    "speed_window": (1, 256, ""),
    "queue_depth": (1, 255, "REF_ACK.FREE is 8-bit"),
    "status_period_us": (1000, 100000000, ""),
    "counter_timeout_us": (0, 100000000, ""),
    "max_counter_jump": (1, 15, ""),
    "max_counts_per_tick": (1, 1 << 23, ""),
    "tracking_window_mm": (0, 1000000, "0 = no window"),
    "tracking_time_ms": (0, 1000000, ""),
    "speed_band_pct": (1, 100, ""),
    "overspeed_margin_pct": (0, 1000, ""),
    "stop_full_torque_mrad_s": (1, 1000000, ""),
    "stop_timeout_ms": (1, 1000000, ""),
}


CALIBRATION_LIMIT = 1 << 47  # |calibration value| in its Q format, as firmware_c bounds it
CONTROL_PERIOD_US = (50, 1000000)   # the control periods the firmware runs at (20 kHz .. 1 Hz)


class CalibrationError(ValueError):
    pass


class Calibration:
    """The vehicle constants of the artifact, and the integer factors derived from them once
    (reciprocals by integer division here, so the tick only multiplies and shifts)."""

    def __init__(self, values: dict, frac_bits: dict, speed_window: int):
        c = {}
        for name, q in CALIBRATION_Q.items():
            if name not in values and name in CALIBRATION_OPTIONAL:
                continue
            if name not in values:
                raise CalibrationError(f"calibration field {name} missing from the table")
            v = values[name]
            if not isinstance(v, int) or isinstance(v, bool):
                raise CalibrationError(f"calibration field {name} is not an integer")
            have = frac_bits.get(name, q)
            if not isinstance(have, int) or not 0 <= have <= 62:
                raise CalibrationError(f"calibration field {name}: bad Q format {have!r}")
            c[name] = fx.rshift_round(v, have - q) if have > q else v << (q - have)
            if not -CALIBRATION_LIMIT < c[name] < CALIBRATION_LIMIT:
                # beyond any vehicle, and beyond what the C twin derives its factors from
                raise CalibrationError(f"calibration field {name} is too wide: {c[name]}")
        self.values = c
        r, half_track, d = c["wheel_radius_m"], c["half_track_m"], c["com_offset_m"]
        cpr, bits, dt = c["counts_per_rev"], c["counter_bits"], c["control_period_us"]
        for name, ok in (("wheel_radius_m", r > 0), ("half_track_m", half_track > 0),
                         ("mass_kg", c["mass_kg"] > 0), ("inertia_kgm2", c["inertia_kgm2"] > 0),
                         ("torque_limit_nm", 0 < c["torque_limit_nm"] <= 32767 * 65536 // 1000),
                         ("counts_per_rev", cpr > 0), ("counter_bits", 2 <= bits <= 24),
                         ("control_period_us", CONTROL_PERIOD_US[0] <= dt <= CONTROL_PERIOD_US[1]),
                         ("max_wheel_speed_rad_s", 0 <= c.get("max_wheel_speed_rad_s", 0)
                          <= 1000 << 16)):
            if not ok:
                raise CalibrationError(f"calibration field {name} out of range: {c[name]}")
        w = speed_window
        self.r_q24, self.d_q24 = r, d
        self.m_q16, self.i_q16 = c["mass_kg"], c["inertia_kgm2"]
        self.md_q16 = fx.rshift_round(c["mass_kg"] * d, 24)          # m * d
        self.r_over_half_track_q24 = fx.div_round(r << 24, half_track)
        self.tau_limit_q16 = c["torque_limit_nm"]
        self.enc_mask = (1 << bits) - 1
        self.enc_half = 1 << (bits - 1)
        self.period_us = dt
        self.classical = tuple(c[n] for n in CLASSICAL_GAINS)
        # metres of travel per count, Q48: 2*pi*r / counts_per_rev
        self.m_per_count_q48 = fx.div_round(fx.TWO_PI_Q62 * r, cpr << 38)
        # heading per count of wheel difference, in 48-bit angle units: r / (cpr * 2R) turns
        self.th48_per_count = fx.div_round(r << 48, cpr * 2 * half_track)
        # v = sum(dr+dl) * KV >> 32 and omega = sum(dr-dl) * KW >> 32 over the window, Q16
        self.kv = fx.div_round(self.m_per_count_q48 * _US, 2 * w * dt)
        self.kw = fx.div_round((self.m_per_count_q48 * _US) << 24, 2 * half_track * w * dt)
        self.rate_q16 = fx.div_round(_US << 16, dt)                   # 1/dt, for dv_c/dt
        self.max_wheel_q16 = c.get("max_wheel_speed_rad_s", 0)        # 0: no limit
        self._units = (cpr, dt, w)
        # what the tick reads, in one tuple (one attribute lookup per tick)
        self.tick_consts = (self.enc_mask, self.enc_half, self.period_us, self.kv, self.kw,
                            self.th48_per_count, self.m_per_count_q48, self.rate_q16,
                            self.m_q16, self.i_q16, self.md_q16, self.r_q24,
                            self.r_over_half_track_q24, self.tau_limit_q16)

    def wheel_units(self, q16: int) -> int:
        """A wheel speed (Q16 rad/s) in the units the tick measures wheels in: twice the
        wheel's counts over the speed window (sum_s + sum_d is the right wheel's)."""
        cpr, dt, w = self._units
        return fx.div_round((q16 * cpr * dt * w * 2) << 46, fx.TWO_PI_Q62 * _US)
