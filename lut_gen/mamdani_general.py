"""The aggregate of any implication and aggregation the evaluator accepts, defuzzified.

lut_gen.mamdani computes the min / prod implication under max, sum and probor aggregation
from each piece's own geometry (cut crossings, clipped corners). The other T-norms and
S-norms bend or jump where one of their comparisons flips: bounded_difference where
c + m = 1, nilpotent_minimum there and where m = c, drastic_product where m leaves 1; the
bounded sum where the running sum reaches 1, the nilpotent maximum where the running value
and the next set reach 1, the drastic sum where a second set starts, the maximum where the
sets cross. Einstein's and Hamacher's products and sums are smooth but curved.

So here the aggregate is taken between points where none of those comparisons flips: the
output universe with each sample interval split in SPLIT (the sets are linear between
the samples), and every point where a comparison flips, found by bisection of the
comparisons' values to adjacent floats. The two floats of a flip are both kept, so a jump
is a step of zero width and a kink a corner. Between two points the aggregate is smooth:
the centroid and bisector integrate it as straight lines through the points (trapezoid
error h^2 / 12 * integral |f''| with h the split step); the maximum is refined inside the
pieces around the top by a search by sections, since a curved piece (a Hamacher product,
a sum of concave edges) may peak between its ends.

Ties for mom / som / lom: probor, the Einstein and the Hamacher sum near 1 (many rules)
are compared on their distance from 1, R = 1 - aggregate, computed as a product of the
implied sets' own distances (full relative precision), within REST_TIE of its least
value, as probor's maximum in lut_gen.mamdani; every other aggregation within MAX_TIE of
its top (a bounded, drastic or nilpotent sum saturates at exactly 1).
"""
from __future__ import annotations

import numpy as np

SPLIT = 8               # sample intervals split in this many (curved pieces: trapezoid error / 64)
SECTIONS = 16           # a flip's interval cut in this many a pass ...
BISECT = 16             # ... for at most this many passes: down to adjacent floats
ROUNDS = 4              # flips found in one interval per pass; another pass for a second one
GOLDEN = 14             # passes of a peak's refinement, each 8x narrower (8^-14 ~ 2e-13 of 2h)
PEAKS = 8               # pieces refined per row, best first
ROWS = 128              # rows per pass (memory: rows x points x terms)
MAX_TIE = 1e-12
REST_TIE = 1e-9
RELATIVE = ("probor", "einstein_sum", "hamacher_sum")


def _t_flips(imp, c, m):
    """The comparisons inside the T-norm imp(c, m) (besides g > 0, always checked)."""
    if imp == "min":
        return (m >= c,)
    if imp == "bounded_difference":
        return (c + m > 1.0,)
    if imp == "drastic_product":
        return (m >= 1.0,)
    if imp == "nilpotent_minimum":
        return (c + m > 1.0, m >= c)
    return ()


_S_FLIPS = {"max": lambda f, g: (g > f,), "bounded_sum": lambda f, g: (f + g >= 1.0,),
            "nilpotent_maximum": lambda f, g: (f + g < 1.0, g > f)}


def _s_step(agg, norm, f, r, g, want_flips=True):
    """One step of the aggregation fold (norm: the evaluator's NORMS[agg]): (f, R = 1 - f
    with full relative precision where the aggregation is one of RELATIVE, its comparisons,
    () unless want_flips)."""
    q = 1.0 - g
    if agg == "probor":
        r = r * q
    elif agg == "einstein_sum":
        r = r * q / (1.0 + f * g)
    elif agg == "hamacher_sum":
        den = r + q - r * q
        with np.errstate(divide="ignore", invalid="ignore"):
            r = np.where(den > 0, r * q / np.where(den > 0, den, 1.0), 0.0)
    flips = _S_FLIPS[agg](f, g) if want_flips and agg in _S_FLIPS else ()
    return norm(f, g), r, flips


