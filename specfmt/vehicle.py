"""The vehicle parameters (specs/vehicle.toml): geometry, inertia, drives, encoders."""
from __future__ import annotations

import dataclasses
from pathlib import Path

from .specfile import SpecError, number, read_toml, reject_unknown, table

DEFAULT_VEHICLE = Path(__file__).resolve().parent.parent / "specs" / "vehicle.toml"


@dataclasses.dataclass(frozen=True)
class Vehicle:
    wheel_radius_m: float      # r
    half_track_m: float        # R
    com_offset_m: float        # d
    mass_kg: float             # m
    inertia_kgm2: float        # I
    torque_limit_nm: float
    lag_s: float
    deadband_nm: float
    watchdog_ms: float
    counts_per_rev: int
    counter_bits: int
    max_wheel_speed_rad_s: float = 50.0

    def scaled(self, **factors: float) -> "Vehicle":
        """A copy with fields multiplied, e.g. scaled(mass_kg=1.1) for a mismatched plant."""
        for k in factors:
            if k not in self.__dataclass_fields__:
                raise KeyError(k)
        return dataclasses.replace(self, **{k: getattr(self, k) * f for k, f in factors.items()})


_SECTIONS = {
    "geometry": ("wheel_radius_m", "half_track_m", "com_offset_m"),
    "inertia": ("mass_kg", "inertia_kgm2"),
    "drive": ("torque_limit_nm", "lag_s", "deadband_nm", "watchdog_ms", "max_wheel_speed_rad_s"),
    "encoder": ("counts_per_rev", "counter_bits"),
}


# The firmware holds the calibration as int32 in the Q formats of firmware_py.config's
# CALIBRATION_Q (mass and inertia Q16, lengths Q24) and derives m d (Q16) and r / R (Q24)
# from it for the tick's products: the largest values an int32 holds there, rounded down,
# bound them here so that a vehicle out of the firmware's range is refused at load, not an
# OVERFLOW fault at run time. (tests/test_vehicle_bounds.py checks them against the formats.)
Q16_MAX = 32767.0                 # < (2**31 - 1) / 2**16
Q24_MAX = 127.0                   # < (2**31 - 1) / 2**24


def load_vehicle(path=DEFAULT_VEHICLE) -> Vehicle:
    doc = read_toml(path)
    reject_unknown(doc, _SECTIONS, path)
    g = table(doc, "geometry", path)
    i = table(doc, "inertia", path)
    dr = table(doc, "drive", path)
    e = table(doc, "encoder", path)
    for name, sec in (("geometry", g), ("inertia", i), ("drive", dr), ("encoder", e)):
        reject_unknown(sec, _SECTIONS[name], path, prefix=name + ".")
    v = Vehicle(
        wheel_radius_m=number(g, "wheel_radius_m", path, lo=0, lo_open=True, hi=10, prefix="geometry."),
        half_track_m=number(g, "half_track_m", path, lo=0, lo_open=True, hi=10, prefix="geometry."),
        com_offset_m=number(g, "com_offset_m", path, lo=-10, hi=10, prefix="geometry."),
        mass_kg=number(i, "mass_kg", path, lo=0, lo_open=True, hi=Q16_MAX, prefix="inertia."),
        inertia_kgm2=number(i, "inertia_kgm2", path, lo=0, lo_open=True, hi=Q16_MAX,
                            prefix="inertia."),
        torque_limit_nm=number(dr, "torque_limit_nm", path, lo=0, lo_open=True, hi=32.0, prefix="drive."),
        lag_s=number(dr, "lag_s", path, default=0.0, lo=0, hi=1.0, prefix="drive."),
        deadband_nm=number(dr, "deadband_nm", path, default=0.0, lo=0, hi=32.0, prefix="drive."),
        watchdog_ms=number(dr, "watchdog_ms", path, default=20.0, lo=0, lo_open=True, hi=10000, prefix="drive."),
        max_wheel_speed_rad_s=number(dr, "max_wheel_speed_rad_s", path, default=50.0, lo=0, lo_open=True,
                                     hi=1000, prefix="drive."),
        counts_per_rev=number(e, "counts_per_rev", path, lo=1, hi=1 << 24, integer=True, prefix="encoder."),
        counter_bits=number(e, "counter_bits", path, lo=8, hi=24, integer=True, prefix="encoder."),
    )
    if v.deadband_nm >= v.torque_limit_nm:
        raise SpecError(path, "drive.deadband_nm", "must be below drive.torque_limit_nm")
    if v.mass_kg * abs(v.com_offset_m) > Q16_MAX:
        raise SpecError(path, "geometry.com_offset_m", f"times inertia.mass_kg (m d, which the "
                        f"firmware holds in Q16) must be <= {Q16_MAX:g}, got "
                        f"{v.mass_kg * abs(v.com_offset_m):g}")
    if v.wheel_radius_m / v.half_track_m > Q24_MAX:
        raise SpecError(path, "geometry.half_track_m", f"too small for geometry.wheel_radius_m: "
                        f"r / R (which the firmware holds in Q24) must be <= {Q24_MAX:g}, got "
                        f"{v.wheel_radius_m / v.half_track_m:g}")
    return v
