"""Instructions per firmware_py control tick, this tree against another revision, counted
by valgrind's callgrind -> bench/results/fw_tick_ir.json.

Wall-clock tick times (bench/fw_tick.py) move by several per cent from run to run on a
shared machine; the instructions CPython executes, with address randomisation off
(setarch -R) and a fixed hash seed, are the same in every run, so a change of the hot path
is held to its cost exactly. The frames of a closed-loop run of bench/fw_tick.py are
recorded once (this tree's firmware), then replayed into a fresh node of each tree under
callgrind: the instructions of K WHEEL_ENC ticks minus those of none, over K. Both trees
must answer the replay with the same bytes (checked without valgrind first).

    .venv/bin/python bench/fw_tick_ir.py [--base main] [--table build/paper.flut] [--ticks 3000]
"""
from __future__ import annotations

import argparse
import hashlib
import importlib.util
import json
import os
import platform
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
MODES = ("fuzzy", "classical")


def record(table: bytes, mode: str, ticks: int) -> list[tuple[int, str, int]]:
    """The frames a closed-loop bench/fw_tick.py run of `ticks` ticks feeds this tree's node."""
    sys.path.insert(0, str(ROOT))
    from firmware_py import controller as ctl
    spec = importlib.util.spec_from_file_location("fw_tick", ROOT / "bench" / "fw_tick.py")
    fw_tick = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(fw_tick)
    fw = ctl.Firmware(table)
    frames = []
    on_frame = fw.on_frame

    def recording(arb_id, data, now_us):
        frames.append((arb_id, bytes(data).hex(), now_us))
        return on_frame(arb_id, data, now_us)

    fw.on_frame = recording
    fw_tick.bench(fw, ctl.MODE_FUZZY if mode == "fuzzy" else ctl.MODE_CLASSICAL, ticks)
    return frames


def replay(tree: str, table: str, frames_file: str, ticks: int, digest: bool) -> str:
    """Into a fresh node of `tree`: the frames before the first WHEEL_ENC, then the first
    `ticks` WHEEL_ENC frames; with `digest`, the digest of every frame the node sent during
    them (without, nothing but the ticks: what callgrind counts)."""
    sys.path.insert(0, tree)
    from firmware_py import controller as ctl
    from firmware_py import wire
    frames = json.loads(Path(frames_file).read_text())
    fw = ctl.Firmware(Path(table).read_bytes())
    enc = [(i, bytes.fromhex(d), t) for i, d, t in frames if i == wire.WHEEL_ENC][:ticks]
    for i, d, t in frames:
        if i != wire.WHEEL_ENC:
            fw.on_frame(i, bytes.fromhex(d), t)
    if not digest:
        on_frame = fw.on_frame
        for i, d, t in enc:
            on_frame(i, d, t)
        return ""
    return hashlib.sha256(repr([fw.on_frame(i, d, t) for i, d, t in enc]).encode()).hexdigest()


def instructions(tree: Path, table: Path, frames: Path, ticks: int) -> int:
    cmd = ["setarch", platform.machine(), "-R", "valgrind", "--tool=callgrind",
           "--callgrind-out-file=/dev/null", sys.executable, __file__, "--replay", str(tree),
           str(table), str(frames), str(ticks), "count"]
    env = dict(os.environ, PYTHONHASHSEED="0")
    res = subprocess.run(cmd, capture_output=True, text=True, env=env, check=False)
    m = re.search(r"Collected : (\d+)", res.stderr)
    if res.returncode != 0 or m is None:
        raise RuntimeError(f"callgrind run failed: {res.stderr.strip().splitlines()[-1:]}")
    return int(m.group(1))


def per_tick(tree: Path, table: Path, frames: Path, ticks: int) -> int:
    return round((instructions(tree, table, frames, ticks)
                  - instructions(tree, table, frames, 0)) / ticks)


def main() -> int:
    ap = argparse.ArgumentParser(description="Instructions per firmware_py control tick, "
                                 "this tree against another revision (callgrind).")
    ap.add_argument("--base", default="main", help="the git revision to compare with")
    ap.add_argument("--table", default=str(ROOT / "build" / "paper.flut"))
    ap.add_argument("--ticks", type=int, default=3000, help="WHEEL_ENC ticks replayed")
    ap.add_argument("--out", default=str(ROOT / "bench" / "results" / "fw_tick_ir.json"))
    ap.add_argument("--replay", nargs=5, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.replay:
        tree, table, frames, ticks, what = args.replay
        print(replay(tree, table, frames, int(ticks), what == "digest"))
        return 0
    for tool in ("valgrind", "setarch"):
        if shutil.which(tool) is None:
            print(f"fw_tick_ir: {tool} not found (it counts the instructions)", file=sys.stderr)
            return 2
    table = Path(args.table).resolve()
    if not table.exists():
        print(f"fw_tick_ir: {table} not found (lut-gen build specs/paper_fis.toml -o "
              f"build/paper.flut)", file=sys.stderr)
        return 2
    if args.ticks < 1:
        print("fw_tick_ir: --ticks must be at least 1", file=sys.stderr)
        return 2
    rev = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--verify", "-q",
                          f"{args.base}^{{commit}}"], capture_output=True, text=True, check=False)
    if rev.returncode != 0:
        print(f"fw_tick_ir: no revision {args.base!r} in {ROOT}", file=sys.stderr)
        return 2
    result = {"base": args.base, "base_commit": rev.stdout.strip(), "ticks": args.ticks,
              "python": platform.python_version(), "machine": platform.machine(),
              "command": "python bench/fw_tick_ir.py " + " ".join(sys.argv[1:])}
    with tempfile.TemporaryDirectory(prefix="fw_tick_ir.") as tmp:
        base = Path(tmp) / "base"
        base.mkdir()
        archive = subprocess.run(["git", "-C", str(ROOT), "archive", result["base_commit"],
                                  "firmware_py"], capture_output=True, check=True)
        subprocess.run(["tar", "-x", "-C", str(base)], input=archive.stdout, check=True)
        for mode in MODES:
            frames = Path(tmp) / f"{mode}.json"
            frames.write_text(json.dumps(record(table.read_bytes(), mode, args.ticks)))
            digests = {name: subprocess.run(
                [sys.executable, __file__, "--replay", str(tree), str(table), str(frames),
                 str(args.ticks), "digest"], capture_output=True, text=True,
                check=True).stdout.strip()
                for name, tree in (("base", base), ("this", ROOT))}
            base_ir, this_ir = (per_tick(t, table, frames, args.ticks) for t in (base, ROOT))
            result[mode] = {"base_per_tick": base_ir, "this_per_tick": this_ir,
                            "ratio": round(this_ir / base_ir, 4),
                            "same_frames": digests["base"] == digests["this"]}
            print(f"fw_tick_ir {mode}: {this_ir} instructions a tick, {args.base} {base_ir} "
                  f"(x{result[mode]['ratio']}), frames "
                  + ("identical" if result[mode]["same_frames"] else "DIFFERENT"))
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=2) + "\n")
    print(f"-> {args.out}")
    return 0 if all(result[m]["same_frames"] for m in MODES) else 1


if __name__ == "__main__":
    sys.exit(main())
