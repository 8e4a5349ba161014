"""The study's small outputs, from the `hil tune --out` folders of bench/tune_study.sh, into
bench/results/tune_study/: per sampler a reduced trials file (trial, objective, effort, the
position and heading ratios, no parameters: best.toml holds the best point), the best spec
and its K(0) twin, the checks and summary, and study.json with the headline figures and
the search's wall time and trial costs.

    .venv/bin/python bench/tune_study_collect.py out/study_tpe out/study_cmaes
"""
from __future__ import annotations

import csv
import json
import math
import shutil
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
DEST = ROOT / "bench" / "results" / "tune_study"


def _gm(v):
    v = [x for x in v if x > 0 and math.isfinite(x)]
    return float(np.exp(np.mean(np.log(v)))) if v else None


def _means(rows):
    from hil.studies.tune_report import check_means
    return check_means(rows) if rows else None


def collect(d: Path) -> dict:
    import optuna
    from hil.studies import tune
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    rec = json.loads((d / "tune.json").read_text())
    name = rec["sampler"]
    out = DEST / name
    out.mkdir(parents=True, exist_ok=True)
    with (d / "trials.csv").open() as f:
        rows = list(csv.DictReader(f))
    cases = rec["cases"]
    slim = []
    for r in rows:
        def col(k):
            return [float(r[f"{c}.{k}"]) for c in cases if r.get(f"{c}.{k}") not in ("", None)]
        def num(k):
            return float(r[k]) if r.get(k) not in ("", None) else None
        slim.append({"trial": int(r["trial"]), "state": r["state"], "value": num("value"),
                     "effort_mean": num("effort_mean"), "rms_pos_mean": num("rms_pos_mean"),
                     "rms_theta_mean": num("rms_theta_mean"),
                     "ratio_pos_gmean": _gm(col("ratio_pos")), "ratio_theta_gmean": _gm(col("ratio_theta")),
                     "build_s": r["build_s"], "run_s": r["run_s"], "error": r["error"]})
    with (out / "trials.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(slim[0]), lineterminator="\n")
        w.writeheader()
        for r in slim:
            w.writerow({k: ("" if v is None else (repr(v) if isinstance(v, float) else v)) for k, v in r.items()})
    for fn in ("best.toml", "best_k0.toml", "summary.md", "checks.json", "tune.json", "classical.json",
               "front.png"):
        shutil.copy(d / fn, out / fn)
    st = optuna.load_study(study_name=tune.STUDY_NAME, storage=tune._storage(d))
    ts = [t for t in st.get_trials(deepcopy=False) if t.datetime_complete is not None]
    span = (max(t.datetime_complete for t in ts) - min(t.datetime_start for t in ts)).total_seconds()
    ok = [r for r in slim if r["state"] == "complete"]
    best = min(ok, key=lambda r: (r["value"], r["trial"]))
    base = next(r for r in ok if r["trial"] == 0)
    checks = json.loads((d / "checks.json").read_text())
    res = {"sampler": name, "trials": len(rows), "failed": len(rows) - len(ok),
           "cases": cases, "objective": rec["objective"], "batch": rec["batch"],
           "search_span_s": span, "trial_build_s_median": float(np.median([float(r["build_s"]) for r in ok])),
           "trial_run_s_median": float(np.median([float(r["run_s"]) for r in ok])),
           "base": {k: base[k] for k in ("value", "effort_mean", "ratio_pos_gmean", "ratio_theta_gmean")},
           "best": {k: best[k] for k in ("trial", "value", "effort_mean", "ratio_pos_gmean", "ratio_theta_gmean")},
           "checks": {"tuned_paper_gains": _means(checks["tuned"].get("tuned")),
                      "tuned_own_k0": _means(checks["tuned"].get("tuned_k0"))}}
    for key, h in checks["heldout"].items():
        for k in ("best", "best_k0", "base"):
            res["checks"][f"{key}_{k}"] = _means(h.get(k))
    k0 = [r for r in checks["tuned"].get("tuned_k0", []) if not r.get("error")]
    res["best_k0_gains"] = k0[0]["base_gains"] if k0 else None
    return res


def main(argv) -> int:
    res = {"command": "bench/tune_study.sh SAMPLER BATCH 1500 (tpe 4, cmaes 14; both at once, "
                      "--workers 0 each, on the shared 2-core machine)",
           "studies": [collect(Path(a)) for a in argv]}
    res["trials_total"] = sum(s["trials"] for s in res["studies"])
    (DEST / "study.json").write_text(json.dumps(res, indent=2, sort_keys=True, default=float) + "\n")
    print(json.dumps(res, indent=1, default=float)[:3000])
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
