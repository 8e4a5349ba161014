"""Plain numeric defuzzification of an output's aggregate on a dense even grid, and cut
vectors that hit the float evaluator's degenerate cases on purpose: the yardstick of
tests/test_lut_defuzz_dense.py and bench/defuzz_dense.py. Nothing here comes from the
evaluator: the sets are evaluated by specfmt's formulas at the grid points, the aggregate
by numpy's min / max / product, the integrals by the trapezoid rule, the maximum set by
comparison with its top.

Coordinates are normalised to the output's range (x in [0, 1], grid step d), so every
value and bound is a fraction of the range.
"""
from __future__ import annotations

import copy
import warnings

import numpy as np

from specfmt.fis_spec import PIECEWISE_LINEAR, membership, universe

GRID = 40_001           # grid points over the range for centroid and bisector: d = 2.5e-5
GRID_MAX = 200_001      # and for mom / som / lom (their bound is d itself): d = 5e-6
TIE = 1e-12             # the evaluator's convention: within 1e-12 of the top counts as maximal
PEAK_TIE = 1e-9         # a peak's height from its edges is exact to rounding: ties within this
COLLINEAR = 1e-15       # a grid point this close to the line through two others is on it (rounding)
# probor (and the Einstein / Hamacher sums): the maximum is taken on P, the aggregate's
# distance from 1 (a product of the implied sets' own), with the evaluator's tie relative to
# P's least value; P is 0 only where a set cut at 1 is 1, at its apex or top, which the
# apexes (exact at the universe's values) give
P_TIE = 1e-9
ZOOM, ZOOM_ROUNDS = 17, 14  # a peak's window: this many points, shrunk 8x a round (2d -> 1e-16)
METHODS = ("centroid", "bisector", "mom", "som", "lom")

def _ratio(num, den, at_zero):
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(den == 0, at_zero, num / den)


# the T-norms (implication of a set m by its level c) and S-norms (aggregation) by their
# definitions (fuzzylite's, MATLAB's min / prod / max / probor / sum), written out here
IMPLY = {
    "min": np.minimum,
    "prod": np.multiply,
    "einstein_product": lambda c, m: c * m / (2.0 - (c + m - c * m)),
    "hamacher_product": lambda c, m: _ratio(c * m, c + m - c * m, 0.0),
    "bounded_difference": lambda c, m: np.maximum(0.0, c + m - 1.0),
    "drastic_product": lambda c, m: np.where(c == 1.0, m, np.where(m == 1.0, c, 0.0)),
    "nilpotent_minimum": lambda c, m: np.where(c + m > 1.0, np.minimum(c, m), 0.0),
}
AGGREGATE = {
    "max": np.maximum,
    "sum": np.add,
    "probor": lambda a, b: a + b - a * b,
    "einstein_sum": lambda a, b: (a + b) / (1.0 + a * b),
    # (a + b - 2ab) / (1 - ab) is 1 - (1 - a)(1 - b) / (1 - ab), 1 - ab = (1 - a) + a (1 - b):
    # no difference of near values (the first form's two go to 0 together near 1)
    "hamacher_sum": lambda a, b: 1.0 - _ratio((1.0 - a) * (1.0 - b), (1.0 - a) + a * (1.0 - b), 0.0),
    "bounded_sum": lambda a, b: np.minimum(1.0, a + b),
    "drastic_sum": lambda a, b: np.where(a == 0.0, b, np.where(b == 0.0, a, 1.0)),
    "nilpotent_maximum": lambda a, b: np.where(a + b < 1.0, np.maximum(a, b), 1.0),
}
# near 1 these are smooth (many rules: within 1e-10 of 1): their maximum is taken on the
# distance from 1, R, as a product of the implied sets' own distances q = 1 - g
# (Einstein: R_a R_b / (1 + a b); Hamacher: R_a R_b / (R_a + R_b - R_a R_b))
REST = {
    "probor": lambda r, q, a, g: r * q,
    "einstein_sum": lambda r, q, a, g: r * q / (1.0 + a * g),
    "hamacher_sum": lambda r, q, a, g: _ratio(r * q, r + q - r * q, 0.0),
}


