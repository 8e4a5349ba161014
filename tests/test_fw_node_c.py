"""fw-node-c: built with gcc by its make rule, fw-node's command line for what it supports
(the same ranges, checked flag by flag against fw-node's own parser), one line and exit 2
for what it does not and for a bad table. The bus runs themselves are in
test_fw_node_c_vcan.py (SocketCAN) and test_fw_node_c_udp.py (udp_multicast)."""
from __future__ import annotations

import shutil
import subprocess
import sys

import pytest

from firmware_c import node_c
from firmware_py import controller as ctl
from firmware_py import node
from test_fwc_support import require

FLAGS_OF = {name: "--" + name.replace("_", "-") for name in ctl.CONFIG_BOUNDS}


@pytest.fixture(scope="module")
def exe():
    require(None if shutil.which("gcc") else "gcc is not installed (bash .ci/sysdeps)")
    return str(node_c.executable())


def run(exe, *argv):
    p = subprocess.run([exe, *argv], capture_output=True, text=True, timeout=20)
    return p.returncode, p.stdout, p.stderr


def one_error_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("fw-node-c: error: "), err
    return lines[0]


def test_help_names_every_supported_flag(exe):
    rc, out, _ = run(exe, "--help")
    assert rc == 0
    for flag in ("--channel", "--table", "--mode", "--trace", "--ref-end", "--pose-gain",
                 "--pose-gain-theta", "--allow-no-table", "--expect-spec-sha256",
                 *FLAGS_OF.values(), "ip link add dev vcan0 type vcan"):
        assert flag in out, flag


@pytest.mark.parametrize("name", sorted(ctl.CONFIG_BOUNDS))
def test_every_config_flag_has_fw_nodes_range(exe, name, tmp_path):
    """At each end of CONFIG_BOUNDS the flag is taken (the run goes on to the missing
    table), one past it refused in one line, as fw-node's parser does."""
    lo, hi, _ = ctl.CONFIG_BOUNDS[name]
    flag, missing = FLAGS_OF[name], str(tmp_path / "none.flut")
    for v in (lo, hi):
        rc, _, err = run(exe, flag, str(v), "--table", missing)
        assert rc == 2 and "file not found" in err, (flag, v, err)
        assert getattr(node.build_parser().parse_args([flag, str(v)]), name) == v
    for v in (lo - 1, hi + 1):
        rc, _, err = run(exe, flag, str(v), "--table", missing)
        line = one_error_line(err)
        assert rc == 2 and f"{v} is outside {lo}..{hi}" in line, (flag, line)
        with pytest.raises(SystemExit):         # fw-node refuses it too
            node.build_parser().parse_args([flag, str(v)])


def test_the_decimal_gains_round_as_fw_node_parses_them(exe, tmp_path, paper_flut):
    """--pose-gain takes fx.parse_fixed's rounding; out of 0..1 or not a decimal: refused."""
    for text in ("1.5", "abc", "-0.1", "1e-3"):
        rc, _, err = run(exe, "--pose-gain", text, "--table", str(paper_flut))
        assert rc == 2 and "--pose-gain" in one_error_line(err)
    rc, _, err = run(exe, "--pose-gain", "0.25", "--pose-gain-q16", "16384",
                     "--table", str(paper_flut))
    assert rc == 2 and "not allowed" in one_error_line(err)


@pytest.mark.parametrize("argv, words", [
    (["--profile", "cia402"], "native profile only"),
    (["--sync", "lockstep"], "cia402 flag"),
    (["--axes-per-node", "2"], "cia402 flag"),
    (["--interface", "virtual"], "socketcan and udp_multicast only"),
    (["--mode", "hybrid"], "invalid choice"),
    (["--no-such-flag"], "unrecognized argument"),
    (["--expect-spec-sha256", "abcd"], "64 hex digits"),
    ([], "--table is required"),
])
def test_what_it_does_not_take_is_one_line(exe, argv, words, paper_flut):
    table = [] if argv == [] else ["--table", str(paper_flut)]
    rc, out, err = run(exe, *argv, *table)
    assert rc == 2 and words in one_error_line(err) and out == ""


def test_a_bad_table_or_spec_hash_is_refused_as_fw_node_refuses_it(exe, tmp_path, paper_flut):
    bad = tmp_path / "bad.flut"
    data = bytearray(paper_flut.read_bytes())
    data[len(data) // 2] ^= 0x40                      # the CRC no longer matches
    bad.write_bytes(bytes(data))
    rc, _, err = run(exe, "--table", str(bad))
    assert rc == 2 and "is unusable" in one_error_line(err)
    py = ctl.Firmware(bytes(data), ctl.FirmwareConfig())
    assert py.table_error                             # firmware_py refuses it too
    rc, _, err = run(exe, "--table", str(paper_flut), "--expect-spec-sha256", "0" * 64)
    assert rc == 2 and "is unusable" in one_error_line(err)
    rc, _, err = run(exe, "--table", str(tmp_path / "none.flut"))
    assert rc == 2 and "file not found" in one_error_line(err)


def test_a_missing_channel_names_the_fix(exe, paper_flut):
    rc, _, err = run(exe, "--table", str(paper_flut), "--channel", "nosuchcan9")
    line = one_error_line(err)
    assert rc == 2 and "sudo ip link add dev vcan0 type vcan" in line


def test_hil_run_firmware_c_in_process_is_firmware_pys_run(paper_flut, tmp_path):
    """--interface virtual --firmware c steps the C core through its binding: the same
    bus log and firmware trace as firmware_py's, byte for byte."""
    for fw in ("c", "py"):
        p = subprocess.run([sys.executable, "-m", "hil", "run", "--scenario",
                            "scenarios/short_smoke.toml", "--firmware", fw, "--interface",
                            "virtual", "--table", str(paper_flut), "--out", str(tmp_path / fw),
                            "--no-progress"], capture_output=True, text=True, timeout=300)
        assert p.returncode == 0, p.stderr
    for name in ("fw_trace.csv", "bus.log"):
        assert (tmp_path / "c" / name).read_bytes() == (tmp_path / "py" / name).read_bytes()


def test_make_skips_fw_node_c_with_one_line_where_there_is_no_gcc(tmp_path):
    make = shutil.which("make")
    require(None if make else "make is not installed")
    p = subprocess.run([make, "-s", "-C", str(node_c.ROOT), "fw-node-c"], capture_output=True,
                       text=True, env={"PATH": str(tmp_path)}, timeout=60)
    assert p.returncode == 0
    assert p.stdout.strip() == ("fw-node-c: skipped: no gcc on this machine (bash .ci/sysdeps "
                                "installs it); hil run --firmware c needs it")
