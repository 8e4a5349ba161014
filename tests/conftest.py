"""Test-session rules for CAN access.

Tests marked `vcan` need a real SocketCAN vcan0. `make test` runs them inside one
`hil sandbox` boot (or on the host when it has vcan0). Outside CI a missing vcan0 skips
them; under CI=true it fails them, so a CI run can never pass with the vcan tests silently
skipped.
"""
from __future__ import annotations

import os

import pytest

from hil.bus import can_available

_state: dict = {}


def _vcan():
    if "vcan" not in _state:
        _state["vcan"] = can_available("vcan0")
    return _state["vcan"]


def pytest_runtest_setup(item):
    if item.get_closest_marker("vcan") is None:
        return
    ok, why = _vcan()
    if ok:
        return
    if os.environ.get("CI", "").lower() in ("1", "true", "yes"):
        pytest.fail(f"CI=true and no CAN socket: {why}", pytrace=False)
    pytest.skip(f"no CAN socket: {why}")
