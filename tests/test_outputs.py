"""Every output of every verb is checked before any work, refused in one line (exit 2), and
written whole: a failed command leaves no half-written output."""
import os
from pathlib import Path

import pytest

from hil.cli import main as hil_main
from lut_gen.cli import main as lut_main
from specfmt import outputs

ROOT = Path(__file__).resolve().parent.parent
SMOKE = str(ROOT / "scenarios" / "short_smoke.toml")
TIPPER = str(ROOT / "tests" / "data" / "fis" / "tipper.fis")
HIL_VERBS = {
    "run": ["run", "--scenario", SMOKE, "--interface", "virtual"],
    "compare": ["compare", "--scenario", SMOKE, "--interface", "virtual"],
    "sweep": ["sweep", "--scenario", SMOKE],
    "tune": ["tune", "--scenario", SMOKE, "--budget", "1"],
}


def _one_line(capsys, prog):
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"{prog}: error: "), err
    assert "Traceback" not in err[0]
    return err[0]


@pytest.mark.parametrize("verb", sorted(HIL_VERBS))
@pytest.mark.parametrize("where", ["file", "under_file"])
def test_every_hil_out_is_checked_first(verb, where, tmp_path, capsys):
    f = tmp_path / "f"
    f.write_text("mine\n")
    out = f if where == "file" else f / "x"
    assert hil_main(HIL_VERBS[verb] + ["--out", str(out)]) == 2
    line = _one_line(capsys, "hil")
    assert f"--out {out}" in line
    assert f.read_text() == "mine\n"


@pytest.mark.parametrize("flag", ["--mcap", "--csv"])
def test_hil_export_checks_its_files_first(flag, tmp_path, capsys):
    f = tmp_path / "f"
    f.write_text("mine\n")
    assert hil_main(["export", str(tmp_path), flag, str(f / "x")]) == 2
    assert flag in _one_line(capsys, "hil")


def test_lut_gen_build_checks_report_and_output_before_building(tmp_path, capsys):
    rep = tmp_path / "rep"
    rep.write_text("")
    flut = tmp_path / "x.flut"
    assert lut_main(["build", TIPPER, "-o", str(flut), "--report", str(rep)]) == 2
    assert "--report" in _one_line(capsys, "lut-gen")
    assert not flut.exists()                      # nothing half done
    blocker = tmp_path / "file"
    blocker.write_text("")
    assert lut_main(["build", TIPPER, "-o", str(blocker / "x.flut")]) == 2
    assert "-o" in _one_line(capsys, "lut-gen")


@pytest.mark.parametrize("argv", [
    ["export-fis", str(ROOT / "specs" / "paper_fis.toml"), "-o", "{d}"],
    ["import-fis", TIPPER, "-o", "{d}"],
    ["plot", str(ROOT / "specs" / "paper_fis.toml"), "-o", "{f}"],
])
def test_every_lut_gen_output_is_checked_first(argv, tmp_path, capsys):
    f = tmp_path / "f"
    f.write_text("")
    d = tmp_path / "d"
    d.mkdir()
    assert lut_main([a.format(d=d, f=f) for a in argv]) == 2
    _one_line(capsys, "lut-gen")


def test_build_without_o_is_named_after_the_spec(tmp_path, monkeypatch, capsys):
    """A general spec must not overwrite the firmware's build/paper.flut."""
    monkeypatch.chdir(tmp_path)
    assert lut_main(["import-fis", TIPPER, "-o", "tipper.toml"]) == 0
    assert lut_main(["build", "tipper.toml"]) == 0             # build/ made
    (tmp_path / "build" / "paper.flut").write_bytes(b"the firmware's table")
    assert lut_main(["build", "tipper.toml"]) == 0
    assert (tmp_path / "build" / "tipper.flut").stat().st_size > 0
    assert (tmp_path / "build" / "paper.flut").read_bytes() == b"the firmware's table"


def test_general_build_warns_of_ignored_firmware_flags(tmp_path, capsys):
    assert lut_main(["import-fis", TIPPER, "-o", str(tmp_path / "t.toml")]) == 0
    capsys.readouterr()
    assert lut_main(["build", str(tmp_path / "t.toml"), "-o", str(tmp_path / "t.flut"),
                     "--control-rate-hz", "500"]) == 0
    assert "--control-rate-hz ignored" in capsys.readouterr().err


def test_write_whole_leaves_the_old_file_when_it_fails(tmp_path, monkeypatch):
    p = tmp_path / "a.flut"
    p.write_bytes(b"old")
    outputs.write_whole(p, b"new")
    assert p.read_bytes() == b"new" and os.listdir(tmp_path) == ["a.flut"]

    def boom(*a):
        raise OSError(28, "No space left on device")
    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(OSError):
        outputs.write_whole(p, b"half")
    assert p.read_bytes() == b"new" and os.listdir(tmp_path) == ["a.flut"]


@pytest.mark.parametrize("verb", ["run", "compare"])
def test_a_host_without_can_is_refused_before_anything_starts(verb, tmp_path, capsys,
                                                              paper_flut, monkeypatch):
    from hil.bus import channel as bus
    monkeypatch.setattr(bus, "explain_missing", lambda ch: "this kernel has no CAN support (x)")
    monkeypatch.setattr(bus, "host_can_socket", lambda: (False, "x"))
    out = tmp_path / "o"
    assert hil_main([verb, "--scenario", SMOKE, "--table", str(paper_flut), "--spec",
                     str(ROOT / "specs" / "paper_fis.toml"), "--interface", "socketcan",
                     "--out", str(out)]) == 2
    line = _one_line(capsys, "hil")
    assert "--interface virtual" in line and f"hil sandbox -- hil {verb}" in line
    assert ("--sandbox" in line) == (verb == "compare")
    assert not out.exists()
