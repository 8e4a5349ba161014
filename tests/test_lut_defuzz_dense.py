"""Every defuzzifier of the float evaluator (lut_gen.mamdani) against plain numeric
integration of the same aggregate on a dense grid (tests/dense_defuzz.py, where the bounds
are derived), for each output of the paper's spec and of the .fis corpus, and for every
implication x aggregation on the paper's spec: random cut vectors and coincidences built
on purpose (cuts of 0 and 1, equal cuts, cuts at the levels where sets cross, pairs of cuts
whose clipped corners meet). A few dozen vectors per output here (DENSE_SEED=n draws
others); bench/defuzz_dense.py runs --count per output and records them in
bench/results/defuzz_dense.json. Under probor aggregation mom / som / lom are taken on
P = 1 - aggregate = prod(1 - g), ties relative to its least value, by the evaluator and by
the yardstick alike (tests/dense_defuzz.py): with many rules the top is within 1e-10 of 1,
where an absolute tie would take a stretch of a smooth top for a plateau (the Einstein and
Hamacher sums likewise). Every implication x aggregation the evaluator accepts is held on
two small systems (hvac's fan, the tipper's), a few vectors each."""
from __future__ import annotations

import dataclasses
import functools
import os
import zlib
from pathlib import Path

import numpy as np
import pytest

from dense_defuzz import METHODS, Dense, cut_vectors
from lut_gen.fis_io import read_fis
from lut_gen.mamdani import FIS, PROBOR_SPLIT
from lut_gen.mamdani_general import SPLIT
from specfmt.fis_spec import METHODS as METHODS_OF, T_NORMS, load_spec

ROOT = Path(__file__).resolve().parent.parent
TARGET = 1e-5           # of the output range
FLOAT = 1e-12           # rounding of the evaluator's own sums
# coarser grids than the bench's (there: d = 2.5e-5 and 5e-6) keep this file to seconds;
# the bounds follow d, and mom / som / lom are held to theirs (2d = 4e-5), the rest to TARGET
GRID, GRID_MAX = 20_001, 50_001
SEED = int(os.environ.get("DENSE_SEED", "0"))   # another seed: other random cut vectors


@functools.lru_cache(maxsize=None)
def _spec(name):
    # (a spec is frozen: the cases share one reading)
    return load_spec(ROOT / "specs" / "paper_fis.toml") if name == "paper" else read_fis(ROOT / "tests" / "data" / "fis" / f"{name}.fis")


CASES = [("paper", None, None), ("hvac_4in", None, None), ("mf_zoo", None, None),
         ("quirks", None, None), ("tipper", None, None)]
CASES += [("paper", imp, agg) for imp in ("min", "prod") for agg in ("max", "sum", "probor")
          if (imp, agg) != ("min", "max")]


CURVED_AGG = ("probor", "einstein_sum", "hamacher_sum")
CURVED_IMP = ("einstein_product", "hamacher_product")
assert PROBOR_SPLIT == SPLIT

_CACHE: dict = {}


def _cached(key, spec, make):
    # per spec object (kept alive beside its entry, so its id is not reused): the bench
    # calls errors() a few hundred times per output
    if key not in _CACHE:
        _CACHE[key] = (spec, make())
    return _CACHE[key][1]


def _fis(spec):
    return _cached(("fis", id(spec)), spec, lambda: FIS.from_spec(spec))


def _dense(spec, j, ts, grid):
    # the memberships on the grid are shared by every implication x aggregation of one
    # output (dataclasses.replace keeps the output's own object): only the operators differ
    o = spec.outputs[j]
    base = _cached(("dense", id(o), tuple(ts), spec.output_samples, grid), o,
                   lambda: Dense(spec, j, ts, spec.implication, spec.aggregation, grid))
    return base.with_operators(spec.implication, spec.aggregation)


