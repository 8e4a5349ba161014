"""fw-node-c end to end over vcan: `hil run --firmware c` and `--firmware py` on the same
scenario in lockstep give the same torque frames on the bus and the same firmware trace,
byte for byte. Needs SocketCAN:
`hil sandbox -- .venv/bin/python -m pytest -m vcan tests/test_fw_node_c_vcan.py`."""
import pytest

from hil.report import buslog
from hil.cli import main as hil_main
from specfmt.scenario import load_scenario

pytestmark = pytest.mark.vcan

SMOKE = "scenarios/short_smoke.toml"


def _run(firmware, table, out):
    rc = hil_main(["run", "--scenario", SMOKE, "--mode", "fuzzy", "--firmware", firmware,
                   "--interface", "socketcan", "--channel", "vcan0", "--table", str(table),
                   "--out", str(out), "--no-progress"])
    assert rc == 0
    return buslog.loop_torque_frames(buslog.read_log(out / "bus.log"))


def test_fw_node_c_over_vcan_answers_as_fw_node(paper_flut, tmp_path):
    c = _run("c", paper_flut, tmp_path / "c")
    py = _run("py", paper_flut, tmp_path / "py")
    assert len(c) == load_scenario(SMOKE).n_ticks
    assert c == py
    assert (tmp_path / "c" / "fw_trace.csv").read_bytes() == \
        (tmp_path / "py" / "fw_trace.csv").read_bytes()
    assert "fw-node-c: ticks=" in (tmp_path / "c" / "fw-node.out").read_text()
