"""A scenario file read for the harness: its mistakes are the user's (one UserError line).
A module of its own, below the runner, so that what the runner imports (the sandbox, the live
view) can read scenarios without importing the runner back."""
from __future__ import annotations

from .errors import UserError


def load_scenario(path):
    from specfmt.scenario import load_scenario as _load
    from specfmt.specfile import SpecError
    try:
        sc = _load(path)
    except SpecError as exc:
        raise UserError(str(exc)) from None
    check_firmware_rate(sc, path)
    return sc


def check_firmware_rate(sc, path) -> None:
    """A UserError unless the firmware runs at the scenario's control rate (specfmt's loader
    bounds the rate for the plant alone: it reads nothing of the firmware's)."""
    from firmware_py.config import CONTROL_PERIOD_US
    lo, hi = CONTROL_PERIOD_US
    rate = sc.run.control_rate_hz
    if not lo <= 1e6 / rate <= hi:
        raise UserError(f"{path}: run.control_rate_hz: the firmware runs at {1e6 / hi:g} to "
                        f"{1e6 / lo:g} Hz (a control period of {lo} to {hi} us), got {rate:g}")