class Dense:
    """Output j of spec, its term -> set map and operators, on a grid of `grid` points."""

    def __init__(self, spec, j: int, term_set, imp: str, agg: str, grid: int = GRID):
        var = spec.outputs[j]
        self.var, self.term_set, self.imp, self.agg = var, list(term_set), imp, agg
        u = universe(var, spec.output_samples)
        # a trimf / trapmf is its formula; any other set (or a zero-width ramp) is, by the
        # evaluator's definition, the straight lines through its values at the output
        # universe's samples
        self._sampled = [None if s.kind in PIECEWISE_LINEAR and not s.degenerate
                         else (u, membership(var, s, u)) for s in var.sets]
        self.x = np.linspace(0.0, 1.0, grid)
        self.d = self.x[1] - self.x[0]
        self.m = self.sets_at(self.x)
        # where a set is 1 (its vertices are universe samples): a drastic product of a
        # triangle is its cut there alone, a spike no grid point meets; looked at directly
        # (their memberships taken at the universe's own values: exactly 1 there)
        mu = np.array([membership(var, s, u) if smp is None else smp[1] for s, smp in zip(var.sets, self._sampled)])
        top = (mu >= 1.0).any(axis=0)
        self.apex, self.apex_m = (u[top] - var.lo) / var.span, mu[:, top]
        # peaks this close to the top count as maximal (max / sum aggregation; probor's
        # maximum is taken on its distance from 1, _maxima_probor)
        self.peak_tie = PEAK_TIE

    def sets_at(self, xn) -> np.ndarray:
        """(n_sets, *xn.shape) memberships at normalised points xn."""
        x = self.var.lo + np.asarray(xn) * self.var.span
        return np.array([membership(self.var, s, x) if smp is None else np.interp(x, *smp)
                         for s, smp in zip(self.var.sets, self._sampled)])

    def aggregate(self, cut, m) -> np.ndarray:
        """The aggregated set for rows of term levels cut (B, T) where the sets are m
        (n_sets, G) (the same points for every row) or (n_sets, B, P) (points per row)."""
        f = np.zeros((cut.shape[0], m.shape[-1]))
        cut = np.nan_to_num(cut, nan=0.0)
        for t, s in enumerate(self.term_set):
            f = AGGREGATE[self.agg](f, IMPLY[self.imp](cut[:, t:t + 1], m[s]))
        return f

    def rest(self, cut, m):
        """1 - aggregate for probor and the Einstein / Hamacher sums, with full relative
        precision near 1 (probor's: the product P = prod(1 - g)); (B, points) as
        aggregate's, and None (once its least factor, which nothing read)."""
        shape = (cut.shape[0], m.shape[-1])
        f, p = np.zeros(shape), np.ones(shape)
        cut = np.nan_to_num(cut, nan=0.0)
        for t, s in enumerate(self.term_set):
            g = IMPLY[self.imp](cut[:, t:t + 1], m[s])
            p = REST[self.agg](p, 1.0 - g, f, g)
            if self.agg == "einstein_sum":      # (the one rest that needs the aggregate)
                f = AGGREGATE[self.agg](f, g)
        return p, None

    def with_operators(self, imp: str, agg: str) -> "Dense":
        """The same output, sets and grid under other operators (the memberships on the
        grid are the expensive part, and do not depend on them)."""
        other = copy.copy(self)
        other.imp, other.agg = imp, agg
        return other

    def defuzz(self, cut, slack=0.0, parts=("area", "max"), f=None) -> dict:
        """Every defuzzifier for each row of cut, with the bounds below (`slack`: an error
        of the compared value's own areas, per row, to widen them by). Derivation:

        centroid. The aggregate is piecewise linear (the sampled sets linear between their
        samples; probor, a product of edges, is smooth between its bends); the trapezoid
        rule is exact on a grid cell without a bend, and a bend of slope change D at t in a
        cell of width d costs D t (d - t) / 2 <= D d^2 / 8. The second differences see the
        slope changes: sum |f[i+1] - 2 f[i] + f[i-1]| = d sum D (one bend per stencil), so
        the area is off by eA <= d / 8 * sum |second differences|, doubled here for bends
        that share a cell (for probor the same sum bounds its d^2 / 12 * integral |f''|).
        The first moment is off by at most eA too (x <= 1): the centroid by
        (eM + c eA) / A <= 2 eA / A.

        bisector. The running area is off by at most eA at a grid point, half the total by
        eA / 2, and read between grid points by linear interpolation by at most
        d^2 max|f'| / 8: with eT the sum, every point where the dense running area is within
        eT of half the total may bisect. The evaluator's value must lie in [lo, hi], the
        points where the dense running area reaches half - eT and half + eT. (In a gap of
        the set that interval is the gap: any point of it bisects.)

        mom / som / lom. The maximum set M: where f is within TIE of its top. Where that is
        longer than two cells, M has length: each of its ends is where the edge coming
        through the two grid points before it reaches the top (_run_ends: extrapolated
        across the cells where the edge is within TIE of the top already, exact unless a
        bend is that close, off by at most d then); mom is the length-weighted middle
        sum(e^2 - s^2) / 2 / sum(e - s) (its bound 2d times sum |end - mom| / length, at
        least 1: plateaus far apart weigh each end's error by its lever). Elsewhere M is peaks (a cut of 1 on triangles) or
        shorter than two cells: each within d of a grid point that is a local maximum whose
        height (where its two edges meet) is within PEAK_TIE of the highest, outside the
        runs; mom is their mean. som / lom: the first / last of the ends and peaks. Bound
        2d: a flat top shorter than two cells is read as a peak at its highest grid point,
        its ends within 2d of it.

        Under probor the same on P = 1 - f = prod(1 - g) (_maxima_probor): runs where P is
        within P_TIE of its least value (relative), and the local minima of P, each found by
        zooming in on the grid (ZOOM points over the two cells around it, again around the
        least of those, ZOOM_ROUNDS times: down to x's own resolution), tied within P_TIE
        of the least, or below P_ZERO where that least is (a zero). Same bound 2d.
        """
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)       # all-NaN rows of nanmin
            return self._defuzz(cut, slack, parts, f)

    def _defuzz(self, cut, slack, parts, f) -> dict:
        x, d = self.x, self.d
        if "area" in parts and f is None:
            f = self.aggregate(cut, self.m)
        out = {}
        if "area" in parts:
            out.update(self._areas(x, d, f, np.arange(f.shape[0]), slack))
        if "max" in parts:
            if self.agg in REST:
                out.update(self._maxima_probor(x, d, cut))
            else:
                out.update(self._maxima(x, d, self.aggregate(cut, self.m) if f is None else f, cut))
        return out

    def _areas(self, x, d, f, rows, slack) -> dict:
        """centroid and bisector (see defuzz)."""
        n = f.shape[0]
        area = d * (f.sum(axis=1) - (f[:, 0] + f[:, -1]) / 2)
        xf = f * x
        mom1 = d * (xf.sum(axis=1) - (xf[:, 0] + xf[:, -1]) / 2)
        e_area = 2 * d / 8 * np.abs(np.diff(f, 2, axis=1)).sum(axis=1)
        out = {"area": area, "centroid": mom1 / area, "centroid_bound": (2 * e_area + slack) / area}

        run = np.concatenate([np.zeros((n, 1)), np.cumsum(d * (f[:, 1:] + f[:, :-1]) / 2, axis=1)], axis=1)
        slope = np.abs(np.diff(f, axis=1)).max(axis=1) / d
        e_t = 2 * e_area + d * d * slope / 8 + slack
        half = run[:, -1] / 2
        for key, level in (("bisector_lo", half - e_t), ("bisector_hi", half + e_t)):
            i = np.clip(np.argmax(run >= level[:, None], axis=1), 1, x.size - 1)
            i = np.where(run[rows, -1] >= level, i, x.size - 1)
            r0, r1 = run[rows, i - 1], run[rows, i]
            with np.errstate(divide="ignore", invalid="ignore"):
                w = np.where(r1 > r0, np.clip((level - r0) / (r1 - r0), 0, 1), 1.0)
            out[key] = x[i - 1] + d * w
        return out

    def _maxima(self, x, d, f, cut) -> dict:
        """mom, som, lom (see defuzz). Only the points near the top are looked at: they are
        gathered (row, column) first, everything after is on those."""
        n, p = f.shape
        slope = np.abs(np.diff(f, axis=1)).max(axis=1) / d
        fa = self.aggregate(cut, self.apex_m)
        top = np.maximum(f.max(axis=1), fa.max(axis=1, initial=-np.inf))
        rs, s_, e_ = _run_ends(x, f, top)
        # candidates for a peak: above the point before it, and not below the top by more
        # than the steepest cell (no farther from a maximal point)
        cand = f >= (top - 2 * slope * d)[:, None]
        cand[:, 1:] &= f[:, 1:] > f[:, :-1]
        rp, cp = np.nonzero(cand)

        def at(k):
            c = cp + k
            return np.where((c >= 0) & (c < p), f[rp, np.clip(c, 0, p - 1)], -np.inf)

        fc, left, left2, right, right2 = at(0), at(-1), at(-2), at(1), at(2)
        # local maxima, not the first point of a flat run (a plateau)
        peak = (fc > left) & (fc >= right) & ~((fc == right) & (right == right2))
        # a peak's height: where the edge up through the two points before it meets the edge
        # down through the two after (a sharp peak between grid points: exact; a smooth one:
        # over by its curvature d^2, negligible), kept within a grid step's slope of f
        a, b = left - left2, right - right2             # rise per cell into the peak, both sides
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.clip((right + 2 * b - left) / (a + b), 0.0, 2.0)     # cells past i-1
            h = np.where((a > 0) & (b > 0) & np.isfinite(a + b), left + a * t, fc)
        h = np.clip(np.nan_to_num(h, nan=0.0, posinf=0.0, neginf=0.0), fc, fc + slope[rp] * d)
        top_h = top.copy()
        np.maximum.at(top_h, rp[peak], h[peak])
        peak &= h >= top_h[rp] - self.peak_tie
        # (an apex is the aggregate itself, not an extrapolated height: the plain tie)
        ra, ia = np.nonzero(fa >= top_h[:, None] - TIE)
        return _max_set(n, d, rs, s_, e_, *_with_apex(rp[peak], x[cp[peak]], ra, self.apex[ia], d))


    def _maxima_probor(self, x, d, cut) -> dict:
        """mom, som, lom under probor (see defuzz)."""
        p, q = self.rest(cut, self.m)
        n = p.shape[0]
        low = p.min(axis=1)
        slope = np.abs(np.diff(p, axis=1)).max(axis=1) / d
        # local minima of P (the first of equal neighbours) near enough the least to be below it
        cand = p <= (low + 2 * slope * d)[:, None]
        cand[:, 1:] &= p[:, 1:] < p[:, :-1]
        cand[:, :-1] &= p[:, :-1] <= p[:, 1:]
        rp, cp = np.nonzero(cand)
        lo, hi = np.maximum(x[cp] - d, 0.0), np.minimum(x[cp] + d, 1.0)
        t = np.linspace(0.0, 1.0, ZOOM)
        for _ in range(ZOOM_ROUNDS):
            pts = lo[:, None] + (hi - lo)[:, None] * t
            pz, _ = self.rest(cut[rp], self.sets_at(pts))
            k = np.argmin(pz, axis=1)
            xz, hz = (a[np.arange(rp.size), k] for a in (pts, pz))
            w = (hi - lo) / (ZOOM - 1)
            lo, hi = np.maximum(xz - w, lo), np.minimum(xz + w, hi)
        hz = hz if rp.size else np.zeros(0)
        xz = xz if rp.size else np.zeros(0)
        pa, _ = self.rest(cut, self.apex_m)
        low = np.minimum(p.min(axis=1), pa.min(axis=1, initial=np.inf))
        np.minimum.at(low, rp, hz)
        tie = low * P_TIE
        rs, s_, e_ = _run_ends(x, -p, -low, tie)
        keep = hz <= low[rp] + tie[rp]
        ra, ia = np.nonzero(pa <= (low + tie)[:, None])
        return _max_set(n, d, rs, s_, e_, *_with_apex(rp[keep], xz[keep], ra, self.apex[ia], d))


