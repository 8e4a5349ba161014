"""The cost of a `hil tune` trial's table build (lut_gen's exact kind, in memory), before
and after the exact kind stopped computing the clip levels it only checked for "no rule
fires here": CPU seconds per build of the paper spec and of moved specs (hil tune's
parameters drawn at random), the old check (reachable_clips) beside the new one
(unfired_output) in one run, and the artifact bytes of both builds compared.

    .venv/bin/python bench/tune_build.py      # -> bench/results/tune_build.json
"""
from __future__ import annotations

import json
import math
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from hil.studies import tune  # noqa: E402
from lut_gen import rules_compile as rc  # noqa: E402
from specfmt.fis_spec import load_spec  # noqa: E402

RESULT = ROOT / "bench" / "results" / "tune_build.json"


def _old_compile(spec, kind, calib):
    """compile_kind with the clip levels computed and checked, as before."""
    real = rc.unfired_output

    def via_clips(fis):
        for j, c in enumerate(rc.reachable_clips(fis)):
            if (c.max(axis=1) <= 0).any():
                return j
        return None
    rc.unfired_output = via_clips
    try:
        return rc.compile_kind(spec, kind, calib)
    finally:
        rc.unfired_output = real


def _cpu(fn, n):
    t = time.process_time()
    for _ in range(n):
        out = fn()
    return (time.process_time() - t) / n, out


def main() -> int:
    from lut_gen import artifact
    from specfmt.vehicle import DEFAULT_VEHICLE, load_vehicle
    base = load_spec(str(ROOT / "specs" / "paper_fis.toml"))
    space = tune.space_of(base)
    names = [n for vs in space for n in vs.param_names()]
    rng = np.random.default_rng(5)
    specs = [base] + [tune.load_text(tune.spec_text(tune.apply_params(
        base, space, {n: float(rng.uniform(-math.log(4), math.log(4))) for n in names}))) for _ in range(4)]
    veh = load_vehicle(DEFAULT_VEHICLE)
    load0 = os.getloadavg()[0]
    old_s, new_s, same = [], [], True
    for spec in specs:
        cal = artifact.calibration(veh, spec.classical, 1000.0)
        t_old, (d_old, _) = _cpu(lambda: _old_compile(spec, "exact", cal), 3)
        t_new, (d_new, _) = _cpu(lambda: rc.compile_kind(spec, "exact", cal), 3)
        old_s.append(t_old)
        new_s.append(t_new)
        same &= d_old == d_new
    t_trial, _ = _cpu(lambda: tune.build_artifact(specs[1]), 5)
    res = {"machine": {"cpus": os.cpu_count(), "platform": platform.platform(),
                       "python": platform.python_version()},
           "note": "CPU seconds per build on a shared 2-core machine; load averages recorded",
           "load_before": load0, "load_after": os.getloadavg()[0],
           "specs": len(specs), "bytes_identical": bool(same),
           "exact_build_cpu_s_before_median": float(np.median(old_s)),
           "exact_build_cpu_s_after_median": float(np.median(new_s)),
           "speedup": float(np.median(old_s) / np.median(new_s)),
           "tune_build_artifact_cpu_s": t_trial}
    RESULT.write_text(json.dumps(res, indent=2, sort_keys=True) + "\n")
    print(json.dumps(res, indent=2, sort_keys=True))
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