class _Aggregate:
    """Rows of term levels c (N, T) on output `out`: the aggregate anywhere."""

    def __init__(self, out, c, sets, imp, agg, norms):
        self.u, self.m, self.c, self.sets = out.u, out.m, c, sets
        self.imply, self.imp, self.agg, self.norm = norms[imp], imp, agg, norms[agg]

    def at(self, x, rows=None):
        """(f, R) at points x (n, P) of rows `rows` (default: every row)."""
        return self._fold(x, rows, want_flips=False)[:2]

    def term_brackets(self, x):
        """Every flip of a term's comparisons (its T-norm's and g > 0) between two points of
        x (n, P), bracketed by adjacent floats: (rows, (k, 2) points). Terms on one set
        share its memberships (one interpolation per set)."""
        found = []
        for s in sorted(set(self.sets)):
            m = np.interp(x, self.u, self.m[s])
            rows, k, c, h0 = [], [], [], []
            for t in (t for t, s_ in enumerate(self.sets) if s_ == s):
                ct = self.c[:, t:t + 1]
                h = self._term_hash(ct, m)
                r_, k_ = _changes(x, h)
                rows.append(r_), k.append(k_), c.append(ct[r_, 0]), h0.append(h[r_, k_])
            rows, k, c, h0 = (np.concatenate(v) for v in (rows, k, c, h0))
            found.append((rows, _bisect(x[rows, k], x[rows, k + 1], h0, lambda z: self._term_hash(
                c[:, None], np.interp(z, self.u, self.m[s])))))
        return found

    def _term_hash(self, c, m):
        return _hash(_t_flips(self.imp, c, m) + (self.imply(c, m) > 0.0,), np.shape(m))

    def agg_flips(self, x, rows=None):
        """A hash of the aggregation's comparisons at points x."""
        return self._fold(x, rows)[2]

    def _fold(self, x, rows, want_flips=True):
        c = self.c if rows is None else self.c[rows]
        f = np.zeros(x.shape)
        r = np.ones(x.shape)
        flips = []
        m = {s: np.interp(x, self.u, self.m[s]) for s in set(self.sets)}   # (terms share sets)
        for t, s in enumerate(self.sets):
            g = self.imply(c[:, t:t + 1], m[s])
            f, r, more = _s_step(self.agg, self.norm, f, r, g, want_flips)
            flips += more
        if self.agg not in RELATIVE:
            r = 1.0 - f
        return f, r, (_hash(flips, x.shape) if want_flips else None)


def _hash(bits, shape):
    h = np.zeros(shape, dtype=np.int64)
    for b in bits:
        h = h * np.int64(1000003) + b
    return h


def _changes(x, h):
    """(rows, k): the intervals of x (n, P) whose ends' hashes h differ (a flip already
    bracketed by adjacent floats is done)."""
    return np.nonzero((h[:, 1:] != h[:, :-1]) & (x[:, 1:] > np.nextafter(x[:, :-1], np.inf)))


def _bisect(lo, hi, h0, flips):
    """Intervals [lo, hi] with hash h0 at lo and another at hi, shrunk to adjacent floats:
    (k, 2). Each pass looks at SECTIONS - 1 points inside (flips of points (k, S - 1))
    and keeps the interval where the hash first changes."""
    frac = np.arange(1, SECTIONS) / SECTIONS
    for _ in range(BISECT):
        pts = lo[:, None] + (hi - lo)[:, None] * frac
        inner = (pts > lo[:, None]) & (pts < hi[:, None])
        if not inner.any():
            break
        pts = np.where(inner, pts, lo[:, None])
        moved = flips(pts) != h0[:, None]
        first = np.argmax(moved, axis=1)
        any_ = moved.any(axis=1)
        k = np.arange(lo.size)
        new_hi = np.where(any_, pts[k, first], hi)
        # (the last point inside, where none flips: the sections' far end may round to hi)
        new_lo = np.where(any_, np.where(first > 0, pts[k, np.maximum(first - 1, 0)], lo), pts.max(axis=1))
        lo, hi = np.maximum(new_lo, lo), new_hi
    return np.stack([lo, hi], axis=1)