def errors(spec, j, cuts, grid=GRID, grid_max=GRID_MAX, methods=METHODS) -> dict:
    """Per method, per row: how far the evaluator is outside the dense value's bound (0 if
    inside), its plain distance from the dense value, and that bound (fractions of the
    range; the bisector's bound is the width of the interval where the dense running area
    may reach half)."""
    fis = _fis(spec)
    o = spec.outputs[j]
    ts = fis._term_set[j]
    dn = _dense(spec, j, ts, grid)
    dn_max = _dense(spec, j, ts, grid_max)
    areas = {"centroid", "bisector"} & set(methods)
    # probor is a product of edges between the evaluator's points, not a straight line (so
    # are the Einstein and Hamacher norms): the evaluator splits its sample intervals (step h,
    # the same split for every curved aggregate), so its areas are off by
    # h^2 / 12 * integral |f''| (that integral from the dense second differences); its
    # maximum is exact (at its points, where log(1 - f) is concave between them)
    f = dn.aggregate(cuts, dn.m) if areas else None
    if (spec.aggregation in CURVED_AGG or spec.implication in CURVED_IMP) and areas:
        h = 1.0 / ((spec.output_samples - 1) * PROBOR_SPLIT)
        e_eval = h * h / 12 * np.abs(np.diff(f, 2, axis=1)).sum(axis=1) / dn.d
    else:
        e_eval = np.zeros(cuts.shape[0])
    dense = dn.defuzz(cuts, slack=2 * e_eval, parts=("area",), f=f) if areas else {}
    dmax = dn_max.defuzz(cuts, parts=("max",)) if set(methods) - areas else {}
    res = {}
    for method in methods:
        v = (fis.defuzz(j, cuts, method) - o.lo) / o.span
        if method == "centroid":
            dist = np.abs(v - dense["centroid"])
            bound = dense["centroid_bound"]
            out = dist - bound
        elif method == "bisector":
            lo, hi = dense["bisector_lo"], dense["bisector_hi"]
            out = np.maximum(lo - v, v - hi)
            dist = np.maximum(out, 0.0)
            bound = hi - lo
        else:
            dist = np.abs(v - dmax[method])
            bound = dmax["mom_bound"] if method == "mom" else dmax["max_bound"]
            out = dist - bound
        # no area (a drastic product of triangles is spikes alone): no centroid, no bisector;
        # the dense area of a spike on a grid point is within its own bound of none
        none = np.isnan(v) & ~(dense["centroid_bound"] < 1) if method in areas else False
        res[method] = (np.where(none, 0.0, np.nan_to_num(np.maximum(out - FLOAT, 0.0), nan=1.0)),
                       np.where(none, 0.0, np.nan_to_num(dist, nan=1.0)), np.where(none, 0.0, bound))
    return res


@pytest.mark.parametrize("name,imp,agg", CASES, ids=[f"{n}-{i or 'own'}-{a or 'own'}" for n, i, a in CASES])
def test_every_defuzzifier_matches_dense_integration(name, imp, agg):
    spec = _spec(name)
    if imp:
        spec = dataclasses.replace(spec, implication=imp, aggregation=agg)
    fis = _fis(spec)
    rng = np.random.default_rng(zlib.crc32(f"{name} {imp} {agg}".encode()) + SEED)
    outputs = range(len(spec.outputs)) if not imp else [spec.outputs.index(next(o for o in spec.outputs if o.name == "kth"))]
    for j in outputs:
        cuts = cut_vectors(spec, j, fis._term_set[j], 6, rng)
        # a sample of the constructed ones (fewer where every rule is a term: 45 for k_theta)
        keep = 40 if agg in (None, "max") else 16
        if cuts.shape[0] > keep:
            cuts = cuts[np.r_[0:8, rng.choice(np.arange(8, cuts.shape[0]), keep - 8, replace=False)]]
        for method, (outside, dist, _) in errors(spec, j, cuts).items():
            k = int(np.argmax(outside))
            assert outside[k] == 0, (f"{spec.outputs[j].name} {method}: {dist[k]:.2e} from the dense value, "
                                     f"outside its bound, at cuts {np.round(cuts[k], 6).tolist()}")
            if agg != "probor" and method in ("centroid", "bisector"):
                assert dist.max() <= TARGET, f"{spec.outputs[j].name} {method}: {dist.max():.2e} of the range"


def test_clipped_corners_meeting_do_not_move_the_bisector():
    # the seam: k_theta's S clipped at 0.02495 falls to its cut exactly where M, clipped at
    # 0.97505, rises to its own; the evaluator gave that corner (7.4376) for the bisector
    spec = _spec("paper")
    j = [o.name for o in spec.outputs].index("kth")
    cut = np.array([[0.02495, 0.97505, 0.0]])
    got = _fis(spec).defuzz(j, cut, "bisector")[0]
    assert got == pytest.approx(7.46801446, abs=1e-6)
    (outside, dist, _), = [errors(spec, j, cut)["bisector"]]
    assert outside[0] == 0 and dist[0] <= TARGET


def test_a_gap_in_the_set_keeps_the_running_area():
    # hvac's first output with `medium` unfired: `low` ends at 40, `high` starts at 60.
    # The running area must carry on over the gap (it restarted at 0 after it); with equal
    # halves any point of the gap bisects
    spec = _spec("hvac_4in")
    cut = np.array([[0.3, 0.0, 0.9], [0.9, 0.0, 0.3], [0.5, 0.0, 0.5], [1.0, 0.0, 1.0]])
    for method, (outside, dist, _) in errors(spec, 0, cut).items():
        assert outside.max() == 0 and dist.max() <= TARGET, method
    got = _fis(spec).defuzz(0, cut[2:], "bisector")
    assert ((got >= 40 - 1e-5 * 100) & (got <= 60 + 1e-5 * 100)).all()


def test_two_tied_plateaus_weigh_by_length():
    # S and H of k_theta both at 0.5: M is [3.75, 6.25] and [9.25, 12.75]; mom the middle
    # by length (as MATLAB's and skfuzzy's mean over a fine even universe), som / lom ends
    spec = _spec("paper")
    j = [o.name for o in spec.outputs].index("kth")
    fis = _fis(spec)
    cut = np.array([[0.5, 0.0, 0.5]])
    mom = (2.5 * 5.0 + 3.5 * 11.0) / 6.0
    assert fis.defuzz(j, cut, "mom")[0] == pytest.approx(mom, abs=1e-9)
    assert fis.defuzz(j, cut, "som")[0] == pytest.approx(3.75, abs=1e-9)
    assert fis.defuzz(j, cut, "lom")[0] == pytest.approx(12.75, abs=1e-9)


