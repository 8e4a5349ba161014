"""Faults with both nodes as processes over vcan (inside the sandbox): a faulty segment
between them (hil gateway, vcan0 <-> vcan1). A node killed mid-run: tests/test_partial_runs.py."""
import csv
import re

import pytest
from short_runs import smoke_copy
from vcan_channels import CHANNEL, PEER

from hil.run import runner
from specfmt.scenario import load_scenario

pytestmark = pytest.mark.vcan
# 500 ticks, not short_smoke's 2000: ~550 frames from the plant, ~11 of them corrupted at
# 2 %, WHEEL_ENC among them; what the test asserts (corrupted frames dropped on their CRC,
# no tick missing for any other reason, the run complete) shows in those
DURATION_S = 0.5


@pytest.mark.timeout(1200)   # an emulated (TCG) guest on a loaded host is slow
def test_corrupting_gateway_frames_are_rejected_and_the_run_completes(paper_flut, tmp_path):
    # the plant waits 250 ms for a tick's torque, not the faulty lockstep's 50 ms: with 50 ms
    # a starved one-CPU guest timed out 1312 of 2000 ticks, the firmware fell 16 WHEEL_ENC
    # behind, where its 4-bit counter wraps, and faulted ENCODER_JUMP on a gap it could not
    # count; what this test is about is the corrupted frames, not the machine's speed
    scenario = smoke_copy(tmp_path, DURATION_S)
    n = load_scenario(scenario).n_ticks
    res = runner.run_processes(str(scenario), "fuzzy", table=paper_flut, out=tmp_path, progress=False,
                               channel=CHANNEL, plant_channel=PEER, lockstep_timeout_ms=250,
                               faults={"corrupt": "0.02", "seed": "3"})
    m = res["metrics"]
    assert not m.get("firmware_faults_seen")
    fw_rows = list(csv.DictReader(open(tmp_path / "fw_trace.csv")))
    plant_rows = list(csv.DictReader(open(tmp_path / "plant_trace.csv")))
    assert len(plant_rows) == n
    # corrupted WHEEL_ENC frames never reached a control tick (the firmware dropped them on
    # their CRC), so there are fewer fw ticks; how many fewer is the machine's as much as
    # the faults': a loaded guest's plant times ticks out, and a firmware behind on the bus
    # runs only the newest WHEEL_ENC of its backlog (the older ones superseded). What
    # holds: no tick is missing but for those two reasons.
    summary = (tmp_path / "fw-node.out").read_text()
    drops = int(re.search(r"drops=(\d+)", summary).group(1))
    superseded = int(re.search(r"superseded=(\d+)", summary).group(1))
    gw = (tmp_path / "gateway.out").read_text()
    assert '"corrupted"' in gw
    corrupted = m["bus_faults"]["plant_to_fw"]["corrupted"]
    assert 0 < drops <= corrupted       # the firmware's side sees the plant's frames only
    assert n - corrupted - superseded <= len(fw_rows) < n
    # the gateway's counters are the run's, named as in process; the log's shortfall is the
    # faults', not a recorder that missed frames
    assert m["bus_faults"]["plant_to_fw"]["corrupted"] > 0
    assert m["bus_log"]["complete"] is None
    # every tick of the run is in the merged trace, and it completed
    assert m["ticks"] == n and m["end"]["ended"] == "completed"
