"""fw-node and fw-node-c with --key-file: the same one-line errors for a missing or bad key
file, a bad freshness file, a key without a freshness file; the ceiling moved ahead and
made durable before the bus opens (a node that cannot open its bus has still written it:
it never hands out a value twice); the start-up line when commands are not authenticated;
the ceiling moved on, durable first, when half of it is used."""
from __future__ import annotations

import shutil
import subprocess
import sys

import pytest

from firmware_c import node_c
from firmware_py import node, secoc
from test_fwc_support import require

KEY = "000102030405060708090a0b0c0d0e0f"


@pytest.fixture(scope="module")
def exe():
    require(None if shutil.which("gcc") else "gcc is not installed (bash .ci/sysdeps)")
    return str(node_c.executable())


def both(exe, *argv):
    """(status, stderr lines without the table warning) of fw-node and of fw-node-c."""
    out = []
    for cmd in ([sys.executable, "-m", "firmware_py"], [exe]):
        p = subprocess.run([*cmd, "--allow-no-table", "--channel", "nosuchcan9", *argv],
                           capture_output=True, text=True, timeout=60)
        lines = [ln.split(": ", 1)[-1] for ln in p.stderr.strip().splitlines()
                 if "no usable table" not in ln]
        out.append((p.returncode, lines))
    return out


def test_key_file_mistakes_are_one_line_and_the_same_in_both(exe, tmp_path):
    bad = tmp_path / "bad.key"
    bad.write_text("0123\n")
    ugly = tmp_path / "ugly.key"
    ugly.write_text("zz" * 16 + "\n")
    fresh = tmp_path / "f"
    junk = tmp_path / "junk"
    junk.write_text("twelve\n")
    good = tmp_path / "good.key"
    good.write_text(KEY + "\n")
    cases = [
        (["--key-file", str(tmp_path / "none"), "--freshness-file", str(fresh)], "cannot read"),
        (["--key-file", str(bad), "--freshness-file", str(fresh)], "this one has 4 characters"),
        (["--key-file", str(ugly), "--freshness-file", str(fresh)], "other characters"),
        (["--key-file", str(good)], "--key-file needs --freshness-file"),
        (["--freshness-file", str(fresh)], "--freshness-file needs --key-file"),
        (["--key-file", str(good), "--freshness-file", str(junk)], "not a number"),
    ]
    for argv, words in cases:
        (rp, lp), (rc, lc) = both(exe, *argv)
        assert rp == rc == 2, (argv, lp, lc)
        assert len(lp) == len(lc) == 1 and words in lp[0], (argv, lp, lc)
        assert lp[0].replace("fw-node", "") == lc[0].replace("fw-node-c", "").replace(
            "fw-node", ""), (argv, lp, lc)
        assert KEY not in lp[0] + lc[0]
    assert not fresh.exists()          # nothing was reserved by a node that did not start
    for cmd in ([sys.executable, "-m", "firmware_py"], [exe]):   # argparse adds its usage
        p = subprocess.run([*cmd, "--auth-lockout-ms", "-1"], capture_output=True, text=True,
                           timeout=60)
        assert p.returncode == 2 and "argument --auth-lockout-ms: -1 is outside 0..4000000" \
            in p.stderr


def test_the_ceiling_is_durable_before_the_bus_opens(exe, tmp_path):
    good = tmp_path / "good.key"
    good.write_text(KEY + "\n")
    for i, cmd in enumerate(([sys.executable, "-m", "firmware_py"], [exe])):
        fresh = tmp_path / f"f{i}"
        fresh.write_text("1000\n")
        p = subprocess.run([*cmd, "--allow-no-table", "--channel", "nosuchcan9", "--key-file",
                            str(good), "--freshness-file", str(fresh)],
                           capture_output=True, text=True, timeout=60)
        assert p.returncode == 2 and "cannot open CAN channel" in p.stderr
        assert int(fresh.read_text()) == 1000 + secoc.RESERVE_STEP
        assert KEY not in p.stdout + p.stderr


def test_without_a_key_the_node_says_commands_are_not_authenticated(tmp_path):
    args = node.build_parser().parse_args(["--allow-no-table"])
    store, note = node.setup_auth(args, object())
    assert store is None and "commands are not authenticated" in note


def test_the_ceiling_moves_on_durable_first(tmp_path):
    from firmware_py.controller import Firmware
    fw = Firmware(None)
    fw.set_key(bytes.fromhex(KEY), 0, 100)
    store = node.FreshnessFile(str(tmp_path / "f"))
    store.write(100)                   # what setup_auth does before the bus opens

    class Inner:
        trace = None

        def on_frame(self, arb, data, now):
            assert int(store.read() or 0) >= fw.auth.reserved    # never ahead of the file
            return []

    r = node.Reserving(Inner(), fw, store)
    r.on_frame(0x123, b"", 0)
    assert fw.auth.reserved == secoc.RESERVE_STEP and store.read() == secoc.RESERVE_STEP
    r.trace = print                    # the adapter's attributes are the node's
    assert r._node.trace is print


def test_a_start_up_note_is_no_reason_a_node_died():
    from hil.run.procs import ChildDied
    note = "fw-node: note: commands are not authenticated (no --key-file): any node ..."
    assert ChildDied("fw-node", -9, note + "\n").one_line() == "fw-node died, killed by SIGKILL"
    err = ChildDied("fw-node", 2, note + "\nfw-node: error: bus gone\n")
    assert err.one_line() == "fw-node died, exit status 2: fw-node: error: bus gone"
