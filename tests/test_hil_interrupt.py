"""Ctrl-C in the middle of `hil run` leaves a readable bus log and the traces up to there.
(In process; over processes: tests/test_partial_runs.py.)"""
import csv
import json
import signal
import subprocess
import sys
import time

import can


def test_ctrl_c_leaves_log_and_traces(tmp_path, paper_flut):
    out = tmp_path / "run"
    p = subprocess.Popen([sys.executable, "-m", "hil", "run", "--scenario",
                          "scenarios/paper_mixed.toml", "--interface", "virtual",
                          "--table", str(paper_flut), "--out", str(out), "--no-progress"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        deadline = time.monotonic() + 60
        while not (out / "bus.log").exists() or (out / "bus.log").stat().st_size < 100_000:
            assert p.poll() is None and time.monotonic() < deadline, "the run never got going"
            time.sleep(0.05)
        p.send_signal(signal.SIGINT)
        _, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert p.returncode == 130, err
    assert "Traceback" not in err
    frames = list(can.LogReader(str(out / "bus.log")))
    rows = list(csv.DictReader(open(out / "plant_trace.csv")))
    assert 0 < len(rows) < 30000                       # stopped mid-run
    assert len(frames) > len(rows)                     # every tick's frames and more
    fw_rows = list(csv.DictReader(open(out / "fw_trace.csv")))
    assert abs(len(fw_rows) - len(rows)) <= 1
    # the merged trace and metrics of what ran, marked interrupted, as over processes
    m = json.loads((out / "metrics.json").read_text())
    assert m["end"]["ended"] == "interrupted" and m["end"]["cut"]["reason"] == "interrupted"
    assert m["ticks"] == len(list(csv.DictReader(open(out / "trace.csv")))) > 0
    assert f"hil run: {m['end']['summary']}" in err
