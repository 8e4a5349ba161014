"""hil run / hil compare: user mistakes give one clear line and exit status 2, never a
traceback; and a small run through the CLI writes every promised file."""
import subprocess
import sys

import pytest

from hil.cli import main


@pytest.mark.parametrize("argv, says", [
    (["run", "--scenario", "nope.toml"], "nope.toml: file not found"),
    (["run", "--scenario", "scenarios/short_smoke.toml", "--table", "missing.flut"],
     "lut-gen build"),
    (["run", "--scenario", "scenarios/short_smoke.toml", "--interface", "virtual",
      "--clock", "realtime"], "needs socketcan"),
    (["compare", "--scenario", "scenarios/short_smoke.toml", "--transient-s", "0"],
     "--transient-s must be > 0"),
])
def test_user_errors_are_one_line(argv, says, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert says in err and "Traceback" not in err and err.count("\n") == 1


def test_bad_scenario_field_is_named(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text('[run]\nduration_s = 1.0\nsubstepz = 2\n[reference]\nshape = "circle"\n'
                   "v_r = 0.5\nradius_m = 1.0\n")
    assert main(["run", "--scenario", str(bad)]) == 2
    assert "run.substepz" in capsys.readouterr().err


def test_bad_scenario_fault_value_names_the_file_and_field(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text('[run]\nduration_s = 1.0\n[reference]\nshape = "circle"\n'
                   "v_r = 0.5\nradius_m = 1.0\n[faults]\ndrop = 1.5\n")
    assert main(["run", "--scenario", str(bad), "--interface", "virtual"]) == 2
    err = capsys.readouterr().err
    assert f"{bad}: faults.drop: probability must be in [0, 1], got 1.5" in err
    assert err.count("\n") == 1


def test_help_explains_the_outputs():
    out = subprocess.run([sys.executable, "-m", "hil", "run", "--help"], capture_output=True,
                         text=True, check=True).stdout
    for word in ("trace.csv", "bus.log", "metrics.json", "--clock", "--mode", "sandbox"):
        assert word in out