def _with_apex(rp, xp, ra, xa, d):
    """The maximal peaks found on the grid (row rp at xp) and the maximal apexes (ra, xa):
    a grid peak within a cell of an apex is that apex."""
    near = ((rp[:, None] == ra[None, :]) & (np.abs(xp[:, None] - xa[None, :]) <= d)).any(axis=1)
    return np.concatenate([rp[~near], ra]), np.concatenate([xp[~near], xa])


def _max_set(n, d, rs, s_, e_, rp, xp) -> dict:
    """mom, som, lom of n rows from the runs (row rs, start s_, end e_) and the maximal
    peaks (row rp at xp): runs of two cells or less are left to the peaks, peaks within a
    cell of a longer run are that run's."""
    long = (e_ - s_) > 2 * d
    length = np.bincount(rs, (e_ - s_) * long, minlength=n)
    mid = np.bincount(rs, (e_ ** 2 - s_ ** 2) / 2 * long, minlength=n)
    s_first = np.full(n, np.inf)
    e_last = np.full(n, -np.inf)
    np.minimum.at(s_first, rs[long], s_[long])
    np.maximum.at(e_last, rs[long], e_[long])
    plateau = length > 0
    sl, el, rl = s_[long], e_[long], rs[long]
    covered = ((rp[:, None] == rl[None, :]) & (xp[:, None] >= sl[None, :] - d)
               & (xp[:, None] <= el[None, :] + d)).any(axis=1)
    rp, xp = rp[~covered], xp[~covered]
    cnt = np.bincount(rp, minlength=n)
    p_min = np.full(n, np.inf)
    p_max = np.full(n, -np.inf)
    np.minimum.at(p_min, rp, xp)
    np.maximum.at(p_max, rp, xp)
    with np.errstate(divide="ignore", invalid="ignore"):
        mom = np.where(plateau, mid / np.where(plateau, length, 1), np.bincount(rp, xp, minlength=n) / cnt)
    some = plateau | (cnt > 0)
    # each end within 2d moves the middle by length, sum(e^2 - s^2) / 2 / sum(e - s), by
    # |end - mom| / length times that: more than 2d where plateaus lie far apart
    lever = np.bincount(rl, np.abs(el - mom[rl]) + np.abs(sl - mom[rl]), minlength=n)
    with np.errstate(divide="ignore", invalid="ignore"):
        mom_bound = np.where(plateau, 2 * d * np.maximum(1.0, lever / np.where(plateau, length, 1)), 2 * d)
    return {"mom": mom, "som": np.where(some, np.minimum(s_first, p_min), np.nan),
            "lom": np.where(some, np.maximum(e_last, p_max), np.nan), "max_bound": np.full(n, 2 * d),
            "mom_bound": mom_bound}


