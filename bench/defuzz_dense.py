"""Every defuzzifier of the float evaluator against dense numeric integration of the same
aggregate (tests/dense_defuzz.py: the grid, the bounds and the constructed cut vectors)
-> bench/results/defuzz_dense.json.

Per output of specs/paper_fis.toml and of the .fis corpus in tests/data/fis, with each
spec's own implication and aggregation: --count cut vectors (random ones, then every
constructed coincidence), and per defuzzifier the largest distance from the dense value
(fraction of the output's range), how many fell outside the dense value's bound, and
whether the largest is within the target 1e-5 (the dense values' own bounds: centroid and
bisector ~d^2, far below it; mom / som / lom 2d, = 1e-5 at the default --grid-max).

mom / som / lom are held to the dense value's bound 2d (a flat top shorter than two cells
is read as a peak): where that exceeds the target, --recheck measures the values further
than half the target again on a finer grid.

--variant IMP/AGG runs only the paper's spec (or --system PATH) with that implication and
aggregation (e.g. min/probor, prod/probor; `all`: every implication x aggregation the
evaluator accepts; --outputs to name some of its outputs), merged into --out under
'variants' beside the rest. Each entry has, per defuzzifier, the worst distance, the dense
bound at that vector and the largest bound (what the grid spacing justifies).

Run: .venv/bin/python bench/defuzz_dense.py [--count N] [--grid G] [--grid-max G] [--seed S]
     .venv/bin/python bench/defuzz_dense.py --grid-max G --recheck SPEC:OUTPUT ... [--grid-fine G]
     .venv/bin/python bench/defuzz_dense.py --variant min/probor prod/probor [--outputs kth]
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import zlib
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from dense_defuzz import GRID, GRID_MAX, METHODS, Dense, cut_vectors  # noqa: E402
from lut_gen.fis_io import read_fis  # noqa: E402
from lut_gen.mamdani import FIS  # noqa: E402
from specfmt.fis_spec import METHODS as METHODS_OF, T_NORMS, load_spec  # noqa: E402
from test_lut_defuzz_dense import errors  # noqa: E402

TARGET = 1e-5
BATCH = 32


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--count", type=int, default=10_000, help="cut vectors per output (default 10000)")
    ap.add_argument("--grid", type=int, default=GRID, help=f"dense grid points, centroid/bisector (default {GRID})")
    ap.add_argument("--grid-max", type=int, default=GRID_MAX,
                    help=f"dense grid points, mom/som/lom (default {GRID_MAX})")
    ap.add_argument("--seed", type=int, default=2024)
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "defuzz_dense.json")
    ap.add_argument("--recheck", nargs="+", default=None, metavar="SPEC:OUTPUT",
                    help="only these outputs' mom / som / lom (the same vectors as --count and --seed "
                         "draw): each value further than TARGET / 2 from the --grid-max dense one is "
                         "measured again on --grid-fine points; merged into --out under 'recheck'")
    ap.add_argument("--grid-fine", type=int, default=1_000_001, help="grid points of --recheck (default 1000001)")
    ap.add_argument("--variant", nargs="+", default=None, metavar="IMP/AGG",
                    help="only the paper's spec (or --system) with this implication / aggregation "
                         "(e.g. min/probor), merged into --out under 'variants'; `all`: every "
                         f"implication x aggregation the evaluator accepts ({len(T_NORMS)} x "
                         f"{len(METHODS_OF['aggregation'])}), --count vectors each, merged under "
                         "'matrix' (one entry per pair, and the worst of them)")
    ap.add_argument("--outputs", nargs="+", default=None, metavar="NAME", help="with --variant: these outputs only")
    ap.add_argument("--system", default=None, metavar="PATH",
                    help="with --variant: this .fis or spec (a path under the repository) instead of the paper's")
    a = ap.parse_args(argv)
    if a.variant is not None:
        return _variants(a, argv)
    rng = np.random.default_rng(a.seed)
    specs = {"specs/paper_fis.toml": load_spec(ROOT / "specs" / "paper_fis.toml")}
    for p in sorted((ROOT / "tests" / "data" / "fis").glob("*.fis")):
        specs[str(p.relative_to(ROOT))] = read_fis(p)
    res = {"complete": False, "count_per_output": a.count, "grid": a.grid, "grid_max": a.grid_max, "target": TARGET,
           "seed": a.seed, "outputs": {}}
    t0 = time.time()
    worst = 0.0
    for name, spec, fis, j, o, ts, special, cuts in _vectors(specs, a.count, rng):
        if a.recheck is not None:
            if f"{name}:{o.name}" in a.recheck:
                _recheck(a, f"{name}:{o.name}", spec, fis, j, o, ts, cuts, argv)
            continue
        rec = _measure(spec, j, cuts, a)
        worst = max([worst] + [rec[m]["max_err"] for m in METHODS])
        rec["vectors"] = int(cuts.shape[0])
        rec["constructed"] = int(min(special.shape[0], cuts.shape[0]))
        rec["aggregation"] = f"{spec.implication}/{spec.aggregation}"
        res["outputs"][f"{name}:{o.name}"] = rec
        print(f"{name}:{o.name} {cuts.shape[0]} vectors "
              + " ".join(f"{m} {rec[m]['max_err']:.1e}" for m in METHODS), flush=True)
        _write(a.out, res, worst, t0, argv)     # each output as it is done (a long run)
    if a.recheck is None:
        res["complete"] = True
        _write(a.out, res, worst, t0, argv)
    return 0


def _measure(spec, j, cuts, a) -> dict:
    """Per defuzzifier: the worst distance from the dense value (fraction of the range), the
    dense bound at that vector (what the grid spacing justifies there: a distance within
    it is the grid's, not the evaluator's), the largest bound over the vectors, and how
    many fell outside their bound."""
    rec = {m: {"max_err": 0.0, "bound_at_max_err": 0.0, "max_bound": 0.0, "outside_bound": 0} for m in METHODS}
    for s in range(0, cuts.shape[0], BATCH):
        for m, (outside, dist, bound) in errors(spec, j, cuts[s:s + BATCH], a.grid, a.grid_max).items():
            r, k = rec[m], int(np.argmax(dist))
            if dist[k] >= r["max_err"]:
                r["max_err"], r["bound_at_max_err"] = float(dist[k]), float(bound[k])
            r["max_bound"] = max(r["max_bound"], float(np.max(bound)))
            r["outside_bound"] += int((outside > 0).sum())
    for m in METHODS:
        rec[m]["meets"] = rec[m]["max_err"] <= TARGET
    return rec


def _variants(a, argv) -> int:
    """The paper's spec under other implications / aggregations (each its own random draws)."""
    base = load_spec(ROOT / "specs" / "paper_fis.toml") if a.system is None else _system(a.system)
    section = "variants"
    if a.variant == ["all"]:
        a.variant = [f"{i}/{g}" for g in METHODS_OF["aggregation"] for i in T_NORMS]
        section = "matrix"
    for v in a.variant:
        imp, _, agg = v.partition("/")
        spec = dataclasses.replace(base, implication=imp, aggregation=agg)
        rng = np.random.default_rng(a.seed + zlib.crc32(v.encode()))
        for name, spec, fis, j, o, ts, special, cuts in _vectors({a.system or "specs/paper_fis.toml": spec}, a.count, rng):
            if a.outputs and o.name not in a.outputs:
                continue
            t0 = time.time()
            rec = _measure(spec, j, cuts, a)
            rec.update(vectors=int(cuts.shape[0]), constructed=int(min(special.shape[0], cuts.shape[0])),
                       aggregation=v, grid=a.grid, grid_max=a.grid_max, seed=a.seed,
                       seconds=round(time.time() - t0, 1),
                       command="bench/defuzz_dense.py " + " ".join(argv if argv is not None else sys.argv[1:]))
            res = json.loads(a.out.read_text()) if a.out.exists() else {}
            res.setdefault(section, {})[f"{name}[{v}]:{o.name}"] = rec
            if section == "matrix":
                res["matrix_worst"] = _worst(res["matrix"])
            a.out.parent.mkdir(parents=True, exist_ok=True)
            a.out.write_text(json.dumps(res, indent=1) + "\n")
            print(f"{name}[{v}]:{o.name} {cuts.shape[0]} vectors "
                  + " ".join(f"{m} {rec[m]['max_err']:.1e}/{rec[m]['outside_bound']}" for m in METHODS), flush=True)
    return 0


