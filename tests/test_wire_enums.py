"""The enumerated wire values, against protocol/robot.dbc's VAL_ tables: the firmware keeps
its own constants (it reads no file), checked here; the plant and the harness take theirs
from the DBC (specfmt.dbc), and this checks they got them."""
from __future__ import annotations

from pathlib import Path

import cantools

from firmware_py import controller as ctl
from firmware_py import wire as fw_wire
from hil.bus import wire as hil_wire
from plant_sim import wire as plant_wire
from specfmt import dbc

# read here without specfmt, so a wrong loader cannot agree with itself
DB = cantools.database.load_file(str(Path(__file__).resolve().parent.parent / "protocol" /
                                     "robot.dbc"))


def val(frame, signal):
    sig = DB.get_message_by_name(frame).get_signal_by_name(signal)
    return {str(n): int(v) for v, n in sig.choices.items()}


def test_firmware_states_modes_commands_and_faults_are_the_dbcs():
    assert val("FW_STATUS", "STATE") == {n: i for i, n in enumerate(ctl.STATE_NAMES)}
    assert (ctl.STATE_DISARMED, ctl.STATE_ARMED, ctl.STATE_FAULT) == tuple(
        val("FW_STATUS", "STATE")[n] for n in ("DISARMED", "ARMED", "FAULT"))
    assert val("FW_STATUS", "FAULT") == {n: i for i, n in enumerate(ctl.FAULT_NAMES)}
    for mode_frame in ("FW_CMD", "FW_STATUS"):
        assert val(mode_frame, "MODE") == {n.upper(): i for i, n in enumerate(ctl.MODE_NAMES)}
    assert (ctl.MODE_FUZZY, ctl.MODE_CLASSICAL) == (val("FW_CMD", "MODE")["FUZZY"],
                                                    val("FW_CMD", "MODE")["CLASSICAL"])
    assert (ctl.CMD_DISARM, ctl.CMD_ARM, ctl.CMD_REARM, ctl.CMD_RESET_REF) == tuple(
        val("FW_CMD", "CMD")[n] for n in ("DISARM", "ARM", "REARM", "RESET_REF"))


def test_firmware_frame_ids_are_the_dbcs():
    for msg in DB.messages:
        assert getattr(fw_wire, msg.name) == msg.frame_id, msg.name


def test_plant_and_harness_values_come_from_the_dbc():
    fw_state = val("FW_STATUS", "STATE")
    plant_state = val("PLANT_STATUS", "STATE")
    for side in (plant_wire, hil_wire):
        assert (side.FW_DISARMED, side.FW_ARMED, side.FW_FAULT) == tuple(
            fw_state[n] for n in ("DISARMED", "ARMED", "FAULT"))
        assert (side.PLANT_IDLE, side.PLANT_RUNNING, side.PLANT_FINISHED) == tuple(
            plant_state[n] for n in ("IDLE", "RUNNING", "FINISHED"))
    assert hil_wire.MODES == {"fuzzy": 0, "classical": 1} == {
        k.lower(): v for k, v in val("FW_CMD", "MODE").items()}
    assert hil_wire.FAULT_NAMES == tuple(sorted(val("FW_STATUS", "FAULT"),
                                                key=val("FW_STATUS", "FAULT").get))
    for name in ("FW_CMD", "TORQUE_CMD", "WHEEL_ENC", "POSE_FIX", "FW_STATUS", "PLANT_STATUS"):
        assert getattr(plant_wire, name) == DB.get_message_by_name(name).frame_id


def test_one_dbc_loader():
    assert plant_wire.database() is hil_wire.database() is dbc.database()
