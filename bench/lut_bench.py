"""Benchmark of lut_gen / firmware_py.lut -> bench/results/lut.json.

  build time of the paper spec (default flags); 4-gain lookup through firmware_py.lut vs one
  skfuzzy.control compute (ratio); max/RMS error and bytes of the default table, of
  non-uniform tables under --max-bytes and of uniform grids at 2, 4, 8 and 16 KiB.

Run: .venv/bin/python bench/lut_bench.py [--skfuzzy-points N] [--lookups N]
"""
from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from firmware_py.lut import load_artifact  # noqa: E402
from lut_gen.build import build, random_points, verify  # noqa: E402
from lut_gen.mamdani import FIS  # noqa: E402
from specfmt.fis_spec import load_spec, membership  # noqa: E402
from specfmt.vehicle import load_vehicle  # noqa: E402

BUDGETS = (2048, 4096, 8192, 16384)


def skfuzzy_sim(fis):
    import skfuzzy.control as ctrl
    ants = []
    for v, uu in zip(fis.inputs, fis.in_u):
        a = ctrl.Antecedent(uu, v.name)
        for s in v.sets:
            a[s.label] = membership(v, s, uu)
        ants.append(a)
    cons = []
    for o in fis._out:
        c = ctrl.Consequent(o.u, o.var.name, defuzzify_method=fis.spec.defuzzifier)
        for s, m in zip(o.var.sets, o.m):
            c[s.label] = m
        cons.append(c)
    rules = []
    for r in fis.spec.rules:
        ante = ants[0][fis.inputs[0].labels[r[0]]] & ants[1][fis.inputs[1].labels[r[1]]] & ants[2][fis.inputs[2].labels[r[2]]]
        rules.append(ctrl.Rule(ante, [c[o.labels[r[3 + j]]] for j, (c, o) in enumerate(zip(cons, fis.outputs))]))
    return ctrl.ControlSystemSimulation(ctrl.ControlSystem(rules), cache=False)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--skfuzzy-points", type=int, default=30)
    ap.add_argument("--lookups", type=int, default=20000)
    ap.add_argument("-o", "--output", default=str(ROOT / "bench" / "results" / "lut.json"))
    a = ap.parse_args()
    spec = load_spec(ROOT / "specs" / "paper_fis.toml")
    veh = load_vehicle()
    fis = FIS.from_spec(spec)

    t0 = time.perf_counter()
    data, rep, comp, tables = build(spec, veh)
    t_build = time.perf_counter() - t0
    art = load_artifact(data)

    pts = random_points(fis, a.lookups, 11).tolist()
    t0 = time.perf_counter()
    for p in pts:
        art.gains(*p)
    t_lut = (time.perf_counter() - t0) / len(pts)

    sim = skfuzzy_sim(fis)
    sk_pts = random_points(fis, a.skfuzzy_points, 12) / 65536
    t0 = time.perf_counter()
    for p in sk_pts:
        sim.input["ex"], sim.input["ey"], sim.input["eth"] = abs(p[0]), abs(p[1]), p[2]
        sim.compute()
    t_sk = (time.perf_counter() - t0) / len(sk_pts)

    t0 = time.perf_counter()
    fis.evaluate(*(random_points(fis, 20000, 13).T / 65536))
    t_np = (time.perf_counter() - t0) / 20000

    def summary(ts):
        return {"bytes": int(sum(t.nbytes for t in ts)),
                "max": {t.name: round(t.max_err, 5) for t in ts},
                "rms": {t.name: round(t.rms_err, 6) for t in ts},
                "worst_max": round(max(t.max_err for t in ts), 5),
                "breakpoints": {t.name: [len(b) for b in t.bps] for t in ts}}

    sizes = []
    for b in BUDGETS:
        nonu = comp.build(max_bytes=b)
        uni = comp.uniform_for_bytes(b)
        sizes.append({"budget_bytes": b, "nonuniform": summary(nonu), "uniform": summary(uni)})
    out = {
        "machine": {"python": platform.python_version(), "cpu": platform.processor() or platform.machine()},
        "build_seconds": round(t_build, 2), "build_target_seconds": 10,
        "lookup_4_gains_us": round(t_lut * 1e6, 2),
        "skfuzzy_compute_ms": round(t_sk * 1e3, 2),
        "lookup_speedup_vs_skfuzzy": round(t_sk / t_lut, 1), "speedup_target": 4000,
        "numpy_evaluator_us_per_point": round(t_np * 1e6, 2),
        "default_table": {"tol": 0.005, **summary(tables), "file_bytes": len(data),
                          "random_point_check": verify(art, fis, 2000, 99)},
        "uniform_same_bytes_as_default": rep["uniform_same_bytes"],
        "by_budget": sizes,
    }
    Path(a.output).parent.mkdir(parents=True, exist_ok=True)
    Path(a.output).write_text(json.dumps(out, indent=2) + "\n")
    print(json.dumps({k: out[k] for k in ("build_seconds", "lookup_4_gains_us", "skfuzzy_compute_ms",
                                          "lookup_speedup_vs_skfuzzy")}))
    for s in sizes:
        print(s["budget_bytes"], "nonuniform", s["nonuniform"]["worst_max"], "uniform", s["uniform"]["worst_max"])
    return 0


if __name__ == "__main__":
    sys.exit(main())