def _worst(entries: dict) -> dict:
    """Over entries: per defuzzifier the largest distance (and where), and every value
    outside its dense bound (entry, count)."""
    out = {}
    for m in METHODS:
        key = max(entries, key=lambda k: entries[k][m]["max_err"])
        out[m] = {"max_err": entries[key][m]["max_err"], "at": key,
                  "bound_at_max_err": entries[key][m]["bound_at_max_err"],
                  "outside_bound": {k: e[m]["outside_bound"] for k, e in entries.items()
                                    if e[m]["outside_bound"]}}
    out["entries"] = len(entries)
    return out


def _system(path: str):
    p = ROOT / path
    return read_fis(p) if p.suffix == ".fis" else load_spec(p)


def _vectors(specs, count, rng):
    """Per output of every spec, in order: its random and constructed cut vectors (the
    random generator's draws in this order, so that --recheck replays them)."""
    for name, spec in specs.items():
        fis = FIS.from_spec(spec)
        for j, o in enumerate(spec.outputs):
            ts = fis._term_set[j]
            special = cut_vectors(spec, j, ts, 0, rng)
            n_rand = max(count - special.shape[0], 0)
            cuts = np.concatenate([special, rng.uniform(0, 1, (n_rand, len(ts)))])[:max(count, 1)]
            yield name, spec, fis, j, o, ts, special, cuts[cuts.max(axis=1) > 0]