def test_a_peak_flat_to_rounding_has_no_length():
    # mf_zoo's fan: `mid` (gbellmf b=3) sampled every 0.005 is 2.4e-10 below 1 beside its
    # peak, so the straight lines through those samples stay within the 1e-12 tie for 2e-5
    # either side of 0.5; the maximum set there is the one point 0.5 (the yardstick once read
    # it as that long a plateau, and pulled mom 1.8e-4 off `high`'s [0.9, 1])
    spec = _spec("mf_zoo")
    fis = _fis(spec)
    cut = np.array([[1.0, 1.0, 1.0, 1.0], [0.0, 1.0, 0.0, 0.0]])
    assert fis.defuzz(0, cut[:1], "mom")[0] == pytest.approx(0.95, abs=1e-12)
    assert fis.defuzz(0, cut[1:], "som")[0] == pytest.approx(0.5, abs=1e-12)
    assert fis.defuzz(0, cut[1:], "lom")[0] == pytest.approx(0.5, abs=1e-12)
    for method, (outside, dist, _) in errors(spec, 0, cut).items():
        assert outside.max() == 0 and dist.max() <= TARGET, (method, dist)


@pytest.mark.parametrize("imp", ["min", "prod"])
def test_probor_tops_near_one_keep_their_maximum(imp):
    # every rule of k_theta at one cut: probor's top is 1 - 0.1^18 (0.9), 1 - 0.01^18 (0.99)
    # or 1 (cut 1, where a set peaks); within an absolute 1e-12 of that top lie stretches of
    # its smooth sides, which the evaluator once took for plateaus (lom 0.3 of range off)
    spec = dataclasses.replace(_spec("paper"), implication=imp, aggregation="probor")
    j = [o.name for o in spec.outputs].index("kth")
    t_n = len(FIS.from_spec(spec)._term_set[j])
    cut = np.array([np.full(t_n, v) for v in (0.5, 0.9, 0.99, 1.0)])
    for method in ("mom", "som", "lom"):
        outside, dist, _ = errors(spec, j, cut)[method]
        assert outside.max() == 0, (method, dist)


IMPLICATIONS = T_NORMS
AGGREGATIONS = METHODS_OF["aggregation"]


@pytest.mark.parametrize("agg", AGGREGATIONS)
def test_every_implication_under_every_aggregation_matches_dense_integration(agg):
    # every T-norm the evaluator accepts as implication x this S-norm (or sum) x every
    # defuzzifier, on two small systems (hvac's fan: triangles that overlap, with shoulders;
    # the tipper's: triangles with gaps between): their kinks, jumps (bounded / drastic /
    # nilpotent norms), curved pieces (Einstein, Hamacher) and spikes (a drastic product of
    # a triangle is its cut at the apex alone)
    # (coarser grids than the other cases': the bounds follow, and a jump or kink the
    # evaluator misses costs it a sample step's share, 1e-3 of the range)
    for name, count in (("hvac_4in", 4), ("tipper", 8)):
        for imp in IMPLICATIONS:
            spec = dataclasses.replace(_spec(name), implication=imp, aggregation=agg)
            fis = _fis(spec)
            rng = np.random.default_rng(zlib.crc32(f"{name} {imp} {agg}".encode()) + SEED)
            cuts = cut_vectors(spec, 0, fis._term_set[0], 1, rng)
            cuts = cuts[np.r_[0:2, rng.choice(np.arange(2, cuts.shape[0]), count - 2, replace=False)]]
            for method, (outside, dist, bound) in errors(spec, 0, cuts, GRID // 2, GRID_MAX // 2).items():
                k = int(np.argmax(outside))
                assert outside[k] == 0, (f"{name} {imp}/{agg} {method}: {dist[k]:.2e} from the dense value, "
                                         f"outside its bound {bound[k]:.2e}, at cuts {np.round(cuts[k], 6).tolist()}")
                # where the dense value is that sharp, the target itself
                sharp = bound <= TARGET / 2
                assert (dist[sharp] <= TARGET).all(), f"{name} {imp}/{agg} {method}: {dist[sharp].max():.2e}"


@pytest.mark.parametrize("agg", ["einstein_sum", "hamacher_sum"])
def test_smooth_sums_near_one_keep_their_maximum(agg):
    # as probor's: every rule of k_theta at one cut puts the Einstein / Hamacher sum within
    # 1e-10 of 1 or at it, where an absolute tie would take stretches of its sides for a top
    spec = dataclasses.replace(_spec("paper"), implication="min", aggregation=agg)
    j = [o.name for o in spec.outputs].index("kth")
    t_n = len(FIS.from_spec(spec)._term_set[j])
    cut = np.array([np.full(t_n, v) for v in (0.5, 0.9, 1.0)])
    for method, (outside, dist, _) in errors(spec, j, cut, methods=("mom", "som", "lom")).items():
        assert outside.max() == 0, (method, dist)
