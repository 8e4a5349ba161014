"""A table built from another spec is refused where the expected spec is known."""
import hashlib
import subprocess
import sys
from pathlib import Path

from firmware_py.controller import FAULT_BAD_TABLE, STATE_DISARMED, Firmware

ROOT = Path(__file__).resolve().parent.parent
SPEC = ROOT / "specs" / "paper_fis.toml"


def test_firmware_refuses_a_table_of_another_spec(paper_flut):
    data = paper_flut.read_bytes()
    good = hashlib.sha256(SPEC.read_bytes()).digest()
    assert Firmware(data, expect_spec_sha256=good).table_error is None
    fw = Firmware(data, expect_spec_sha256=bytes(32))
    assert fw.table_error and "spec sha256" in fw.table_error
    assert fw.state == STATE_DISARMED and fw.fault == FAULT_BAD_TABLE
    assert fw.cal is None                      # nothing of the table is used


def test_inspect_checks_the_spec(paper_flut, tmp_path):
    other = tmp_path / "other.toml"
    other.write_bytes(SPEC.read_bytes() + b"\n# edited\n")
    run = lambda spec: subprocess.run([sys.executable, "-m", "lut_gen", "inspect", str(paper_flut),
                                       "--spec", str(spec)], capture_output=True, text=True)
    assert run(SPEC).returncode == 0
    r = run(other)
    assert r.returncode == 1 and "built from another spec" in r.stdout
