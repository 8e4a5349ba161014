"""hil run end to end with fw-node and plant-sim as separate processes: over a real vcan
(SocketCAN: `hil sandbox -- .venv/bin/python -m pytest -m vcan tests/test_hil_vcan.py`), and
over python-can's udp_multicast in a network namespace (tests/two_buses.py), which every
machine has. The whole short_smoke run, whose tracking converges, goes over udp_multicast
at native speed; over vcan, where each tick of the Python nodes costs milliseconds of a
one-CPU guest, its first 500 ticks: what is SocketCAN's (the recorder's log of the run,
the torques as in process) shows in those. The real-time run is vcan's alone."""
import json
import re
from pathlib import Path

import numpy as np
import pytest
from short_runs import smoke_copy
from two_buses import BUSES, hil_run, run
from vcan_channels import CHANNEL

from hil.report import buslog, trace as trace_mod
from hil.run import runner
from specfmt.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent
SMOKE = "scenarios/short_smoke.toml"
VCAN_RUN_S = 0.5


@pytest.fixture(scope="module")
def table(paper_flut):
    """Built fresh from the spec once per session (conftest)."""
    return paper_flut


@pytest.fixture(scope="module", params=BUSES)
def lockstep_run(request, table, tmp_path_factory):
    """(scenario, out, metrics) of a fuzzy lockstep run over processes on the bus."""
    out = tmp_path_factory.mktemp("run")
    if request.param == "vcan":
        scenario = smoke_copy(out, VCAN_RUN_S)
        res = runner.run_processes(str(scenario), "fuzzy", channel=CHANNEL,
                                   interface="socketcan", table=table, out=out / "run",
                                   progress=False)
        return scenario, out / "run", res["metrics"]
    r = run(*hil_run("udp", SMOKE, out / "run", table), timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    return SMOKE, out / "run", json.loads((out / "run" / "metrics.json").read_text())


def test_lockstep_over_processes_tracks_and_the_bus_log_matches_the_trace(lockstep_run):
    scenario, out, m = lockstep_run
    sc = load_scenario(scenario)
    assert m["ticks"] == sc.n_ticks
    assert m["timing"]["deadline_misses"] == 0
    assert m["firmware_faults_seen"] == []
    assert m["bus_log"]["complete"]          # the recorder saw every tick
    tr = trace_mod.read_csv(out / "trace.csv")
    if sc.n_ticks == load_scenario(SMOKE).n_ticks:
        # the whole run: tracking converges, the start-up error is pulled back and e_y
        # stays small
        peak = m["tracking"]["e_x"]["peak"]
        assert 0.005 < peak < 0.05
        assert np.abs(tr["ex"][-200:]).max() < 0.3 * peak
    assert np.abs(tr["ey"]).max() < 0.005
    for name in ("bus.log", "bus.blf", "trace.csv", "metrics.json"):
        assert (out / name).stat().st_size > 0
    # the candump log decodes with cantools to exactly the torques the firmware traced
    tau = buslog.torques(buslog.read_log(out / "bus.log"), loop_only=True)
    fw = trace_mod.read_csv(out / "fw_trace.csv")
    assert tau.shape[0] == len(fw["tick"]) == sc.n_ticks
    np.testing.assert_allclose(tau[:, 0], fw["tau_r"] / 65536, atol=0.5e-3 + 1e-9)
    np.testing.assert_allclose(tau[:, 1], fw["tau_l"] / 65536, atol=0.5e-3 + 1e-9)
    assert m["bus"]["bus_load"] < 0.35


def test_processes_give_the_in_process_virtual_bus_torque_bytes(lockstep_run, table):
    scenario, out, _ = lockstep_run
    over_bus = buslog.loop_torque_frames(buslog.read_log(out / "bus.log"))
    r, _, _ = runner.simulate(load_scenario(scenario), "fuzzy", table=table, link="virtual")
    assert over_bus == r.torque_frames()


# The real-time run's firmware with its wall-clock guards out of reach: on a starved machine
# (a one-CPU guest beside other work) the WHEEL_ENC stream falls 50 periods behind fw-node's
# clock within a few ticks, and it faulted ENCODER_LAG (the guard doing its job, tested in
# test_fw_controller), sometimes before its first traced tick ("the run produced no ticks"),
# and went silent, so that a plant still catching up on the wall clock gave up on it after
# 5 s ("no valid TORQUE_CMD"), as it would on a firmware starved that long before its
# first tick (a load average of 28 beside the guest). What this test is about is the plant's count
# of its misses: with the guards off the firmware answers every WHEEL_ENC it takes, late or
# not, the plant waits a minute for a silent one (the give-up itself is
# test_partial_runs's), and ticks on the wall clock to its end whatever the machine's load.
REALTIME_FIRMWARE = "\n[firmware]\nlag_ticks = 0\nstale_ticks = 1000000\n"
REALTIME_GIVE_UP_S = 60.0


@pytest.mark.vcan
def test_realtime_run_reports_its_misses(table, tmp_path, monkeypatch):
    """On the wall clock at 1 kHz: how many ticks the Python nodes miss depends on the
    machine (a UML guest on a shared host misses most). What must hold: the run completes,
    and metrics.json counts exactly the misses the plant itself reported."""
    scenario = tmp_path / "realtime.toml"
    scenario.write_text((ROOT / SMOKE).read_text() + REALTIME_FIRMWARE)
    sc = load_scenario(scenario)
    monkeypatch.setattr(runner, "PLANT_GIVE_UP_S", REALTIME_GIVE_UP_S)
    res = runner.run_processes(str(scenario), "fuzzy", clock="realtime", channel=CHANNEL,
                               interface="socketcan", table=table, out=tmp_path / "run",
                               progress=False)
    m = res["metrics"]
    misses = m["timing"]["deadline_misses"]
    print(f"realtime: {misses} misses in {m['plant_ticks']} ticks (firmware ran "
          f"{m['firmware_ticks']}, faults {m['firmware_faults_seen']}), round trip p50 "
          f"{m['timing']['latency_p50_s']} s, p99 {m['timing']['latency_p99_s']} s")
    assert m["plant_ticks"] == sc.n_ticks
    said = re.search(r"(\d+) misses", (tmp_path / "run" / "plant-sim.out").read_text())
    assert said is not None and int(said.group(1)) == misses
    # every tick was either answered in time or counted (the latencies are the answered ones)
    assert m["timing"]["n"] + misses >= m["plant_ticks"] - 1
