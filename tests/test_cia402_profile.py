"""The emulated drive's CiA 402 table (plant_sim.cia402_profile) against the standard, the
EDS and canopen, and the two sides of the bus against each other: the firmware decodes the
statusword the drive encodes with its own, independent table, state by state."""
from __future__ import annotations

import ast
from pathlib import Path

import canopen
import pytest
from canopen.profiles.p402 import State402

from firmware_py import cia402 as fw
from plant_sim import cia402_profile as dp
from plant_sim.cia402_drive import DEFAULT_EDS

NODE = 4

# CiA 402 (IEC 61800-7-201), statusword of each device-control state: bits 0-3, 5, 6 as the
# standard's table gives them (x = don't care taken as 0), plus bit 4 (voltage enabled)
# where the power stage is on and bit 9 (remote).
STANDARD_STATUSWORD = {
    "NOT READY TO SWITCH ON": 0b0000_0000 | 0x200,
    "SWITCH ON DISABLED":     0b0100_0000 | 0x200,
    "READY TO SWITCH ON":     0b0010_0001 | 0x210,
    "SWITCHED ON":            0b0010_0011 | 0x210,
    "OPERATION ENABLED":      0b0010_0111 | 0x210,
    "QUICK STOP ACTIVE":      0b0000_0111 | 0x210,
    "FAULT REACTION ACTIVE":  0b0000_1111 | 0x210,
    "FAULT":                  0b0000_1000 | 0x210,
}


@pytest.fixture(scope="module")
def od():
    return canopen.import_od(str(DEFAULT_EDS), node_id=NODE)


def test_statusword_table_is_the_standards():
    assert dp.STATUSWORD_OF == STANDARD_STATUSWORD
    assert set(dp.STATES) == set(State402.SW_MASK)


def test_each_statusword_identifies_its_state_in_canopens_table():
    for state, sw in dp.STATUSWORD_OF.items():
        hits = [s for s, (mask, value) in State402.SW_MASK.items() if sw & mask == value]
        assert hits == [state], (state, hex(sw), hits)


def test_the_firmware_decodes_every_state_the_drive_reports():
    """The cross-check HIL relies on: the drive's encoding, the firmware's decoding."""
    for state, sw in dp.STATUSWORD_OF.items():
        assert fw.STATE_NAMES[fw.decode_statusword(sw)] == state
        assert fw.STATUSWORD_OF[fw.STATE_NAMES.index(state)] == sw


def test_controlword_commands_are_the_standards():
    assert (dp.CW_QUICK_STOP, dp.CW_SHUTDOWN, dp.CW_SWITCH_ON, dp.CW_ENABLE_OPERATION,
            dp.CW_FAULT_RESET) == (0x02, 0x06, 0x07, 0x0F, 0x80)
    assert dp.MODE_CST == 10


@pytest.mark.parametrize("index,name", [
    (dp.MODES_OF_OPERATION, "Modes of operation"), (dp.MODES_DISPLAY, "Modes of operation display"),
    (dp.MAX_TORQUE, "Max torque"), (dp.RATED_TORQUE, "Motor rated torque")])
def test_object_indexes_are_the_eds_objects(od, index, name):
    assert od[index].name == name


def test_encoder_resolution_and_tpdo2_comm_objects(od):
    assert od[dp.ENCODER_RESOLUTION][1].name == "Encoder increments"
    assert od[dp.TPDO2_COMM][2].name.lower().startswith("transmission type")


def test_cob_id_bases_are_the_eds_and_canopens(od):
    assert od[0x1400][1].default == dp.RPDO1_BASE + NODE
    assert od[0x1800][1].default == dp.TPDO1_BASE + NODE
    assert od[0x1801][1].default == dp.TPDO2_BASE + NODE
    assert od[0x1005].default == dp.SYNC_ID
    node = canopen.LocalNode(NODE, od)
    assert node.sdo.rx_cobid == dp.SDO_RX_BASE + NODE
    assert dp.HEARTBEAT_BASE == 0x700 and dp.NMT_ID == 0


def test_plant_sim_imports_nothing_from_firmware_py():
    root = Path(__file__).resolve().parent.parent / "plant_sim"
    bad = []
    for path in sorted(root.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module or ""] if isinstance(node, ast.ImportFrom) and not node.level
                     else [])
            bad += [f"{path.name}: {n}" for n in names if n.split(".")[0] == "firmware_py"]
    assert bad == []
