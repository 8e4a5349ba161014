"""The wheel drives: saturation, first-order torque lag, deadband and the drive watchdog.

    drive = Drive(vehicle, dt)
    tau_r, tau_l = drive.update((tau_r_cmd, tau_l_cmd))   # a valid command this period
    tau_r, tau_l = drive.update(None)                     # no valid command this period

`update` is called once per control period and returns the torques the wheels get over
that period (held constant over it). Order, as in a real current-controlled drive:
the command is clamped to +-torque_limit_nm, the output follows it with a first-order
lag (exact zero-order-hold discretisation, tau += (1 - exp(-dt/lag)) (cmd - tau)), and an
output below deadband_nm in magnitude gives no torque.

Without a valid command the last one holds; after watchdog_ms without one the drive
zeroes its command (the lag still applies) and counts a trip. The next valid command
clears the trip. The watchdog counts periods, not wall time, so it is deterministic in
lockstep and wall-clock based in real time (where each period is one wall-clock tick).

`derate(limit_nm)` (the [faults] torque_limit_drop) lowers the limit from the next
update on; the lagged output is clamped to it too (a derated drive limits its current,
not only its set-point), so the wheels never get more than the new limit.
`limited_ticks` counts the updates after a derating in which the command or the lagged
output exceeded it.
"""
from __future__ import annotations

import math

from specfmt.vehicle import Vehicle


class Drive:
    def __init__(self, vehicle: Vehicle, dt: float):
        self.limit = vehicle.torque_limit_nm
        self.deadband = vehicle.deadband_nm
        self.lag_gain = 1.0 if vehicle.lag_s <= 0 else 1.0 - math.exp(-dt / vehicle.lag_s)
        # periods without a command after which the watchdog trips (20 ms at 1 kHz -> 20)
        self.watchdog_periods = max(1, math.ceil(vehicle.watchdog_ms / 1000.0 / dt - 1e-9))
        self.cmd = (0.0, 0.0)       # the command being followed (after saturation)
        self.state = (0.0, 0.0)     # lagged torques
        self.missing = 0            # consecutive periods without a valid command
        self.tripped = False
        self.trips = 0
        self.trip_flag = False      # tripped since the last WHEEL_ENC (FLAGS bit 0)
        self.limited = False        # the last command was clamped (FLAGS bit 1)
        self.derated = False
        self.limited_ticks = 0      # updates after derate() in which the new limit bit

    def derate(self, limit_nm: float) -> None:
        self.limit = min(self.limit, limit_nm)
        self.derated = True

    def update(self, command) -> tuple[float, float]:
        if command is not None:
            cr, cl = self._clamp(command[0]), self._clamp(command[1])
            self.limited = cr != command[0] or cl != command[1]
            self.cmd = (cr, cl)
            self.missing = 0
            self.tripped = False
        else:
            self.missing += 1
            if not self.tripped and self.missing >= self.watchdog_periods:
                self.tripped = True
                self.trips += 1
                self.trip_flag = True
            if self.tripped:
                self.cmd = (0.0, 0.0)
            elif self.derated:        # a held command from before the derating
                held = self.cmd
                self.cmd = (self._clamp(held[0]), self._clamp(held[1]))
                self.limited = self.limited or self.cmd != held
        g = self.lag_gain
        if g == 1.0:                 # no lag: exactly the command, not cmd +- 1 ulp
            sr, sl = self.cmd
        else:
            sr, sl = self.state
            sr += g * (self.cmd[0] - sr)
            sl += g * (self.cmd[1] - sl)
        if self.derated:
            out = (self._clamp(sr), self._clamp(sl))
            hit = out != (sr, sl) or self.limited
            self.limited = hit
            self.limited_ticks += hit
            sr, sl = out
        self.state = (sr, sl)
        db = self.deadband
        return (0.0 if abs(sr) < db else sr, 0.0 if abs(sl) < db else sl)

    def take_flags(self) -> int:
        """FLAGS of the next WHEEL_ENC: bit 0 tripped since the last frame, bit 1 limited."""
        flags = (1 if self.trip_flag or self.tripped else 0) | (2 if self.limited else 0)
        self.trip_flag = False
        return flags

    def _clamp(self, t: float) -> float:
        if not math.isfinite(t):
            return 0.0
        lim = self.limit
        return -lim if t < -lim else lim if t > lim else float(t)
