"""hil run / hil compare: user mistakes give one clear line and exit status 2, never a
traceback; and a small run through the CLI writes every promised file."""
import subprocess
import sys
from pathlib import Path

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


def _bad_spec(tmp_path):
    bad = tmp_path / "bad_spec.toml"
    text = Path("specs/paper_fis.toml").read_text()
    good = 'sets.S = { type = "trapmf", params = [0.0, 0.0, 0.01, 0.02] }'
    assert good in text
    bad.write_text(text.replace(good, good.replace("params", "parms"), 1))
    return bad


def test_compare_checks_the_spec_before_any_run(paper_flut, tmp_path, capsys):
    bad, out = _bad_spec(tmp_path), tmp_path / "cmp"
    assert main(["compare", "--scenario", "scenarios/short_smoke.toml", "--interface", "virtual",
                 "--table", str(paper_flut), "--spec", str(bad), "--out", str(out),
                 "--no-progress"]) == 2
    cap = capsys.readouterr()
    assert str(bad) in cap.err and "inputs.ex.sets.S" in cap.err and cap.err.count("\n") == 1
    assert not out.exists() and "hil compare:" not in cap.out


@pytest.mark.parametrize("which", ["missing", "broken"])
def test_run_with_an_unusable_spec_is_an_error_not_an_unchecked_bound(which, paper_flut,
                                                                        tmp_path, capsys):
    spec = tmp_path / "nope.toml" if which == "missing" else _bad_spec(tmp_path)
    out = tmp_path / "run"
    assert main(["run", "--scenario", "scenarios/short_smoke.toml", "--interface", "virtual",
                 "--table", str(paper_flut), "--spec", str(spec), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert str(spec) in err and err.count("\n") == 1
    assert not out.exists()


def test_run_with_a_corrupt_table_writes_nothing(paper_flut, tmp_path, capsys):
    bad = tmp_path / "bad.flut"
    data = bytearray(paper_flut.read_bytes())
    data[100] ^= 0x01
    bad.write_bytes(bytes(data))
    out = tmp_path / "run"
    assert main(["run", "--scenario", "scenarios/short_smoke.toml", "--interface", "virtual",
                 "--table", str(bad), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert str(bad) in err and "CRC" in err and err.count("\n") == 1
    assert not out.exists()


def test_help_explains_the_outputs():
    out = subprocess.run([sys.executable, "-m", "hil", "run", "--help"], capture_output=True,
                         text=True, check=True).stdout
    for word in ("trace.csv", "bus.log", "metrics.json", "--clock", "--mode", "sandbox"):
        assert word in out
