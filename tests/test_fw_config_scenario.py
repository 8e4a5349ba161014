"""hil.run.fw_config builds the firmware's FirmwareConfig from a scenario directly: the same
config a fw-node process parses from the flags the harness gives it, and a bad [firmware]
value is one UserError naming the scenario and the key."""
from __future__ import annotations

from pathlib import Path

import pytest

from firmware_py import node
from hil.run import fw_config, runner
from hil.errors import UserError
from specfmt.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent
SCENARIOS = sorted((ROOT / "scenarios").glob("*.toml"))
SMOKE = ROOT / "scenarios" / "short_smoke.toml"


def via_fw_node(sc, mode, clock):
    args = node.build_parser().parse_args(["--mode", mode, *runner.firmware_flags(sc, clock)])
    return node.config_from_args(args)


@pytest.mark.parametrize("path", SCENARIOS, ids=lambda p: p.stem)
@pytest.mark.parametrize("clock", ["lockstep", "realtime"])
def test_the_direct_config_is_the_processs(path, clock):
    sc = load_scenario(path)
    for mode in ("fuzzy", "classical"):
        assert fw_config.firmware_config(sc, mode, clock) == via_fw_node(sc, mode, clock)


def with_firmware(tmp_path, table: str):
    p = tmp_path / "s.toml"
    p.write_text(SMOKE.read_text() + "\n[firmware]\n" + table)
    return load_scenario(p)


def test_every_kind_of_key_reaches_the_config(tmp_path):
    sc = with_firmware(tmp_path, "pose_gain = 0.5\npose_gain_theta_q16 = 1000\nstale_ticks = 7\n"
                                 "tracking_window_mm = 0\nlag_ticks = 3\n")
    cfg = fw_config.firmware_config(sc, "classical")
    assert (cfg.pose_gain_q16, cfg.pose_gain_theta_q16, cfg.stale_ticks, cfg.tracking_window_mm,
            cfg.lag_ticks, cfg.mode) == (32768, 1000, 7, 0, 3, 1)
    assert cfg == via_fw_node(sc, "classical", "lockstep")
    lock = fw_config.firmware_config(with_firmware(tmp_path, "speed_window = 8\n"), "fuzzy")
    assert lock.stale_ticks == 4000 and lock.lag_ticks == 0     # the lockstep's own guards


@pytest.mark.parametrize("table, words", [
    ("stale_ticks = 0\n", ["stale_ticks", "1..1000000"]),
    ("speed_window = 2.5\n", ["speed_window", "2.5"]),
    ("pose_gain = 1.5\n", ["pose_gain", "0..1"]),
    ("pose_gain = 0.5\npose_gain_q16 = 100\n", ["pose_gain", "not both"]),
    ("stale_tick = 5\n", ["stale_tick", "not a fw-node setting"]),
])
def test_a_bad_value_names_the_scenario_and_the_key(tmp_path, table, words):
    sc = with_firmware(tmp_path, table)
    with pytest.raises(UserError) as e:
        fw_config.firmware_config(sc, "fuzzy")
    msg = str(e.value)
    assert msg.startswith(f"{sc.path}: [firmware] ") and all(w in msg for w in words), msg
    assert "\n" not in msg


def test_the_oracle_reads_the_firmwares_defaults_and_codes():
    from firmware_py import codes, config, stop
    from hil.studies import oracle
    d = config.FirmwareConfig()
    est, sup = oracle.EstimatorConfig(), oracle.SupervisionConfig()
    assert est.pose_gain * 65536 == d.pose_gain_q16 and est.speed_window == d.speed_window
    assert sup.window_m * 1000 == d.tracking_window_mm and sup.stop_timeout_s * 1000 == d.stop_timeout_ms
    assert (oracle.FAULT_TRACKING_LOST, oracle.FAULT_OVERSPEED, oracle.FAULT_ENCODER_JUMP) == (
        codes.FAULT_TRACKING_LOST, codes.FAULT_OVERSPEED, codes.FAULT_ENCODER_JUMP)
    assert oracle._STILL_TICKS == stop.STILL_TICKS


def test_the_settings_named_are_fw_nodes_flags(monkeypatch):
    """Every fw-node flag (its --help) is a FirmwareConfig field, a decimal gain, a flag of
    the process (hil.run.fw_config.PROCESS_FLAGS) or one the harness sets itself (mode, ref-end),
    and every name the harness accepts is a flag: a flag added to fw-node without a place
    here, or a name here fw-node lost, fails."""
    import dataclasses
    import re

    from firmware_py.config import FirmwareConfig
    monkeypatch.setenv("COLUMNS", "10000")        # no flag broken over two lines
    flags = set(re.findall(r"--([a-z0-9][a-z0-9-]*)", node.build_parser().format_help()))
    flags = {f.replace("-", "_") for f in flags} - {"help"}
    fields = {f.name for f in dataclasses.fields(FirmwareConfig)} - {"mode", "ref_end"}
    named = fields | set(fw_config.DECIMAL_GAINS) | fw_config.PROCESS_FLAGS
    assert flags - {"mode", "ref_end"} == named
    assert not fw_config.PROCESS_FLAGS & (fields | set(fw_config.DECIMAL_GAINS))


def test_a_process_flag_in_the_firmware_table_leaves_the_config_alone(tmp_path):
    sc = with_firmware(tmp_path, "velocity_every = 5\n")
    assert fw_config.firmware_config(sc, "fuzzy") == fw_config.firmware_config(
        with_firmware(tmp_path, ""), "fuzzy")
