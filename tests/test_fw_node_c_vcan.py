"""fw-node-c end to end over vcan: `hil run --firmware c` and `--firmware py` on the same
scenario in lockstep give the same torque frames on the bus and the same firmware trace,
byte for byte. Needs SocketCAN:
`hil sandbox -- .venv/bin/python -m pytest -m vcan tests/test_fw_node_c_vcan.py`.

500 ticks of short_smoke's start: that fw-node-c speaks SocketCAN as fw-node does shows in
them (each tick of the Python twin costs milliseconds of a one-CPU guest); the whole
2000-tick run, trace for trace, is tests/test_fw_node_c_udp.py's, over python-can's
udp_multicast at native speed."""
import pytest
from short_runs import smoke_copy
from vcan_channels import CHANNEL

from hil.cli import main as hil_main
from hil.report import buslog
from specfmt.scenario import load_scenario

pytestmark = pytest.mark.vcan

DURATION_S = 0.5


def _run(firmware, scenario, table, out):
    rc = hil_main(["run", "--scenario", str(scenario), "--mode", "fuzzy", "--firmware", firmware,
                   "--interface", "socketcan", "--channel", CHANNEL, "--table", str(table),
                   "--out", str(out), "--no-progress"])
    assert rc == 0
    return buslog.loop_torque_frames(buslog.read_log(out / "bus.log"))


def test_fw_node_c_over_vcan_answers_as_fw_node(paper_flut, tmp_path):
    scenario = smoke_copy(tmp_path, DURATION_S)
    c = _run("c", scenario, paper_flut, tmp_path / "c")
    py = _run("py", scenario, paper_flut, tmp_path / "py")
    assert len(c) == load_scenario(scenario).n_ticks
    assert c == py
    assert (tmp_path / "c" / "fw_trace.csv").read_bytes() == \
        (tmp_path / "py" / "fw_trace.csv").read_bytes()
    assert "fw-node-c: ticks=" in (tmp_path / "c" / "fw-node.out").read_text()
