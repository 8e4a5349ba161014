"""Digest every frame on the bus and every firmware trace row of in-process lockstep runs of
each scenario in scenarios/ (fuzzy and classical), plus runs with lost, duplicated and
corrupted frames and one on the bus timing model, so that two trees can be compared for
byte-identical behaviour -> bench/results/lockstep_digest.json.

    .venv/bin/python bench/lockstep_digest.py [--table build/paper.flut] [--out F.json]
    .venv/bin/python bench/lockstep_digest.py --compare A.json B.json

Refactors of the firmware that claim "behaviour unchanged" run it before and after: the
digests must be equal run for run (the file also keeps the number of frames and rows).
"""
from __future__ import annotations

import argparse
import hashlib
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from hil.bus import faults  # noqa: E402
from hil.run import runner  # noqa: E402
from hil.commands.run import fault_items  # noqa: E402

# (name, scenario, extra --fault items, bitrate): the bus-fault runs reach the firmware's
# lost-frame, duplicate, counter and CRC paths the clean scenarios never take
EXTRA = (
    ("paper_mixed+drop", "paper_mixed", {"drop": "0.03", "seed": 3}, None),
    ("faults_demo+dup,corrupt,reorder", "faults_demo",
     {"dup": "0.02", "corrupt": "0.02", "reorder": "0.02", "seed": 5}, None),
    ("short_smoke@1Mbit", "short_smoke", {}, 1000000),
)


def digest_run(sc, mode, artifact, items, bitrate) -> dict:
    spec = faults.parse_bus_faults(items, seed=int(items.get("seed", 0) or 0))
    r, _, _ = runner.simulate(sc, mode, artifact=artifact, link="direct",
                              faults=spec if spec.active else None, bitrate=bitrate)
    h_bus, h_torque, h_rows = hashlib.sha256(), hashlib.sha256(), hashlib.sha256()
    n_torque = 0
    for m in r.messages:
        rec = m.arbitration_id.to_bytes(2, "little") + bytes([len(m.data)]) + bytes(m.data)
        h_bus.update(rec)
        if m.arbitration_id == 0x100:
            h_torque.update(bytes(m.data))
            n_torque += 1
    for row in r.fw_rows:
        h_rows.update(repr(tuple(row)).encode())
    return {"frames": len(r.messages), "torque_frames": n_torque, "rows": len(r.fw_rows),
            "bus": h_bus.hexdigest(), "torque": h_torque.hexdigest(),
            "fw_trace": h_rows.hexdigest(), "faults": list(r.fw.fault_history)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--table", default=str(ROOT / "build" / "paper.flut"))
    ap.add_argument("--out", default=str(ROOT / "bench" / "results" / "lockstep_digest.json"))
    ap.add_argument("--only", default=None, help="comma-separated run names")
    ap.add_argument("--compare", nargs=2, metavar=("A", "B"), default=None)
    args = ap.parse_args()
    if args.compare:
        a, b = (json.loads(Path(p).read_text())["runs"] for p in args.compare)
        bad = sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))
        for k in sorted(set(a) | set(b)):
            print(f"{'DIFFERS' if k in bad else 'same   '} {k}")
        return 1 if bad else 0
    artifact = runner.load_artifact(args.table)
    runs = {}
    only = set(args.only.split(",")) if args.only else None
    plan = [(f"{p.stem}:{mode}", p.stem, None, None, mode)
            for p in sorted((ROOT / "scenarios").glob("*.toml")) for mode in ("fuzzy", "classical")]
    plan += [(f"{n}:fuzzy", s, it, br, "fuzzy") for n, s, it, br in EXTRA]
    for name, stem, extra, bitrate, mode in plan:
        if only and name not in only:
            continue
        sc = runner.load_scenario(ROOT / "scenarios" / f"{stem}.toml")
        items, _ = fault_items(sc, [])
        items.update(extra or {})
        runs[name] = digest_run(sc, mode, artifact, items, bitrate)
        print(f"{name}: {runs[name]['torque_frames']} torque frames, {runs[name]['rows']} rows, "
              f"torque {runs[name]['torque'][:16]} trace {runs[name]['fw_trace'][:16]}", flush=True)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps({"table": args.table, "runs": runs}, indent=2) + "\n")
    print(f"-> {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
