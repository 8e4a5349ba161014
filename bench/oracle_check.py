"""The oracle checks of `hil compare` on every scenario in scenarios/, whole: the fuzzy
firmware in process (the fast engine where it can carry the run) against the float oracle
(the FIS every tick, the slow part: ~2-3 min of CPU for the eight scenarios), and for each
the float loop's own sensitivity: the oracle again with every gain times (1 + 1e-9), and how
far that moves its robot -> bench/results/oracle_check.json.

    .venv/bin/python bench/oracle_check.py [--table build/paper.flut] [--spec specs/paper_fis.toml]
                                           [--only figure8,heading_opp] [--sensitivity all|none|NAMES]
                                           [--out F.json]

Exit status 1 when a check fails (a pose deviation above the bound where it applies, the
two ending differently, or, where the float loop lost its path, faulting further apart than
hil.studies.compare.end_tick_tolerance allows). bench/oracle_replay.py says where they part.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from hil.report.metrics import clean_json  # noqa: E402
from hil.run import runner  # noqa: E402
from hil.studies import compare, oracle  # noqa: E402

SENSITIVITY_EPS = 1e-9


def _report(sc, res) -> bool:
    """One line for the scenario; False when a check failed."""
    failed = [c["check"] for c in res["checks"] if c["passed"] is False]
    pose = res["checks"][0]
    verdict = ("not applied" if pose["passed"] is None else "passed" if pose["passed"]
               else "FAILED")
    d, own = res["deviation"], res.get("sensitivity")
    print(f"{sc.name}: pose deviation max {d['pose_deviation_max_m'] * 1e3:.4f} mm, RMS "
          f"{d['pose_deviation_rms_m'] * 1e3:.4f} mm over {d['ticks']} ticks ({verdict})"
          + (f"; gains x (1 + {SENSITIVITY_EPS:g}) move the float robot "
             f"{own['pose_deviation_max_m'] * 1e3:.4f} mm" if own else "")
          + f"; fixed {res['ends']['fuzzy']}, float {res['ends']['oracle']}"
          + (f"; FAILED: {', '.join(failed)}" if failed else ""), flush=True)
    return not failed


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--table", default=str(ROOT / "build" / "paper.flut"))
    ap.add_argument("--spec", default=str(ROOT / "specs" / "paper_fis.toml"))
    ap.add_argument("--only", default=None,
                    help="comma-separated scenario names (replaced in an existing --out, the "
                         "others kept)")
    ap.add_argument("--sensitivity", default="all",
                    help="the scenarios to measure the float loop's own sensitivity on (a second "
                         "oracle run each): all (default), none, or comma-separated names")
    ap.add_argument("--out", default=str(ROOT / "bench" / "results" / "oracle_check.json"))
    args = ap.parse_args()
    from lut_gen.mamdani import FIS
    from specfmt.fis_spec import load_spec
    artifact = runner.load_artifact(args.table)
    fis = FIS.from_spec(load_spec(args.spec))
    only = set(args.only.split(",")) if args.only else None
    results, ok = {}, True
    for path in sorted((ROOT / "scenarios").glob("*.toml")):
        if only and path.stem not in only:
            continue
        sc = runner.load_scenario(path)
        t0 = time.process_time()
        gains = oracle.fuzzy_gains(fis)
        res = compare.oracle_check(sc, artifact, gains)
        flt = res.pop("traces")["oracle"]
        if args.sensitivity == "none" or (args.sensitivity != "all"
                                          and sc.name not in args.sensitivity.split(",")):
            res["cpu_s"] = round(time.process_time() - t0, 1)
            results[sc.name] = res
            ok = _report(sc, res) and ok
            continue
        bent = oracle.run(sc, lambda ex, ey, eth, g=gains: tuple(k * (1 + SENSITIVITY_EPS)
                                                                 for k in g(ex, ey, eth)))
        own = oracle.deviation(flt, bent)
        res["sensitivity"] = {"gain_scale": 1 + SENSITIVITY_EPS,
                              "pose_deviation_max_m": own["pose_deviation_max_m"],
                              "ticks": own["ticks"]}
        res["cpu_s"] = round(time.process_time() - t0, 1)
        results[sc.name] = res
        ok = _report(sc, res) and ok
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    if only and out.is_file():       # --only: those scenarios replaced, the others kept
        kept = json.loads(out.read_text())["scenarios"]
        results = {**{k: v for k, v in kept.items() if k not in results}, **results}
        ok = all(c["passed"] is not False for r in results.values() for c in r["checks"])
    out.write_text(json.dumps(clean_json({
        "table": Path(args.table).name, "spec": Path(args.spec).name,
        "bound_m": compare.ORACLE_POSE_BOUND_M, "all_passed": ok, "scenarios": results}),
        indent=2, sort_keys=True) + "\n")
    print(f"-> {args.out}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
