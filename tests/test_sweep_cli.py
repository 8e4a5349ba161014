"""`hil sweep` user errors: one clean line and exit status 2, before anything runs."""
from __future__ import annotations

from pathlib import Path

import pytest

from hil import cli

ROOT = Path(__file__).resolve().parent.parent
SMOKE = str(ROOT / "scenarios" / "short_smoke.toml")
LATERAL = str(ROOT / "scenarios" / "lateral_offset.toml")


@pytest.mark.parametrize("argv, message", [
    (["--scenario", "no/such.toml"], "no/such.toml"),
    (["--scenario", SMOKE, "--vary", "start.ey=0:1"], "unknown field 'start.ey'"),
    (["--scenario", SMOKE, "--vary", "start.e_y=1"], "expected A:B with two numbers"),
    (["--scenario", SMOKE, "--vary", "start.e_y"], "expected start.e_y=A:B"),
    (["--scenario", SMOKE, "--classical-scale", "4:1:3"], "need 0 < LO < HI"),
    (["--scenario", SMOKE, "--mc", "0"], "--mc: need at least 1 case"),
    (["--scenario", SMOKE, "--duration", "-1"], "--duration"),
    (["--scenario", LATERAL, "--vary", "noise.amplitude=0:0.1"], "no [disturbance.noise]"),
    (["--scenario", SMOKE, "--table", "no/such.flut"], "--table no/such.flut: no such file"),
    (["--scenario", SMOKE, "--controllers", "fuzzy,pid"], "--controllers: expected names"),
])
def test_user_errors_are_one_line(argv, message, capsys, tmp_path):
    rc = cli.main(["sweep", "--serial", "--quiet", "--out", str(tmp_path / "o"), *argv])
    err = capsys.readouterr().err
    assert rc == 2
    assert message in err
    assert "Traceback" not in err
    assert not (tmp_path / "o" / "runs.csv").exists()


def test_bad_spec_names_the_field_in_one_plain_line(capsys, tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text((ROOT / "specs" / "paper_fis.toml").read_text().replace("params", "parms", 1))
    rc = cli.main(["sweep", "--serial", "--quiet", "--out", str(tmp_path / "o"),
                   "--scenario", SMOKE, "--spec", str(bad)])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1
    assert f"lut-gen build {bad} failed: {bad}: inputs.ex.sets.S.parms: unknown field" in err


def test_unreachable_scheduler_is_a_user_error(capsys, tmp_path):
    table = tmp_path / "t.flut"
    table.write_bytes(b"not read before the cluster is there")
    rc = cli.main(["sweep", "--scenario", SMOKE, "--table", str(table), "--quiet",
                   "--scheduler", "tcp://127.0.0.1:1", "--connect-timeout", "1",
                   "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 2 and "--scheduler tcp://127.0.0.1:1: cannot connect" in err


def _slow_scenario(tmp_path):
    # 0.5 Hz: the plant would run it, the firmware's control period stops at 1 s
    text = (ROOT / "scenarios" / "short_smoke.toml").read_text()
    p = tmp_path / "slow.toml"
    p.write_text(text.replace("[run]\n", "[run]\ncontrol_rate_hz = 0.5\n").replace("rate_hz = 100", "rate_hz = 0.5"))
    return str(p)


@pytest.mark.parametrize("verb", ["sweep", "tune", "run", "attack"])
def test_a_control_rate_the_firmware_refuses_is_refused_at_load(verb, paper_flut, capsys, tmp_path):
    slow = _slow_scenario(tmp_path)
    extra = {"sweep": ["--serial", "--quiet", "--table", str(paper_flut)],
             "tune": ["--budget", "1"],
             "run": ["--interface", "virtual", "--table", str(paper_flut), "--no-progress"],
             "attack": ["--table", str(paper_flut)]}[verb]
    rc = cli.main([verb, "--scenario", slow, "--out", str(tmp_path / "o"), *extra])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and "Traceback" not in err, err
    assert f"{slow}: run.control_rate_hz: the firmware runs at 1 to 20000 Hz" in err and "got 0.5" in err
    assert not (tmp_path / "o").exists()


def test_a_classical_scale_beyond_the_firmware_calibration_is_refused(paper_flut, capsys, tmp_path):
    # the paper's kd 30 at a scale of 1e9 is 3e10, past the firmware's calibration range
    # (|gain| < 2^31 in Q16): every run at it failed, one by one, after the sweep started
    rc = cli.main(["sweep", "--serial", "--quiet", "--out", str(tmp_path / "o"), "--scenario", SMOKE,
                   "--mc", "1", "--table", str(paper_flut), "--classical-scale", "1:1e9:2"])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and "Traceback" not in err, err
    assert "--classical-scale: HI 1e+09 takes kc_x 20 to 2e+10, beyond the firmware's calibration" in err
    assert not (tmp_path / "o" / "runs.csv").exists()
