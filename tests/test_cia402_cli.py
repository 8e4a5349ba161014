"""The cia402 profile behind the command lines: fw-node --profile cia402 refuses what cannot
work with a clear message, hil refuses the in-process loop for it, and hil's bus-log
figures of a cia402 run (loop window, bus load, round trips) come from SYNC."""
from __future__ import annotations

import can
import pytest

from firmware_py import node as fw_node
from hil.report import buslog
from hil import cli as hil_cli
from hil.bus import wire as hil_wire

from test_cia402_support import SMOKE


def test_fw_node_refuses_node_ids_that_collide_with_the_harness(capsys, paper_flut):
    rc = fw_node.main(["--profile", "cia402", "--node-ids", "1,2", "--table",
                       str(paper_flut), "--interface", "virtual", "--channel", "t-cia"])
    err = capsys.readouterr().err
    assert rc == 2
    assert "REF_SEG_B" in err and "0x201" in err and "Traceback" not in err


def test_fw_node_refuses_a_bad_polarity_as_a_usage_error(capsys, paper_flut):
    with pytest.raises(SystemExit) as exc:
        fw_node.main(["--profile", "cia402", "--polarity", "1,2", "--table", str(paper_flut)])
    assert exc.value.code == 2
    assert "--polarity must be two integers" in capsys.readouterr().err


def test_fw_node_cia402_needs_a_table(capsys):
    rc = fw_node.main(["--profile", "cia402", "--allow-no-table", "--interface", "virtual",
                       "--channel", "t-cia"])
    assert rc == 2 and "needs a usable table" in capsys.readouterr().err


@pytest.mark.parametrize("cmd", ["run", "compare"])
def test_hil_cia402_needs_processes(cmd, capsys):
    rc = hil_cli.main([cmd, "--profile", "cia402", "--scenario", str(SMOKE),
                       "--interface", "virtual"])
    assert rc == 2 and "needs socketcan" in capsys.readouterr().err


def _msg(t, cid, data=b""):
    return can.Message(timestamp=t, arbitration_id=cid, data=data, is_extended_id=False)


def _status(t, state):
    return _msg(t, hil_wire.frame_id(hil_wire.PLANT_STATUS), bytes((0, state << 4, 0, 0, 0, 0, 0, 0)))


def test_bus_log_figures_of_a_cia402_run():
    """Two ticks: SYNC of tick 0 (then RUNNING), SYNC 1, SYNC 2 (then FINISHED)."""
    rpdo = bytes(4)
    log = [_msg(0.0, 0x080), _msg(0.1, 0x182, bytes(6)), _msg(0.2, 0x183, bytes(6)),
           _msg(0.3, 0x202, rpdo), _msg(0.4, 0x203, rpdo), _status(0.45, 1),
           _msg(1.0, 0x080), _msg(1.1, 0x182, bytes(6)), _msg(1.2, 0x183, bytes(6)),
           _msg(1.3, 0x202, rpdo), _msg(1.5, 0x203, rpdo),
           _msg(2.0, 0x080), _status(2.05, 2), _msg(2.1, 0x182, bytes(6))]
    assert [m.timestamp for m in buslog.cia402_loop_syncs(log)] == [1.0, 2.0]
    assert buslog.running_window(log) == (1.0, 2.0)
    lat = buslog.round_trip_latencies(log)
    assert list(lat.round(6)) == [0.4, 0.5]
    load = buslog.bus_load_per_tick(log, 2, 0.001)
    # frames of ticks 0 and 1: from the first SYNC up to (not with) the third
    assert load["frames_per_tick"] == 11 / 2
    assert load["bus_load"] == pytest.approx(load["bits_per_tick"] / 1000)


@pytest.mark.parametrize("clock", ["lockstep", "realtime"])
def test_hil_gives_every_wall_clock_guard_of_the_profile_the_locksteps_slack(clock):
    """In lockstep the drives' answers pace the SYNCs, and a loaded one-CPU guest makes a
    cycle last 100 ms: the ARM's wait for the drives to enable (a controlword a cycle) gets
    the same slack as the wait for a cycle's TPDOs, and the stale check longer, where the
    500 ms default faulted the firmware DRIVE before its first tick. On the clock the
    profile's own defaults hold."""
    from firmware_py import cia402
    from firmware_py import controller as ctl
    from hil.run import runner
    from specfmt.scenario import load_scenario
    from test_fw_support import FakeArtifact
    sc = load_scenario(SMOKE)
    fw_flags, _ = runner.cia402_flags(sc, clock, runner.LOCKSTEP_TIMEOUT_MS)
    args = fw_node.build_parser().parse_args(
        ["--table", "t.flut", *runner.firmware_flags(sc, clock), *fw_flags])
    core = ctl.Firmware(None, None, artifact=FakeArtifact())
    cfg = cia402.config_from_args(args, core.cal)
    default = cia402.Cia402Config()
    if clock == "realtime":
        assert (cfg.enable_timeout_us, cfg.tpdo_timeout_us) == (default.enable_timeout_us,
                                                                default.tpdo_timeout_us)
        return
    slack_us = 10 * runner.LOCKSTEP_TIMEOUT_MS * 1000
    assert cfg.enable_timeout_us == cfg.tpdo_timeout_us == slack_us
    assert args.stale_ticks * cfg.period_us > slack_us