def defuzz_general(out, cut, method, ts, active, imp, agg, eps, kit):
    """kit: lut_gen.mamdani's (NORMS, _bisector, _maximum), passed in rather than imported
    so that the evaluator and this module do not import each other."""
    res = np.empty(cut.shape[0])
    for s in range(0, cut.shape[0], ROWS):
        res[s:s + ROWS] = _defuzz_rows(out, cut[s:s + ROWS][:, active], [ts[t] for t in active],
                                       method, imp, agg, eps, kit)
    return res


def _defuzz_rows(out, c, sets, method, imp, agg, eps, kit):
    norms, _bisector, _maximum = kit
    fine = out.refined(SPLIT)
    ag = _Aggregate(fine, c, sets, imp, agg, norms)
    # the points of the last rows asked, kept for the next defuzzifier of the same rows
    key = (imp, agg, tuple(sets), c.tobytes())
    memo = getattr(fine, "_memo", None)
    if memo is None or memo[0] != key:
        memo = fine._memo = (key, {"points": _points(ag, fine.u, c.shape[0])})
    got = memo[1]
    with np.errstate(divide="ignore", invalid="ignore"):
        if method in ("mom", "som", "lom"):
            if "max" not in got:
                got["max"] = _max_set(ag, got["points"])
            xm, fm, at, seg = got["max"]
            return _maximum(xm, fm, method, eps, at=at, seg=seg)
        x = got["points"]
        f, _ = ag.at(x)
        x = _collapsed(x)
        if method == "centroid":
            w = np.diff(x, axis=1)
            area = (w * (f[:, 1:] + f[:, :-1])).sum(axis=1) / 2
            mom = (w * (f[:, :-1] * (2 * x[:, :-1] + x[:, 1:]) + f[:, 1:] * (x[:, :-1] + 2 * x[:, 1:]))).sum(axis=1) / 6
            return np.where(area > 0, mom / area, np.nan)
        if method == "bisector":
            return _bisector(x, f)
    raise ValueError(f"unknown defuzzifier {method!r}")


def _collapsed(x):
    """x with each run of adjacent floats (a flip's bracket) at its first point: a jump
    is a step of zero width, a spike (a drastic product's lone point) has no area."""
    start = np.ones(x.shape, bool)
    start[:, 1:] = x[:, 1:] > np.nextafter(x[:, :-1], np.inf)
    idx = np.maximum.accumulate(np.where(start, np.arange(x.shape[1]), 0), axis=1)
    return np.take_along_axis(x, idx, axis=1)


def _points(ag, u, n):
    """(n, P) points per row: u, and both floats of every flip between its points."""
    x = np.broadcast_to(u, (n, u.size)).copy()
    for _ in range(ROUNDS):
        found = ag.term_brackets(x)
        h = ag.agg_flips(x)
        rows, k = _changes(x, h)
        found.append((rows, _bisect(x[rows, k], x[rows, k + 1], h[rows, k],
                                    lambda z: ag.agg_flips(z, rows))))
        rows = np.concatenate([r_ for r_, _ in found])
        if not rows.size:
            break
        x = _add(x, rows, np.concatenate([p_ for _, p_ in found]))
    return x


