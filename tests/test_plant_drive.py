"""The wheel drives: saturation, lag, deadband and the watchdog."""
import dataclasses
import math

import pytest

from plant_sim.drive import Drive
from specfmt.vehicle import load_vehicle

VEH = load_vehicle()            # torque limit 15 N*m, watchdog 20 ms
DT = 1e-3


def test_saturation_and_flag():
    d = Drive(VEH, DT)
    assert d.update((40.0, -3.0)) == (15.0, -3.0)
    assert d.take_flags() == 2
    assert d.update((-99.0, 2.0)) == (-15.0, 2.0)
    assert d.update((1.0, 2.0)) == (1.0, 2.0) and d.take_flags() == 0


def test_non_finite_command_gives_no_torque():
    d = Drive(VEH, DT)
    assert d.update((math.nan, math.inf)) == (0.0, 0.0)


def test_watchdog_holds_then_zeroes_and_counts_one_trip():
    d = Drive(VEH, DT)
    d.update((5.0, -5.0))
    for k in range(19):                     # 19 ms without a command: the last one holds
        assert d.update(None) == (5.0, -5.0), k
    assert d.trips == 0
    assert d.update(None) == (0.0, 0.0)      # 20 ms: tripped
    assert d.trips == 1 and d.tripped
    for _ in range(50):
        assert d.update(None) == (0.0, 0.0)
    assert d.trips == 1                      # one trip, not one per tick
    assert d.take_flags() & 1 and d.take_flags() & 1      # reported while tripped
    assert d.update((2.0, 2.0)) == (2.0, 2.0)                # a valid command re-enables
    assert not d.tripped and d.take_flags() == 0
    for _ in range(20):
        d.update(None)
    assert d.trips == 2


def test_watchdog_period_follows_the_vehicle_field():
    d = Drive(dataclasses.replace(VEH, watchdog_ms=5.0), DT)
    d.update((1.0, 1.0))
    outs = [d.update(None) for _ in range(5)]
    assert outs[3] == (1.0, 1.0) and outs[4] == (0.0, 0.0)


def test_first_order_lag_step_response():
    lag = 0.01
    d = Drive(dataclasses.replace(VEH, lag_s=lag), DT)
    outs = [d.update((10.0, -10.0))[0] for _ in range(30)]
    for k, out in enumerate(outs, start=1):
        assert out == pytest.approx(10.0 * (1 - math.exp(-k * DT / lag)), rel=1e-12)


def test_deadband():
    d = Drive(dataclasses.replace(VEH, deadband_nm=0.5), DT)
    assert d.update((0.4, -0.49)) == (0.0, 0.0)
    assert d.update((0.6, -2.0)) == (0.6, -2.0)


def test_without_lag_the_output_is_exactly_the_command():
    d = Drive(VEH, DT)
    for cmd in ((0.1, 0.7), (0.3, -0.2), (1e-3, 14.999), (0.30000000000000004, 0.1)):
        assert d.update(cmd) == cmd
