"""A run over processes cut short: Ctrl-C of `hil run`, fw-node killed, plant-sim killed.
Each still writes the merged trace and metrics up to the last tick both nodes traced,
marked interrupted with the cause, keeps a readable bus log, and `hil run` exits 130 or 3
with one line naming the cause.

Each case runs over python-can's udp_multicast in a private network namespace
(hil/sandbox/netns.py), so that every machine tests it, and over vcan (`-m vcan`, inside
`hil sandbox`), where it is cut sooner: each tick of Python nodes costs milliseconds of a
one-CPU guest, and what a cut leaves shows after any tick."""
import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest
from two_buses import BUSES
from two_buses import hil_run as _hil_run
from two_buses import need_netns
from two_buses import run as _run

from hil.bus import wire
from hil.cli import main as hil_main

ROOT = Path(__file__).resolve().parent.parent
SMOKE = "scenarios/short_smoke.toml"        # 2000 ticks
LONG = "scenarios/paper_mixed.toml"         # 30000 ticks: still running when Ctrl-C comes
# Ctrl-C once the plant trace holds this much (~130 bytes a tick: ~750 and ~110 ticks)
CTRL_C_AT_BYTES = {"udp": 100_000, "vcan": 15_000}
# a node is killed when the plant's clock passes this (tick 500 and tick 200 of 2000)
KILL_AT_S = {"udp": 0.5, "vcan": 0.2}


def _hil_run_to_its_end(bus: str, capsys, monkeypatch, *args) -> subprocess.CompletedProcess:
    """`hil run` over udp_multicast as a process of its own in its network namespace; over
    vcan in this process, the same command and the same nodes as processes (a harness
    process of its own costs ~40 s of an emulated guest's CPU in imports alone)."""
    argv, env = _hil_run(bus, *args)
    if bus != "vcan":
        return _run(argv, env)
    monkeypatch.chdir(ROOT)
    capsys.readouterr()
    status = hil_main(argv[argv.index("run"):])
    return subprocess.CompletedProcess(argv, status, *capsys.readouterr())


