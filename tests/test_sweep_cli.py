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