def _run_ends(x, f, top, tie=TIE):
    """Where the runs of f >= top - TIE start and end: (row, start, end) per run. A run's
    true start is where the edge coming up through the two grid points before it reaches the
    top: extrapolated that far, however many cells of the run it crosses (an edge that
    nears its top slowly, such as a sampled gbellmf's, is within TIE of it for cells before
    it gets there), and kept between the last point below the run and the first after it;
    the end likewise, mirrored. A start past its end: the run is one point (short).
    x is (P,) or (B, P); runs come in row-major order."""
    x = np.broadcast_to(x, f.shape)
    n, p = f.shape
    eq = f >= (top - tie)[:, None]
    edge = np.diff(np.pad(eq.astype(np.int8), ((0, 0), (1, 1))), axis=1)
    rs, i0 = np.nonzero(edge == 1)          # first point of each run
    re_, i1 = np.nonzero(edge == -1)
    i1 = i1 - 1                             # last point of each run (row-major: pairs with i0)
    t = top[rs]

    def reach(i_out, i_far, i_stop):
        # from the point just outside the run, the x where the edge through it and the point
        # beyond reaches the top, kept within [x[i_out], x[i_stop]]; past the first cell only
        # where the run's first point, and its last one before that x, are on the edge (no
        # bend between: with one, the cell, as a bend of the edge bounds it to d)
        xo, fo, xf, ff = x[rs, i_out], f[rs, i_out], x[rs, i_far], f[rs, i_far]
        step = np.sign(i_out - i_far)
        with np.errstate(divide="ignore", invalid="ignore"):
            w = np.where(fo > ff, (t - fo) / (fo - ff), 0.5)
        w = np.clip(np.nan_to_num(w, nan=0.5, posinf=p), 0.0, p)
        on = np.ones(rs.size, bool)
        for k in (np.ones(rs.size, int), np.floor(w).astype(int)):
            kk = np.clip(i_out + step * np.maximum(k, 1), 0, p - 1)
            line = fo + (fo - ff) * np.abs(kk - i_out)
            on &= np.abs(f[rs, kk] - line) <= COLLINEAR
        w = np.where(on, w, np.minimum(w, 1.0))
        lo, hi = np.minimum(xo, x[rs, i_stop]), np.maximum(xo, x[rs, i_stop])
        return np.clip(xo + (xo - xf) * w, lo, hi)

    inner_s = i0 > 0
    a = np.maximum(i0 - 1, 0)
    s_ = np.where(inner_s, reach(a, np.maximum(a - 1, 0), np.minimum(i1 + 1, p - 1)), x[rs, i0])
    inner_e = i1 < p - 1
    b = np.minimum(i1 + 1, p - 1)
    e_ = np.where(inner_e, reach(b, np.minimum(b + 1, p - 1), np.maximum(i0 - 1, 0)), x[rs, i1])
    # an edge only one grid point long (the run starts at the second point) has no slope to
    # extrapolate: the cell's middle
    s_ = np.where(inner_s & (i0 == 1), (x[rs, 0] + x[rs, 1]) / 2, s_)
    e_ = np.where(inner_e & (i1 == p - 2), (x[rs, p - 2] + x[rs, p - 1]) / 2, e_)
    return rs, s_, np.maximum(e_, s_)