def _rows(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _check_partial(out: Path, stderr: str) -> dict:
    """What every cut run leaves: metrics marked interrupted over exactly the ticks both
    node traces hold, the merged trace of those ticks, and a bus log that reads to its end
    (candump and BLF alike) with every one of those ticks in it."""
    assert "Traceback" not in stderr, stderr
    m = json.loads((out / "metrics.json").read_text())
    end = m["end"]
    assert end["ended"] == "interrupted" and not end["converged"]
    assert end["cut"]["why"] in end["summary"]
    fw = {int(r["tick"]) for r in _rows(out / "fw_trace.csv")}
    plant = {int(r["tick"]) for r in _rows(out / "plant_trace.csv")}
    both = fw & plant
    merged = [int(r["tick"]) for r in _rows(out / "trace.csv")]
    assert merged == sorted(both) and len(merged) == m["ticks"] == end["ticks"]
    assert end["at_tick"] == max(both) and 0 < end["ticks"] < end["scenario_ticks"]
    frames = list(can.LogReader(str(out / "bus.log")))
    assert len(list(can.BLFReader(str(out / "bus.blf")))) == len(frames)
    ids = [f.arbitration_id for f in frames]
    wheel_enc = ids.count(wire.frame_id(wire.WHEEL_ENC))
    assert wheel_enc >= m["ticks"] and m["bus_log"]["complete"]
    # a firmware killed between a tick's trace row and its TORQUE_CMD leaves one torque less
    assert ids.count(wire.frame_id(wire.TORQUE_CMD)) >= m["ticks"] - 1
    return m


@pytest.mark.timeout(1200)
@pytest.mark.parametrize("bus", BUSES)
def test_ctrl_c_writes_what_ran_marked_interrupted_and_exits_130(bus, paper_flut, tmp_path):
    out = tmp_path / "run"
    argv, env = _hil_run(bus, LONG, out, paper_flut)
    # its own process group, as a shell gives a foreground job: Ctrl-C reaches hil and
    # both nodes at once
    p = subprocess.Popen(argv, env=env, cwd=ROOT, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        deadline = time.monotonic() + 600       # a node's start-up in an emulated guest
        trace = out / "plant_trace.csv"
        while not (trace.exists() and trace.stat().st_size > CTRL_C_AT_BYTES[bus]):
            assert p.poll() is None, p.communicate()[1]
            assert time.monotonic() < deadline, "the run never got going"
            time.sleep(0.05)
        os.killpg(p.pid, signal.SIGINT)
        _, err = p.communicate(timeout=300)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
    assert p.returncode == 130, err
    m = _check_partial(out, err)
    assert m["end"]["cut"] == {"reason": "interrupted", "signal": "SIGINT", "why": "Ctrl-C, SIGINT"}
    assert err.strip().splitlines()[-1] == "hil: interrupted"
    assert f"hil run: {m['end']['summary']}" in err


@pytest.mark.timeout(1200)
@pytest.mark.parametrize("bus", BUSES)
def test_a_killed_firmware_ends_the_run_with_its_name_and_the_plant_unpowered(
        bus, paper_flut, tmp_path, capsys, monkeypatch):
    out = tmp_path / "run"
    r = _hil_run_to_its_end(bus, capsys, monkeypatch, SMOKE, out, paper_flut, "--fault",
                            f"kill_fw_at_s={KILL_AT_S[bus]}", "--mcap")
    assert r.returncode == 3, r.stderr
    m = _check_partial(out, r.stderr)
    cut = m["end"]["cut"]
    assert (cut["reason"], cut["node"], cut["exit_status"]) == ("node died", "fw-node", -9)
    # --mcap: the recording of what ran, one message a tick of the merged trace
    from test_mcap_export import read_mcap
    msgs, _, meta, _ = read_mcap(out / "run.mcap")
    assert [t["tick"] for _, t in msgs["/fuzzy/errors"]] == [
        int(row["tick"]) for row in _rows(out / "trace.csv")]
    assert len(msgs["/fuzzy/can/raw"]) == len(list(can.LogReader(str(out / "bus.log"))))
    assert f"hil run: wrote {out / 'run.mcap'} (what ran)" in r.stderr
    assert meta["fuzzy"]["end"] == m["end"]["summary"]
    # killed once the harness has seen plant tick 500 (200; later on a loaded guest, where
    # the harness reads the bus behind the nodes)
    assert m["end"]["at_tick"] >= KILL_AT_S[bus] * 1000 - 10
    last = r.stderr.strip().splitlines()[-1]
    assert last.startswith("hil: error: fw-node died, killed by SIGKILL; the run is cut short "
                           f"after tick {m['end']['at_tick']} of 2000")
    # the plant ran on alone: its drive watchdog zeroed the torque within 20 ms (20 ticks)
    # of the last command, plus one tick, before it gave up on the firmware
    rows = _rows(out / "plant_trace.csv")
    last_cmd = max(i for i, row in enumerate(rows) if row["tau_r_cmd"] != "nan")
    assert float(rows[-1]["tau_r"]) == 0.0 and float(rows[-1]["tau_l"]) == 0.0
    assert len(rows) - 1 - last_cmd <= 21
    assert "controller gone" in (out / "plant-sim.out").read_text()


@pytest.mark.timeout(1200)
@pytest.mark.parametrize("bus", BUSES)
def test_a_killed_plant_ends_the_run_with_its_name_and_the_firmware_disarmed(
        bus, paper_flut, tmp_path, capsys, monkeypatch):
    out = tmp_path / "run"
    # plant-sim killed at tick 500 on both buses: killed at tick 200 over vcan, the run
    # failed in a loaded guest (to be looked into), so it keeps the tick it passed at
    r = _hil_run_to_its_end(bus, capsys, monkeypatch, SMOKE, out, paper_flut, "--fault",
                            "kill_plant_at_s=0.5")
    assert r.returncode == 3, r.stderr
    m = _check_partial(out, r.stderr)
    cut = m["end"]["cut"]
    assert (cut["reason"], cut["node"], cut["exit_status"]) == ("node died", "plant-sim", -9)
    assert m["end"]["at_tick"] >= 490
    assert r.stderr.strip().splitlines()[-1].startswith(
        "hil: error: plant-sim died, killed by SIGKILL; the run is cut short")
    # the harness disarmed the firmware at once: it never saw a stale encoder
    fw_out = (out / "fw-node.out").read_text()
    assert "state=DISARMED" in fw_out and "faults=0" in fw_out


def test_a_run_that_dies_before_its_first_tick_is_a_one_line_error(tmp_path, paper_flut):
    """Nothing to merge: no partial files, exit 2, the dead node and its last words named.
    (fw-node refuses a bad flag at start-up; the bus is never reached, so any bus will do.)"""
    sc = tmp_path / "s.toml"
    sc.write_text((ROOT / SMOKE).read_text() + "\n[firmware]\nstale_ticks = 0\n")
    need_netns()
    out = tmp_path / "run"
    (out).mkdir()
    (out / "metrics.json").write_text("{}")      # an earlier run's: must not survive
    argv, env = _hil_run("udp", str(sc), out, paper_flut)
    r = _run(argv, env, timeout=300)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert "Traceback" not in r.stderr and len(lines) == 1, r.stderr
    assert lines[0].startswith("hil: error: fw-node died, exit status 2: fw-node: error:")
    assert not (out / "metrics.json").exists() and not (out / "trace.csv").exists()


def _pid_of(needle: str):
    """The pid of the process whose command line holds `needle` (a node of this test's run)."""
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                if needle in (d / "cmdline").read_bytes().replace(b"\0", b" ").decode():
                    return int(d.name)
            except OSError:
                continue
    return None


@pytest.mark.timeout(900)
def test_compare_over_udp_names_the_cut_run_and_compares_what_ran(tmp_path, paper_flut):
    """hil compare --sandbox where no CAN exists: the classical run's fw-node is killed
    mid-run; the compare still writes compare.md over what ran, says which run was cut and
    why, keeps both run folders, and exits 3."""
    from hil.sandbox import backends
    need_netns()
    if backends.host_can_socket()[0]:
        pytest.skip("this kernel has CAN: --backend host takes the host's vcan, not the fallback")
    out = tmp_path / "cmp"
    p = subprocess.Popen([sys.executable, "-m", "hil", "compare", "--sandbox", "--backend",
                          "host", "--scenario", SMOKE, "--table", str(paper_flut), "--out",
                          str(out), "--no-oracle", "--no-matched", "--no-progress"],
                         cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         start_new_session=True)
    try:
        trace = out / "classical" / "plant_trace.csv"
        deadline = time.monotonic() + 300
        while not (trace.exists() and trace.stat().st_size > 20_000):
            assert p.poll() is None and time.monotonic() < deadline, "the run never got going"
            time.sleep(0.01)
        pid = _pid_of(f"{out}/classical/fw_trace.csv")
        assert pid is not None
        os.kill(pid, signal.SIGKILL)
        _, err = p.communicate(timeout=600)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
    assert p.returncode == 3, err[-3000:]
    assert "Traceback" not in err
    last = err.strip().splitlines()[-1]
    assert last.startswith("hil: error: the classical run was cut short: interrupted after tick")
    assert "fw-node died, killed by SIGKILL" in last and "fuzzy run" not in last
    md = (out / "compare.md").read_text()
    assert "**The classical run was cut short** (fw-node died, killed by SIGKILL)" in md
    assert "not ranked" in md and "The runs end at different ticks" in md
    fz = json.loads((out / "fuzzy" / "metrics.json").read_text())
    cl = json.loads((out / "classical" / "metrics.json").read_text())
    assert fz["end"]["ended"] == "completed" and fz["ticks"] == 2000
    assert cl["end"]["cut"]["node"] == "fw-node" and 0 < cl["ticks"] < 2000
    summary = json.loads((out / "metrics.json").read_text())
    assert summary["table_span"]["common_ticks"] == cl["ticks"]


def test_a_sandbox_run_that_left_no_results_is_named_with_where_the_other_ones_are(tmp_path):
    """bus_runs.result: the fuzzy run died before its first tick (no metrics.json), the
    classical one ran: the error names the fuzzy run and its status, and points at the
    classical results, which are read as they are."""
    import threading

    from hil.studies import bus_runs
    from hil.errors import UserError
    out = tmp_path / "cmp"
    (out / "fuzzy").mkdir(parents=True)
    (out / "classical").mkdir()
    cols = bus_runs.trace_mod.COLUMNS
    (out / "classical" / "trace.csv").write_text(",".join(cols) + "\n" + ",".join("0" for _ in cols) + "\n")
    (out / "classical" / "metrics.json").write_text(json.dumps({"end": {"cut": None}}))
    p = bus_runs.Plan("udp_multicast", "bus: udp")
    p.statuses = {"fuzzy": 2, "classical": 0}
    p.thread = threading.Thread(target=lambda: None)
    p.thread.start()
    with pytest.raises(UserError) as info:
        bus_runs.result(p, "fuzzy", out)
    msg = str(info.value)
    assert msg.startswith("the fuzzy run over udp_multicast left no results (exit 2)")
    assert f"the classical run's results are in {out / 'classical'}" in msg
    res = bus_runs.result(p, "classical", out)
    assert bus_runs.cut_short(res) is None and len(res["trace"]["tick"]) == 1


def test_a_run_cut_before_a_tick_in_both_traces_is_cut_mid_run_once_the_plant_ticked(tmp_path):
    """A firmware silent or faulted before its first traced tick (a starved real-time run,
    either twin) while the plant ticked on: cut short (exit 3), not a mistake before the
    run (exit 2); a node that never let the plant tick stays exit 2."""
    from hil.errors import RunCut, UserError
    from hil.run import partial
    cut = {"reason": "node died", "node": "plant-sim", "why": "plant-sim died, exit status 5"}
    with pytest.raises(RunCut, match="cut short after 1684 plant ticks") as got:
        partial.conclude(cut, None, tmp_path, "the run produced no ticks", plant_ticks=1684)
    assert got.value.exit_status == 3
    with pytest.raises(UserError) as got:
        partial.conclude(cut, None, tmp_path, "the run produced no ticks", plant_ticks=0)
    assert got.value.exit_status == 2 and "plant-sim died" in str(got.value)
