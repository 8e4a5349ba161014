"""Late frames are late (hil.run.clocked): with a delay fault the plant ticks on its own clock,
a torque not arrived by the tick is a miss and the drive applies the last one it got; a
babbling node with an id below every control frame starves a 1 Mbit/s bus, which the
firmware detects as stale encoders; a bus too slow for the loop delivers the encoder
frames ever later, which it detects as encoder lag (docs/safety.md)."""
import dataclasses

import numpy as np
import pytest

from firmware_py.controller import (
    FAULT_ENCODER_LAG,
    FAULT_STALE_ENCODER,
    STATE_FAULT,
    Firmware,
)
from hil.bus import faults
from hil.report import buslog
from hil.run import classical, clocked, inprocess, runner
from specfmt.reference import Reference

SMOKE = "scenarios/short_smoke.toml"
CLASSICAL = (20.0, 20.0, 5.0, 30.0)
STALE_TICKS = 50


@pytest.fixture(scope="module")
def sc():
    return runner.load_scenario(SMOKE)


def _run(sc, items, bitrate=None):
    art = classical.ScaledClassical(None, CLASSICAL, vehicle=sc.vehicle)
    spec = faults.parse_bus_faults(items, seed=3)
    cfg = dataclasses.replace(runner.firmware_config(sc, "classical", "realtime"),
                              stale_ticks=STALE_TICKS)
    fw = Firmware(None, cfg, artifact=art)
    r = clocked.clocked_run(sc, fw, "classical", bitrate=bitrate, faults=spec)
    r.run()
    return r


def _rms(r):
    ref = Reference(r.sc.segments, r.sc.reference_origin())
    e = [np.hypot(ref.at(p.t).x - p.x, ref.at(p.t).y - p.y) for p in r.plant_rows]
    return float(np.sqrt(np.mean(np.square(e))))


@pytest.fixture(scope="module")
def clean(sc):
    return _run(sc, {})


def test_a_delay_fault_runs_on_the_plants_clock(sc):
    spec = faults.parse_bus_faults({"delay_ms": "2"})
    assert runner.clocked(sc, spec)
    assert not runner.clocked(sc, faults.parse_bus_faults({"drop": "0.1"}))
    r, _, pl = runner.simulate(sc, "classical", faults=spec, artifact=classical.ScaledClassical(
        None, CLASSICAL, vehicle=sc.vehicle))
    assert r.own_clock and int(pl["missed"].sum()) == sc.n_ticks


def test_a_2_ms_delay_makes_every_torque_late_and_the_tracking_worse(sc, clean):
    r = _run(sc, {"delay_ms": "2"})
    s = r.plant.summary()
    # each torque reaches the drive 4 ms after its encoder frame (2 ms each way): every tick
    # is a miss, and the drive applies the command of 4 ticks before, so it never starves
    assert s["misses"] == sc.n_ticks and s["watchdog_trips"] == 0
    assert r.plant.plant.tick == sc.n_ticks
    # the recorder on the firmware's side sees the answer 2 ms after the encoder frame
    lat = buslog.round_trip_latencies(r.messages)
    assert len(lat) > sc.n_ticks - 5 and np.allclose(lat, 0.002, atol=1e-9)
    assert _rms(r) > 1.05 * _rms(clean)
    assert r.fw.fault_history == []
    # the applied torque lags: tick k's wheels get the command computed at tick k - 4
    # (the vehicle has no torque lag or deadband; the wire carries whole mN*m)
    from firmware_py.controller import TRACE_COLUMNS
    i = TRACE_COLUMNS.index("tau_r")
    cmd = np.array([row[i] for row in r.fw_rows]) / 65536
    applied = np.array([p.tau_r for p in r.plant_rows])
    assert np.all(applied[:4] == 0)
    np.testing.assert_allclose(applied[4:], cmd[:len(applied) - 4], atol=0.5e-3 + 1e-9)