def _max_set(ag, x):
    """(points, aggregate, maximal points, maximal pieces) for lut_gen.mamdani._maximum:
    the points with the peaks refined and where the aggregate crosses its tie level."""
    f, r = ag.at(x)
    x, f, r = _peaks(ag, x, f, r)
    rel = ag.agg in RELATIVE

    def score(f_, r_):
        return -r_ if rel else f_

    s = score(f, r)
    top = s.max(axis=1)
    level = (top - np.abs(top) * REST_TIE if rel else top - MAX_TIE)[:, None]
    # where the aggregate crosses the tie level inside a piece (a curved side near the top:
    # a Hamacher product of a small cut is within 1e-9 of its cut over stretches), that
    # crossing too: the maximum set's ends are there
    at = s >= level
    rows, k = _changes(x, at.astype(np.int64))
    lv = level[rows, 0]
    brk = _bisect(x[rows, k], x[rows, k + 1], at[rows, k].astype(np.int64),
                  lambda z: (score(*ag.at(z, rows)) >= lv[:, None]).astype(np.int64))
    x = _add(x, rows, brk)
    f, r = ag.at(x)
    at = score(f, r) >= level
    mid = score(*ag.at((x[:, 1:] + x[:, :-1]) / 2)) >= level
    return _collapsed(x), f, at, at[:, 1:] & at[:, :-1] & mid


def _add(x, rows, new):
    """x (n, P) with the points new (k, w) of rows `rows` added, sorted (rows with fewer
    new points padded by their first point, which is already there)."""
    n, w = x.shape[0], new.shape[1]
    if not rows.size:
        return x
    cnt = np.bincount(rows, minlength=n) * w
    pad = np.repeat(x[:, :1], max(int(cnt.max()), 1), axis=1)
    order = np.argsort(rows, kind="stable")
    rows, new = rows[order], new[order].ravel()
    rr = np.repeat(rows, w)
    start = np.concatenate([[0], np.cumsum(cnt)[:-1]])
    col = np.arange(new.size) - start[rr]
    pad[rr, col] = new
    return np.sort(np.concatenate([x, pad], axis=1), axis=1)


def _peaks(ag, x, f, r):
    """The points with, per row, the best value inside the two pieces around each of its
    PEAKS best local maxima (a search by sections), where that is above the maximum's own."""
    score = -r if ag.agg in RELATIVE else f
    n, p = score.shape
    left = np.concatenate([np.full((n, 1), -np.inf), score[:, :-1]], axis=1)
    right = np.concatenate([score[:, 1:], np.full((n, 1), -np.inf)], axis=1)
    peak = (score >= left) & (score >= right) & ((score > left) | (score > right))
    cand = np.where(peak, score, -np.inf)
    k = np.argsort(-cand, axis=1)[:, :PEAKS]
    ok = np.take_along_axis(cand, k, axis=1) > -np.inf
    rows = np.repeat(np.arange(n), k.shape[1])[ok.ravel()]
    k = k.ravel()[ok.ravel()]
    a, b = x[rows, np.maximum(k - 1, 0)], x[rows, np.minimum(k + 1, p - 1)]
    frac = np.arange(SECTIONS + 1) / SECTIONS

    def val(z):
        f_, r_ = ag.at(z, rows)
        return -r_ if ag.agg in RELATIVE else f_

    # the best of SECTIONS + 1 points, then the two sections beside it, GOLDEN passes
    for _ in range(GOLDEN):
        pts = a[:, None] + (b - a)[:, None] * frac
        i = np.argmax(val(pts), axis=1)
        kk = np.arange(a.size)
        a, b = pts[kk, np.maximum(i - 1, 0)], pts[kk, np.minimum(i + 1, SECTIONS)]
    pts = a[:, None] + (b - a)[:, None] * frac
    vals = val(pts)
    i = np.argmax(vals, axis=1)
    kk = np.arange(a.size)
    best, v = pts[kk, i], vals[kk, i]
    # kept only where the piece rises above its point by more than a tie: an apex flat to
    # rounding (a sampled gbellmf is 1e-10 below 1 beside it) stays one point, as it is
    # at the points alone
    s0 = score[rows, k]
    keep = v > (s0 * (1.0 - REST_TIE) if ag.agg in RELATIVE else s0 + MAX_TIE)
    x = _add(x, rows[keep], best[keep][:, None])
    f, r = ag.at(x)
    return x, f, r
