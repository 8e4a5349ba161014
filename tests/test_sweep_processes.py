"""A sample of sweep cases gives the same torque bytes through the sweep's in-process path as
the same case run by `hil run` over a bus (fw-node and plant-sim as processes).
tests/test_hil_vcan.py proves it for the plain smoke scenario; this covers what a sweep
changes: drawn start offsets, noise, plant mismatch, pose seed, and the classical gains put
into the artifact. That equality is the processes', not the bus's: both cases run over
python-can's udp_multicast in a network namespace (tests/two_buses.py) at native speed.
Where a process start and every tick cost an emulated guest dearly, over vcan they would
prove again what test_hil_vcan's lockstep run proves: that the same fw-node and plant-sim
speak SocketCAN and give the in-process torques."""
import json

import pytest
from two_buses import hil_run, run

from hil.report import buslog
from hil.run import classical, runner
from hil.studies import sweep_cases
from specfmt.scenario import load_scenario

SMOKE = "scenarios/short_smoke.toml"
VARY = "start.e_y=-0.1:0.1,start.e_theta=-0.3:0.3,noise.amplitude=0:0.04,mismatch.m=0.9:1.1"
# 500 ticks a case: a drawn start offset's transient, the noise, the mismatch and the gains
# all act from the first ticks on
DURATION_S = 0.5


@pytest.fixture(scope="module")
def table(paper_flut):
    return paper_flut


def _over_processes(path, mode: str, table, out) -> dict:
    """The case's run by fw-node and plant-sim as processes over udp_multicast: its metrics."""
    r = run(*hil_run("udp", path, out, table, "--mode", mode), timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    return json.loads((out / "metrics.json").read_text())


@pytest.mark.parametrize("index, mode", [(0, "fuzzy"), (1, "classical")])
def test_sweep_case_torques_in_process_equal_over_processes(index, mode, table, tmp_path):
    case = sweep_cases.make_cases(2, 3, sweep_cases.parse_vary(VARY))[index]
    path = sweep_cases.write_case_scenario(SMOKE, case, tmp_path / "case.toml",
                                           duration_s=DURATION_S)
    m = _over_processes(path, mode, table, tmp_path / "run")
    msgs = buslog.read_log(tmp_path / "run" / "bus.log")
    # the loop's torques: one per WHEEL_ENC. After FINISHED a firmware still armed when
    # its stale-encoder guard runs out (the harness reads the bus seconds behind the nodes
    # on a loaded machine, and disarms late) adds one zero torque: no part of the loop
    over_bus = buslog.loop_torque_frames(msgs)
    assert not buslog.torques(msgs)[len(over_bus):].any()

    sc = sweep_cases.apply_case(load_scenario(SMOKE), case, DURATION_S)
    art = runner.load_artifact(table)
    if mode == "classical":           # what simulate_inprocess does for scale 1
        art = classical.at_scale(art, 1.0)
    r, _, _ = runner.simulate(sc, mode, artifact=art, link="direct")
    faults = m["firmware_faults_seen"]
    assert faults == [] and m["ticks"] == sc.n_ticks, (faults, m["ticks"])
    assert len(over_bus) == sc.n_ticks
    assert over_bus == r.torque_frames()