def test_a_round_trip_of_one_period_is_late_by_one_tick(sc, clean):
    # 0.5 ms each way without bus timing: the torque lands at the very instant of the next
    # tick, too late for the period it was computed for; it drives the next one
    r = _run(sc, {"delay_ms": "0.5"})
    assert r.plant.summary()["misses"] == sc.n_ticks
    assert r.plant.summary()["watchdog_trips"] == 0
    assert _rms(r) != _rms(clean)


def test_a_low_id_babbler_starves_the_bus_and_the_firmware_stops(sc):
    t0 = 1.0
    r = _run(sc, {"babble": f"0x001:10000:{t0}"}, bitrate=1e6)
    fw = r.fw
    assert fw.state == STATE_FAULT and fw.fault_history == [FAULT_STALE_ENCODER]
    period = sc.control_period_s
    detect_ticks = (r.fault_events[0][0] - r.run_start_ns) / 1e9 / period - t0 / period
    # no WHEEL_ENC after t0: the stale guard fires after stale_ticks periods, seen at the
    # node's next timer poll (2 ms)
    assert STALE_TICKS <= detect_ticks <= STALE_TICKS + 3
    # nothing of the control loop reached the bus after t0 (+ the frame on the wire then)
    end_ns = r.run_start_ns + sc.n_ticks * period * 1e9
    late = [m for m in r.messages if m.arbitration_id == 0x110
            and r.run_start_ns + t0 * 1e9 + 300_000 < m.timestamp * 1e9 < end_ns]
    assert late == []
    # the plant's drive did not get a command either: its watchdog zeroed the torque
    assert r.plant.summary()["watchdog_trips"] == 1
    wd = r.plant.plant.drive.watchdog_periods
    k = round(t0 / period)
    assert all(p.tau_r == 0 and p.tau_l == 0 for p in r.plant_rows[k + wd + 1:])
    rep = r.bus_report()
    assert rep["overloaded"] and rep["still_queued"] > 100
    assert r.counters()["babbler"]["sent"] > 8000


def test_a_babbler_below_the_control_ids_at_a_rate_the_bus_carries_only_delays(sc, clean):
    # 0x001 at 1 kHz takes ~13 % of a 1 Mbit/s bus: the loop goes on, nothing is missed
    r = _run(sc, {"babble": "0x001:1000"}, bitrate=1e6)
    assert r.fw.fault_history == [] and r.plant.summary()["misses"] == 0


def test_a_bus_too_slow_for_the_loop_is_an_encoder_lag_fault_and_the_drive_gets_zero(sc):
    # 125 kbit/s: WHEEL_ENC alone (135 bits = 1.08 ms) needs more than a period. Every
    # frame arrives, in order, ever later: no frame is lost and none is stale
    r = _run(sc, {}, bitrate=125_000)
    fw = r.fw
    assert fw.fault_history == [FAULT_ENCODER_LAG] and fw.lost == 0
    assert r.bus_report()["overloaded"]
    # the frame it faulted on was sent at the plant's tick run_period and arrived more than
    # lag_ticks (50) periods (+ the 1 % tolerance) later than that
    period_ms = sc.control_period_s * 1e3
    t_ms = (r.fault_events[0][0] - r.run_start_ns) / 1e6
    late_ms = t_ms - fw.run_period * period_ms
    assert 50 * 1.01 < late_ms <= 50 * 1.01 + 3 * period_ms
    assert fw.max_lag_us > fw.config.lag_ticks * 1000
    # from then on its TORQUE_CMD (the highest control id) are zero, and get through
    k = int(t_ms / period_ms) + 2
    assert k < sc.n_ticks // 2
    assert all(p.tau_r == 0 and p.tau_l == 0 for p in r.plant_rows[k:])
    # on a 1 Mbit/s bus the same loop's lag is the arbitration's jitter
    fast = _run(sc, {}, bitrate=1e6).fw
    assert fast.fault_history == [] and 0 < fast.max_lag_us < 200