def _recheck(a, key, spec, fis, j, o, ts, cuts, argv) -> None:
    coarse = Dense(spec, j, ts, spec.implication, spec.aggregation, a.grid_max)
    fine = Dense(spec, j, ts, spec.implication, spec.aggregation, a.grid_fine)
    rec = {m: {"max_err_grid_max": 0.0, "remeasured": 0, "max_err": 0.0, "worst_cuts": None}
           for m in ("mom", "som", "lom")}
    for s in range(0, cuts.shape[0], BATCH):
        c = cuts[s:s + BATCH]
        r = coarse.defuzz(c, parts=("max",))
        for m, e in rec.items():
            v = (fis.defuzz(j, c, m) - o.lo) / o.span
            dist = np.nan_to_num(np.abs(v - r[m]), nan=1.0)
            e["max_err_grid_max"] = max(e["max_err_grid_max"], float(dist.max()))
            for k in range(c.shape[0]):
                if dist[k] > TARGET / 2:
                    e["remeasured"] += 1
                    dist[k] = abs(v[k] - fine.defuzz(c[k:k + 1], parts=("max",))[m][0])
            k = int(np.argmax(dist))
            if dist[k] >= e["max_err"]:
                e["max_err"], e["worst_cuts"] = float(dist[k]), [round(float(x), 9) for x in c[k]]
    for m, e in rec.items():
        e["meets"] = e["max_err"] <= TARGET
    res = json.loads(a.out.read_text()) if a.out.exists() else {}
    res.setdefault("recheck", {})[key] = dict(rec, grid_fine=a.grid_fine, vectors=int(cuts.shape[0]),
                                              command="bench/defuzz_dense.py " + " ".join(
                                                  argv if argv is not None else sys.argv[1:]))
    a.out.write_text(json.dumps(res, indent=1) + "\n")
    print(key, " ".join(f"{m} {e['max_err_grid_max']:.1e} -> {e['max_err']:.1e} ({e['remeasured']} re-measured)"
                        for m, e in rec.items()), flush=True)


def _write(path: Path, res: dict, worst: float, t0: float, argv) -> None:
    res["worst_max_err"] = worst
    res["meets"] = worst <= TARGET and res.get("complete", False)
    res["seconds"] = round(time.time() - t0, 1)
    res["command"] = "bench/defuzz_dense.py " + " ".join(argv if argv is not None else sys.argv[1:])
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(res, indent=1) + "\n")


if __name__ == "__main__":
    raise SystemExit(main())
