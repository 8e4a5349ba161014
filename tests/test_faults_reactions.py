"""What the controller does when the bus misbehaves (docs/safety.md), in the in-process
lockstep loop with hil.bus.faults between firmware and plant: bad frames are rejected and
counted while control goes on; a silence longer than the stale timeout is a FAULT with zero
torque within the stated ticks, and the drive's own watchdog zeroes torque on its side."""
import dataclasses

import numpy as np
import pytest

from firmware_py.controller import FAULT_STALE_ENCODER, STATE_FAULT, Firmware
from hil.bus import faults
from hil.run import inprocess, runner

STALE_TICKS = 50


@pytest.fixture(scope="module")
def setup(paper_artifact):
    sc = runner.load_scenario("scenarios/short_smoke.toml")
    return sc, paper_artifact


def _run(setup, items, seed=4):
    sc, art = setup
    cfg = dataclasses.replace(runner.firmware_config(sc, "fuzzy"), stale_ticks=STALE_TICKS)
    fw = Firmware(None, cfg, artifact=art)
    r = inprocess.lockstep_run(sc, fw, "fuzzy", faults=faults.parse_bus_faults(items, seed=seed))
    r.run()
    return r, fw


def _final_error(r):
    from specfmt.reference import Reference
    rec = r.plant_rows[-1]
    ref = Reference(r.sc.segments, r.sc.reference_origin()).at(rec.t)
    return float(np.hypot(ref.x - rec.x, ref.y - rec.y))


@pytest.fixture(scope="module")
def clean(setup):
    return _run(setup, {})


@pytest.mark.parametrize("fault,reason", [("corrupt", "crc"), ("dup", "duplicate"),
                                          ("reorder", "counter")])
def test_bad_frames_are_rejected_counted_and_control_continues(setup, clean, fault, reason):
    r, fw = _run(setup, {fault: "0.05"})
    injected = sum(getattr(f.count, {"corrupt": "corrupted", "dup": "duplicated",
                                     "reorder": "reordered"}[fault])
                   for f in r.link.faults.values())
    assert injected > 20
    assert fw.drop_reasons[reason] > 0
    assert fw.faults == 0 and fw.fault_history == []
    # still tracking: the end error is that of the clean run, within a few millimetres
    assert _final_error(r) < _final_error(clean[0]) + 0.005


def test_a_duplicate_is_dropped_and_counted_by_both_nodes_and_changes_nothing(setup, clean):
    # the same frame twice has the same rolling counter: each receiver drops the second copy
    # and counts it (the firmware in FW_STATUS.DROPS and its trace's drops column, the
    # drive in its rejected counter), so the loop runs as if nothing had happened
    # on the control frames (the drive takes nothing else; PLANT_STATUS is not the firmware's)
    r, fw = _run(setup, {"dup": "0.05", "ids": "0x100,0x110,0x120"})
    c = r.link.counters()
    assert c["plant_to_fw"]["duplicated"] > 50 and c["fw_to_plant"]["duplicated"] > 50
    assert fw.drop_reasons["duplicate"] == c["plant_to_fw"]["duplicated"] == fw.drops
    assert r.plant.rx.bad_counter == c["fw_to_plant"]["duplicated"]
    assert r.torque_frames() == clean[0].torque_frames()
    from firmware_py.controller import TRACE_COLUMNS
    i = TRACE_COLUMNS.index("drops")
    assert r.fw_rows[-1][i] == fw.drops > r.fw_rows[0][i]


def test_silence_is_a_stale_fault_with_zero_torque_in_time(setup):
    t0, dt = 1.0, 0.3
    r, fw = _run(setup, {"silence": f"{t0}:{dt}"})
    assert fw.state == STATE_FAULT and fw.fault_history == [FAULT_STALE_ENCODER]
    period = r.sc.control_period_s
    plant = r.plant_rows
    silent_from = int(round(t0 / period))
    # the drive's watchdog zeroes the applied torque on the plant side during the silence
    wd_ticks = int(np.ceil(r.plant.plant.vehicle.watchdog_ms / 1e3 / period)) + 1
    zero_after = silent_from + wd_ticks
    assert all(rec.tau_r == 0 and rec.tau_l == 0 for rec in plant[zero_after:silent_from + 250])
    assert r.plant.summary()["watchdog_trips"] >= 1
    # after the silence the firmware answers, with zero torque: FAULT holds until a re-arm
    tq = r.torque_frames()
    assert tq[-100:] and all(d[2:6] == bytes(4) for d in tq[-100:])


def test_babbling_node_on_a_foreign_id_changes_nothing(setup, clean):
    r, fw = _run(setup, {"babble": "0x7ff:2000"})
    assert sum(f.count.babbled for f in r.link.faults.values()) > 1000
    assert r.torque_frames() == clean[0].torque_frames()
    # counted as frames of an id outside the protocol, apart from the protocol's frames for
    # other nodes (PLANT_STATUS)
    babbled = sum(f.count.babbled for f in r.link.faults.values())
    assert fw.foreign == babbled and fw.ignored == clean[1].ignored


def test_same_seed_same_faulty_run(setup):
    a, _ = _run(setup, {"drop": "0.02"}, seed=9)
    b, _ = _run(setup, {"drop": "0.02"}, seed=9)
    assert a.torque_frames() == b.torque_frames()
