"""A sample of sweep cases gives the same torque bytes through the sweep's in-process path as
the same case run by `hil run` over a real vcan0 (fw-node and plant-sim as processes).
Needs SocketCAN: `.venv/bin/hil sandbox -- .venv/bin/python -m pytest -m vcan
tests/test_sweep_vcan.py`. tests/test_hil_vcan.py proves it for the plain smoke scenario;
this covers what a sweep changes: drawn start offsets, noise, plant mismatch, pose seed, and
the classical gains put into the artifact."""

import pytest
from vcan_channels import CHANNEL

from hil.report import buslog
from hil.run import classical, runner
from hil.studies import sweep_cases
from specfmt.scenario import load_scenario

pytestmark = pytest.mark.vcan

SMOKE = "scenarios/short_smoke.toml"
VARY = "start.e_y=-0.1:0.1,start.e_theta=-0.3:0.3,noise.amplitude=0:0.04,mismatch.m=0.9:1.1"
# 500 ticks a case: a drawn start offset's transient, the noise, the mismatch and the gains
# all act from the first ticks on, and each tick of processes in a one-CPU guest is costly
DURATION_S = 0.5


@pytest.fixture(scope="module")
def table(paper_flut):
    return paper_flut


@pytest.mark.timeout(1200)   # an emulated (TCG) guest on a loaded host is slow
@pytest.mark.parametrize("index, mode", [(0, "fuzzy"), (1, "classical")])
def test_sweep_case_torques_in_process_equal_vcan(index, mode, table, tmp_path):
    case = sweep_cases.make_cases(2, 3, sweep_cases.parse_vary(VARY))[index]
    path = sweep_cases.write_case_scenario(SMOKE, case, tmp_path / "case.toml",
                                           duration_s=DURATION_S)
    res = runner.run_processes(path, mode, channel=CHANNEL, interface="socketcan",
                               table=table, out=tmp_path / "run", progress=False)
    msgs = buslog.read_log(tmp_path / "run" / "bus.log")
    # the loop's torques: one per WHEEL_ENC. After FINISHED a firmware still armed when
    # its stale-encoder guard runs out (the harness reads the bus seconds behind the nodes
    # on a loaded one-CPU guest, and disarms late) adds one zero torque: no part of the loop
    over_vcan = buslog.loop_torque_frames(msgs)
    assert not buslog.torques(msgs)[len(over_vcan):].any()

    sc = sweep_cases.apply_case(load_scenario(SMOKE), case, DURATION_S)
    art = runner.load_artifact(table)
    if mode == "classical":           # what simulate_inprocess does for scale 1
        art = classical.at_scale(art, 1.0)
    r, _, _ = runner.simulate(sc, mode, artifact=art, link="direct")
    faults = res["metrics"]["firmware_faults_seen"]
    assert faults == [] and res["metrics"]["ticks"] == sc.n_ticks, (faults, res["metrics"]["ticks"])
    assert len(over_vcan) == sc.n_ticks
    assert over_vcan == r.torque_frames()