_COARSE: dict = {}


def _coarse_sets(spec, j: int) -> np.ndarray:
    """Output j's memberships on 4001 points, once per output object (the variants of one
    spec under other operators share it; the object is kept beside its entry)."""
    var = spec.outputs[j]
    key = (id(var), spec.output_samples)
    if key not in _COARSE:
        _COARSE[key] = (var, Dense(spec, j, [], "min", "max", 4001).m)
    return _COARSE[key][1]


def cut_vectors(spec, j: int, term_set, n_random: int, rng) -> np.ndarray:
    """(N, T) term levels for output j, none all zero: n_random uniform ones (a third more
    with some terms at 0), and the constructed coincidences: each term at 0 and at 1, all
    equal cuts, cuts equal to the level where two sets cross (both, and one with the
    other at 1), pairs of cuts that put two clipped sets' corners at one point (each set's
    level at one x where both are above 0: the seam the bisector missed), and a cut at each
    of a set's vertex levels (its peak among them)."""
    t_n = len(term_set)
    m = _coarse_sets(spec, j)

    def noise():
        return rng.uniform(0, 1, t_n) * (rng.uniform(0, 1, t_n) < 0.5)

    rows = [rng.uniform(0, 1, (n_random, t_n)),
            rng.uniform(0, 1, (n_random // 3, t_n)) * (rng.uniform(0, 1, (n_random // 3, t_n)) < 0.5)]
    special = [np.ones(t_n), np.full(t_n, 0.5), np.full(t_n, rng.uniform())]
    for t in range(t_n):
        for level in (0.0, 1.0):
            r = rng.uniform(0, 1, t_n)
            r[t] = level
            special.append(r)
    # pairs of terms on different sets (with a term per rule, one pair per pair of sets)
    pairs, seen = [], set()
    for a in range(t_n):
        for b in range(t_n):
            if term_set[a] != term_set[b] and (term_set[a], term_set[b]) not in seen:
                seen.add((term_set[a], term_set[b]))
                pairs.append((a, b))
    for a, b in pairs:
        sa, sb = term_set[a], term_set[b]
        both = np.flatnonzero((m[sa] > 0) & (m[sb] > 0))
        for k in (rng.choice(both, min(3, both.size), replace=False) if both.size else []):
            r = noise()
            r[a], r[b] = m[sa, k], m[sb, k]
            special.append(r.copy())
            r[a] = r[b] = min(m[sa, k], m[sb, k])
            special.append(r.copy())
        diff = m[sa] - m[sb]
        for i in np.flatnonzero((diff[:-1] * diff[1:] <= 0) & (m[sa, :-1] > 0))[:2]:
            r = noise()
            r[a] = r[b] = m[sa, i]
            special.append(r.copy())
            r[b] = 1.0
            special.append(r.copy())
    for a in sorted({term_set.index(s_) for s_ in set(term_set)}):
        sa = term_set[a]
        turns = np.flatnonzero(np.diff(np.sign(np.diff(m[sa])))) + 1
        for level in np.unique(m[sa][np.r_[0, turns, m.shape[1] - 1]]):
            r = noise()
            r[a] = level
            special.append(r)
    out = np.clip(np.concatenate(rows + [np.array(special)]), 0.0, 1.0)
    return out[out.max(axis=1) > 0]
