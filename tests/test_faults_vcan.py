"""Faults with both nodes as processes over vcan (inside the sandbox): a faulty segment
between them (hil gateway, vcan0 <-> vcan1), and a firmware killed mid-run."""
import csv

import pytest

from hil import runner
from hil.errors import UserError

pytestmark = pytest.mark.vcan
SMOKE = "scenarios/short_smoke.toml"


@pytest.mark.timeout(1200)   # an emulated (TCG) guest on a loaded host is slow
def test_corrupting_gateway_frames_are_rejected_and_the_run_completes(paper_flut, tmp_path):
    res = runner.run_processes(SMOKE, "fuzzy", table=paper_flut, out=tmp_path, progress=False,
                               faults={"corrupt": "0.02", "seed": "3"})
    m = res["metrics"]
    assert not m.get("firmware_faults_seen")
    fw_rows = list(csv.DictReader(open(tmp_path / "fw_trace.csv")))
    plant_rows = list(csv.DictReader(open(tmp_path / "plant_trace.csv")))
    assert len(plant_rows) == 2000
    # corrupted WHEEL_ENC frames never reached a control tick, so there are fewer fw ticks
    assert 1900 < len(fw_rows) < 2000
    gw = (tmp_path / "gateway.out").read_text()
    assert '"corrupted"' in gw


@pytest.mark.timeout(1200)   # an emulated (TCG) guest on a loaded host is slow
def test_killed_firmware_leaves_the_plant_unpowered_and_is_reported(paper_flut, tmp_path):
    with pytest.raises(UserError, match="fw-node exited early"):
        runner.run_processes(SMOKE, "fuzzy", table=paper_flut, out=tmp_path, progress=False,
                             kill_fw_at_s=0.5)
    rows = list(csv.DictReader(open(tmp_path / "plant_trace.csv")))
    assert 450 < len(rows) < 2000                      # stopped mid-run, not at the end
    last_cmd = max(i for i, r in enumerate(rows) if r["tau_r_cmd"] != "nan")
    assert float(rows[-1]["tau_r"]) == 0.0 and float(rows[-1]["tau_l"]) == 0.0
    # zero within the drive watchdog (20 ms = 20 ticks) of the last command, plus one tick
    assert len(rows) - 1 - last_cmd <= 21
