"""Vectorized Mamdani evaluator: the float reference ("oracle") for the tables.

    fis = FIS.from_spec(load_spec("specs/paper_fis.toml"))
    k = fis.evaluate(ex, ey, eth)        # ndarray (N, 4): kx, ky, kth, kd

It computes what skfuzzy.control (and MATLAB) compute, on the same sampled universes but
without their discretisation of the aggregate, for many points per call:
  1. memberships by linear interpolation of each set sampled on its input universe
     (the samples include every vertex, so for trimf/trapmf this is exact);
  2. rule firing = min of the antecedent memberships; each output set's cut = max of the
     firings of the rules that conclude it (min implication, max aggregation);
  3. the aggregated output set = max over sets of min(cut, set), evaluated on the output
     universe plus, per set, the points where the set crosses its cut level (as skfuzzy's
     find_memberships does) and where two clipped sets cross (skfuzzy cuts those corners),
     so that it is exactly piecewise linear between those points;
  4. defuzzification of that piecewise-linear function, exactly: centroid and bisector by
     its trapezoids (the bisector's running area carried over gaps, each segment solved in
     a form that does not cancel), mom/som/lom over the set where it is maximal (mom its
     middle by length). tests/test_lut_defuzz_dense.py holds every defuzzifier to dense
     numeric integration.
Signed e_x / e_y are accepted (magnitude inputs take |x|); inputs are clipped to their
ranges; a wrapped input is folded into its range first. A point where no rule fires gives
NaN (skfuzzy raises there).

The general Mamdani system (any spec that is not `plain`: OR rules, NOT, don't-care,
weights, prod and-method or implication, sum / probor aggregation) takes the same steps
with MATLAB's definitions: a rule's firing is the and-method (or-method) over its named
inputs' memberships (1 - mu for NOT), times its weight; each rule implies its output set
(min: clipped, prod: scaled), and the implied sets are aggregated over the rules (max,
sum, probor). With max aggregation that is the per-set cut of step 2 again. Any other
implication or aggregation (the Einstein, Hamacher, bounded, drastic and nilpotent norms) is
defuzzified by lut_gen.mamdani_general, between the points where its comparisons flip. Input sets
that are not piecewise linear (or are degenerate, e.g. trimf [0 0 0]) are evaluated by
their formula at the point, as MATLAB does; the output universe is sampled as above.
"""
from __future__ import annotations

from bisect import bisect_left, bisect_right

import numpy as np

from specfmt.fis_spec import PIECEWISE_LINEAR, Spec, membership, universe

CHUNK = 4096
# probor is not piecewise linear between the bends (a product of the implied sets' edges):
# its sample intervals are split in this many (trapezoid error / 64)
PROBOR_SPLIT = 8
# mom / som / lom: how far below its top the aggregate still counts as maximal (rounding of
# a sum of sets), and how close (fraction of the range) two maximal points count as one
MAX_TIE = 1e-12
MAX_SET_EPS = 1e-9
# probor's top, 1 - prod(1 - g) over the implied sets g, nears 1 as rules pile up (1 - 1e-10
# is common): there the maximum is taken on that product P, ties relative to its least value
# (a rounding of 45 factors is ~1e-14 of P), so that a tie does not grow with the rule count
PROBOR_TIE = 1e-9


def _runs(m: np.ndarray) -> list:
    """(start, end, rising) of the maximal monotone runs of the samples m (adjacent runs
    share their end point)."""
    d = np.sign(np.diff(m))
    runs, s, sign = [], 0, 0
    for i, x in enumerate(d):
        if x == 0 or sign == 0 or x == sign:
            sign = sign or x
            continue
        runs.append((s, i, sign > 0))
        s, sign = i, x
    runs.append((s, len(m) - 1, sign >= 0))
    return runs


class _Output:
    """One output's sampled universe, its sets, and skfuzzy's cut-crossing bookkeeping."""

    def __init__(self, var, samples: int, sampling: str = "exact"):
        self.var = var
        self.u = universe(var, samples)
        self.m = np.array([membership(var, s, self.u) for s in var.sets])   # (T, U)
        self.peak = [int(np.argmax(mt)) for mt in self.m]
        # a set that is not unimodal (fuzzylite's Discrete, a Cosine pair, ...) meets a
        # level once per monotone run: its crossings are found run by run
        self.runs = {}
        for t, mt in enumerate(self.m):
            p = self.peak[t]
            if np.any(np.diff(mt[:p + 1]) < 0) or np.any(np.diff(mt[p:]) > 0):
                self.runs[t] = _runs(mt)
        # the sample points of MATLAB's evalfis (NumSamplePoints even points) or of
        # fuzzylite's defuzzifiers (the midpoints of `resolution` equal intervals)
        if sampling == "matlab":
            self.xs = np.linspace(var.lo, var.hi, samples)
        elif sampling == "fuzzylite":
            self.xs = var.lo + (np.arange(samples) + 0.5) * (var.span / samples)
        else:
            self.xs = None
        if self.xs is not None:
            self.ms = np.array([membership(var, s, self.xs) for s in var.sets])
        # where two sets' edges cross between samples (a kink of their max, whatever the
        # cuts): per pair of sets, the crossing points
        self.meets = {}
        for a in range(len(self.m)):
            for b in range(a + 1, len(self.m)):
                self.meets[a, b] = _sign_changes(self.u, self.m[a] - self.m[b])

    def refined(self, k: int) -> "_Output":
        """This output with each sample interval split in k: the same piecewise-linear sets
        on a universe k times as fine."""
        fine = getattr(self, "_fine", {})
        self._fine = fine
        if k not in fine:
            f = object.__new__(_Output)
            f.var, f.xs, f.meets = self.var, self.xs, self.meets
            t = np.arange(k) / k
            f.u = np.append((self.u[:-1, None] + np.diff(self.u)[:, None] * t).ravel(), self.u[-1])
            f.m = np.array([np.interp(f.u, self.u, mt) for mt in self.m])
            f.peak = [p * k for p in self.peak]
            f.runs = {t: _runs(f.m[t]) for t in self.runs}
            fine[k] = f
        return fine[k]

    def crossings(self, t: int, y: np.ndarray) -> np.ndarray:
        """skfuzzy _interp_universe_fast(u, m[t], y) for many levels y: (N, 2), NaN if absent;
        (N, one per monotone run) for a set that is not unimodal."""
        if t in self.runs:
            return self._run_crossings(t, y)
        u, mt, p = self.u, self.m[t], self.peak[t]
        rise, fall = mt[:p + 1], -mt[p:]
        zero = y == 0.0
        # first index with m >= y (m > 0 when y == 0), on the rising side
        k_lo = np.where(zero, np.searchsorted(rise, 0.0, "right"), np.searchsorted(rise, y, "left"))
        # last index with m >= y (m > 0 when y == 0), on the falling side
        cnt = np.where(zero, np.searchsorted(fall, 0.0, "left"), np.searchsorted(fall, -y, "right"))
        k_hi = p + cnt - 1
        out = np.full((y.shape[0], 2), np.nan)
        # a level above the set's peak (a set that never reaches 1: sigmf, constant, ...)
        # meets it nowhere
        under = y <= mt[p]
        for col, idx, ok in ((0, k_lo - 1, (k_lo > 0) & under), (1, k_hi, (k_hi < len(u) - 1) & under)):
            i = np.clip(idx, 0, len(u) - 2)
            with np.errstate(divide="ignore", invalid="ignore"):
                xc = u[i] + (y - mt[i]) * (u[i + 1] - u[i]) / (mt[i + 1] - mt[i])
            out[:, col] = np.where(ok, xc, np.nan)
        return out

    def _run_crossings(self, t: int, y: np.ndarray) -> np.ndarray:
        u, mt = self.u, self.m[t]
        runs = self.runs[t]
        out = np.full((y.shape[0], len(runs)), np.nan)
        zero = y == 0.0
        for col, (s, e, rising) in enumerate(runs):
            seg = mt[s:e + 1]
            if rising:      # the first sample at or above the level: the crossing is before it
                k = s + np.where(zero, np.searchsorted(seg, 0.0, "right"), np.searchsorted(seg, y, "left"))
                ok = (seg[0] < y) & (y <= seg[-1]) | zero & (seg[0] <= 0) & (seg[-1] > 0)
                i = np.clip(k - 1, 0, len(u) - 2)
            else:           # the last sample at or above the level: the crossing is after it
                cnt = np.where(zero, np.searchsorted(-seg, 0.0, "left"), np.searchsorted(-seg, -y, "right"))
                k = s + cnt - 1
                ok = (seg[-1] < y) & (y <= seg[0]) | zero & (seg[-1] <= 0) & (seg[0] > 0)
                i = np.clip(k, 0, len(u) - 2)
            with np.errstate(divide="ignore", invalid="ignore"):
                xc = u[i] + (y - mt[i]) * (u[i + 1] - u[i]) / (mt[i + 1] - mt[i])
            out[:, col] = np.where(ok, xc, np.nan)
        return out


class FIS:
    """A compiled spec, ready to evaluate. Build with FIS.from_spec(spec)."""

    def __init__(self, spec: Spec):
        self.spec = spec
        self.inputs = spec.inputs
        self.outputs = spec.outputs
        self.names = tuple(o.name for o in spec.outputs)
        self.in_u = [universe(v, spec.input_samples) for v in spec.inputs]
        self.in_m = [[membership(v, s, uu) for s in v.sets] for v, uu in zip(spec.inputs, self.in_u)]
        self._out = [] if spec.sugeno else [_Output(o, spec.output_samples, spec.defuzz_sampling)
                                            for o in spec.outputs]
        self.default = np.array([spec.no_rule_value(j) for j in range(len(spec.outputs))])
        n = len(spec.inputs)
        # sets evaluated by formula at the point (interpolation on the samples is exact only
        # for a piecewise-linear set without a zero-width ramp)
        self._direct = [[s.kind not in PIECEWISE_LINEAR or s.degenerate for s in v.sets] for v in spec.inputs]
        # the paper's kind of system: the fast paths below (and the rules / exact kinds)
        self.fast = spec.plain and not any(any(d) for d in self._direct)
        self._imp, self._agg = spec.implication, spec.aggregation
        if spec.aggregation == "max":
            # one term per output set: its cut is the max over the rules concluding it
            self._terms = [[(t, [r for r, ru in enumerate(spec.rules) if ru[n + j] == t])
                            for t in range(len(o.sets))] for j, o in enumerate(spec.outputs)]
        else:
            # sum / probor add up each rule's implied set: one term per rule
            self._terms = [[(ru[n + j], [r]) for r, ru in enumerate(spec.rules) if ru[n + j] is not None]
                           for j in range(len(spec.outputs))]
        self._term_set = [[t for t, _ in terms] for terms in self._terms]
        if self.fast:
            rules = np.array(spec.rules, dtype=int)
            self._ante = rules[:, :n]
            # per output, per set: which rules conclude it
            self._concl = [[np.flatnonzero(rules[:, n + j] == t) for t in range(len(o.sets))]
                           for j, o in enumerate(spec.outputs)]
            self._ante_list = [tuple(int(v) for v in r) for r in self._ante]
            self._concl_lists = [[rs.tolist() for rs in c] for c in self._concl]
        self._in_lists = [(uu.tolist(), [m.tolist() for m in ms]) for uu, ms in zip(self.in_u, self.in_m)]
        for o in self._out:
            _weights(o)
        if spec.sugeno:
            self.fast = False

    @classmethod
    def from_spec(cls, spec: Spec) -> "FIS":
        return cls(spec)

    @property
    def ranges(self) -> np.ndarray:
        """(n_outputs, 2) lo, hi of each output's universe."""
        return np.array([[o.lo, o.hi] for o in self.outputs])

    def fold(self, i: int, x) -> np.ndarray:
        """Input i as the evaluator sees it: |x| for magnitudes, wrapped, clipped to range."""
        v = self.inputs[i]
        x = np.asarray(x, dtype=float)
        if v.magnitude:
            x = np.abs(x)
        if v.wrap:
            x = np.where((x >= v.lo) & (x <= v.hi), x, (x - v.lo) % v.span + v.lo)
        return np.clip(x, v.lo, v.hi)

    def evaluate_one(self, ex: float, ey: float, eth: float) -> tuple:
        """(kx, ky, kth, kd) at one point, the same values as evaluate() (to rounding) at a
        fraction of its per-call cost: for a closed-loop oracle that asks once per tick.
        Centroid only; other defuzzifiers and the general system take the vectorized path."""
        if self.spec.defuzzifier != "centroid" or not self.fast or len(self.inputs) != 3 \
                or self.spec.defuzz_sampling != "exact":
            return tuple(float(v) for v in self.evaluate(ex, ey, eth)[0])
        mu = []
        for i, x in enumerate((ex, ey, eth)):
            v = self.inputs[i]
            x = float(x)
            if v.magnitude:
                x = abs(x)
            if v.wrap and not (v.lo <= x <= v.hi):
                x = (x - v.lo) % v.span + v.lo
            x = min(max(x, v.lo), v.hi)
            mu.append([_interp1(x, self._in_lists[i][0], mm) for mm in self._in_lists[i][1]])
        a = self._ante_list
        fire = [min(mu[0][r[0]], mu[1][r[1]], mu[2][r[2]]) for r in a]
        out = []
        for j, o in enumerate(self._out):
            cuts = [max(fire[r] for r in rs) if rs else None for rs in self._concl_lists[j]]
            out.append(_centroid_one(o, cuts))
        return tuple(float(d) if v != v else v for v, d in zip(out, self.default))

    def memberships(self, i: int, x) -> np.ndarray:
        """(N, n_sets) memberships of input i at the (folded) points x."""
        v = self.inputs[i]
        return np.stack([membership(v, s, x) if d else np.interp(x, self.in_u[i], mm)
                         for s, d, mm in zip(v.sets, self._direct[i], self.in_m[i])], axis=1)

    def firing(self, mu: list) -> np.ndarray:
        """(N, R) firing strength of every rule, weight included (the general definition)."""
        spec = self.spec
        n = len(self.inputs)
        conj, disj = NORMS[spec.and_method], NORMS[spec.or_method]
        fire = np.empty((mu[0].shape[0], len(spec.rules)))
        for r, rule in enumerate(spec.rules):
            op = conj if spec.connection(r) == "and" else disj
            acc = None
            for i, k in enumerate(rule[:n]):
                if k is None:
                    continue
                m = mu[i][:, k if k >= 0 else ~k]
                for h in reversed(spec.hedge(r, i)):
                    m = hedge(h, m, spec.hedge_style)
                if k < 0:
                    m = 1.0 - m
                acc = m if acc is None else op(acc, m)
            fire[:, r] = acc * spec.weight(r)
        return fire

    def cuts(self, *xs) -> list[np.ndarray]:
        """Per output, the (N, K) level of each of its terms: with max aggregation a term is
        an output set and its level the set's cut (sets no rule names give NaN); with sum /
        probor aggregation a term is one rule's implied set."""
        xs = [self.fold(i, x) for i, x in enumerate(xs)]
        if not self.fast:
            fire = self.firing([self.memberships(i, x) for i, x in enumerate(xs)])
            out = []
            for terms in self._terms:
                c = np.full((fire.shape[0], len(terms)), np.nan)
                for k, (_, rs) in enumerate(terms):
                    if rs:
                        c[:, k] = fire[:, rs].max(axis=1)
                out.append(c)
            return out
        mu = [np.stack([np.interp(x, uu, mm) for mm in ms], axis=1)
              for x, uu, ms in zip(xs, self.in_u, self.in_m)]                  # (N, n_sets)
        fire = mu[0][:, self._ante[:, 0]]
        for i in range(1, len(mu)):
            fire = np.minimum(fire, mu[i][:, self._ante[:, i]])               # (N, R)
        out = []
        for concl in self._concl:
            c = np.full((fire.shape[0], len(concl)), np.nan)
            for t, rs in enumerate(concl):
                if len(rs):
                    c[:, t] = fire[:, rs].max(axis=1)
            out.append(c)
        return out

    def evaluate(self, *xs, method: str | None = None, outputs=None, fill: bool = True) -> np.ndarray:
        """Crisp outputs at the points (ex, ey, eth): ndarray (N, n_outputs), or the columns
        named in `outputs`. Arrays of any equal shape are flattened. Where no rule fires an
        output is the spec's no-rule value (fill=False: NaN)."""
        method = method or self.spec.defuzzifier
        arrs = [np.atleast_1d(np.asarray(x, dtype=float)).ravel() for x in xs]
        if len(arrs) != len(self.inputs):
            raise ValueError(f"need {len(self.inputs)} inputs, got {len(arrs)}")
        n = max(a.size for a in arrs)
        arrs = [np.broadcast_to(a, (n,)) for a in arrs]
        sel = range(len(self.outputs)) if outputs is None else [self.names.index(o) for o in outputs]
        res = np.empty((n, len(sel)))
        for s in range(0, n, CHUNK):
            if self.spec.sugeno:
                res[s:s + CHUNK] = self._sugeno([a[s:s + CHUNK] for a in arrs], sel)
                continue
            cuts = self.cuts(*[a[s:s + CHUNK] for a in arrs])
            for col, j in enumerate(sel):
                res[s:s + CHUNK, col] = self.defuzz(j, cuts[j], method)
        return self.fill(res, sel) if fill else res

    def _sugeno(self, xs, sel) -> np.ndarray:
        """Takagi-Sugeno: each rule's output (a constant, or linear in the inputs) weighted by
        its firing; weighted average or sum. With sum aggregation (MATLAB's, fuzzylite's
        none) every rule is a term; with another S-norm (fuzzylite's grouping) a term is an
        output set, its weight the S-norm of the firings of the rules concluding it."""
        spec = self.spec
        xs = [self.fold(i, x) for i, x in enumerate(xs)]
        fire = self.firing([self.memberships(i, x) for i, x in enumerate(xs)])
        n = len(self.inputs)
        out = np.empty((fire.shape[0], len(sel)))
        for col, j in enumerate(sel):
            rows = [(ru[n + j], r) for r, ru in enumerate(spec.rules) if ru[n + j] is not None]
            if spec.aggregation == "sum":
                terms = [(t, [r]) for t, r in rows]
            else:
                terms = [(t, [r for tt, r in rows if tt == t]) for t in sorted({t for t, _ in rows})]
            num = np.zeros(fire.shape[0])
            den = np.zeros(fire.shape[0])
            for t, rs in terms:
                if spec.aggregation in ("max", "sum"):
                    w = fire[:, rs].max(axis=1)         # (one rule per term under sum)
                else:
                    w = fire[:, rs[0]]
                    for r in rs[1:]:
                        w = NORMS[spec.aggregation](w, fire[:, r])
                mf = self.outputs[j].sets[t]
                z = mf.params[0] if mf.kind == "constant" else \
                    sum(c * x for c, x in zip(mf.params[:n], xs)) + mf.params[n]
                num += w * z
                den += w
            with np.errstate(divide="ignore", invalid="ignore"):
                out[:, col] = np.where(den > 0, num / den if spec.defuzzifier == "wtaver" else num, np.nan)
        return out

    def fill(self, res: np.ndarray, sel=None) -> np.ndarray:
        """res (..., len(sel)) with the no-rule value where no rule fired (NaN)."""
        d = self.default if sel is None else self.default[list(sel)]
        return np.where(np.isnan(res), d, res)

    def defuzz(self, j: int, cut: np.ndarray, method: str | None = None, levels=None) -> np.ndarray:
        """Crisp value of output j for each row of set cut levels (N, T). The defuzzifier
        runs once per distinct row: inside a region where the same sets fire at the same
        levels (plateaus, clamped ends) many points share one."""
        method = method or self.spec.defuzzifier
        key = np.nan_to_num(cut, nan=-1.0)
        # rows -> one integer each (the levels are few distinct floats), then unique ints;
        # `levels`, when the caller knows every value a cut can take, saves a big sort
        if levels is None:
            vals, codes = np.unique(key, return_inverse=True)
        else:
            vals = np.unique(np.concatenate([[-1.0], levels]))
            codes = np.searchsorted(vals, key)
        if key.shape[1] * np.log2(len(vals) + 1) < 62:
            codes = codes.reshape(key.shape).astype(np.int64)
            row = np.zeros(key.shape[0], dtype=np.int64)
            for t in range(key.shape[1]):
                row = row * len(vals) + codes[:, t]
            _, first, inv = np.unique(row, return_index=True, return_inverse=True)
        else:       # many terms (a rule each, sum / probor aggregation): rows as they are
            _, first, inv = np.unique(key, axis=0, return_index=True, return_inverse=True)
        uniq = cut[first]
        out = np.empty(uniq.shape[0])
        for s in range(0, uniq.shape[0], CHUNK):
            if self._out[j].xs is not None:
                out[s:s + CHUNK] = _defuzz_sampled(self._out[j], uniq[s:s + CHUNK], method,
                                                   self._term_set[j], self._imp, self._agg)
                continue
            out[s:s + CHUNK] = _defuzz(self._out[j], uniq[s:s + CHUNK], method,
                                       self._term_set[j], self._imp, self._agg)
        return out[inv.ravel()]

    def evaluate_grid(self, *axes, outputs=None, method: str | None = None, fill: bool = True) -> np.ndarray:
        sel = range(len(self.outputs)) if outputs is None else [self.names.index(o) for o in outputs]
        res = self._evaluate_grid(*axes, outputs=outputs, method=method)
        return self.fill(res, sel) if fill else res

    def _evaluate_grid(self, *axes, outputs=None, method: str | None = None) -> np.ndarray:
        """Outputs on the product grid of the 1-D coordinate arrays `axes` (one per input):
        ndarray (n0, n1, n2, n_outputs). Memberships are taken per axis and the rule
        firings formed by broadcasting, so large grids are cheap."""
        axes = [np.atleast_1d(np.asarray(a, dtype=float)) for a in axes]
        shape = tuple(a.size for a in axes)
        k = len(axes)
        if not self.fast or k < 2:
            return self._evaluate_grid_points(axes, outputs, method)
        mu = []
        for i, a in enumerate(axes):
            x = self.fold(i, a)
            m = np.stack([np.interp(x, self.in_u[i], mm) for mm in self.in_m[i]], axis=1)
            mu.append(m.reshape((1,) * i + (a.size,) + (1,) * (k - 1 - i) + (m.shape[1],)))
        sel = range(len(self.outputs)) if outputs is None else [self.names.index(o) for o in outputs]
        # rule firing over the grid: min over the inputs, the first k-1 combined once per
        # distinct antecedent prefix; every cut is one of the membership values on the axes
        levels = np.unique(np.concatenate([m.ravel() for m in mu]))
        pre = {}
        for r in range(self._ante.shape[0]):
            key = tuple(self._ante[r, :-1])
            if key not in pre:
                f = mu[0][..., key[0]]
                for i in range(1, k - 1):
                    f = np.minimum(f, mu[i][..., key[i]])
                pre[key] = f
        res = np.empty(shape + (len(sel),))
        for col, j in enumerate(sel):
            concl = self._concl[j]
            cut = np.full((int(np.prod(shape)), len(concl)), np.nan)
            for t, rs in enumerate(concl):
                acc = None
                for r in rs:
                    f = pre[tuple(self._ante[r, :-1])]
                    if k > 1:
                        f = np.minimum(f, mu[k - 1][..., self._ante[r, -1]])
                    acc = f if acc is None else np.maximum(acc, f)
                if acc is not None:
                    cut[:, t] = np.broadcast_to(acc, shape).ravel()
            res[..., col] = self.defuzz(j, cut, method, levels=levels).reshape(shape)
        return res

    def _evaluate_grid_points(self, axes, outputs, method):
        """evaluate_grid for the general system: the grid's points in slabs of the first axis."""
        shape = tuple(a.size for a in axes)
        n_sel = len(self.outputs) if outputs is None else len(outputs)
        res = np.empty(shape + (n_sel,))
        rest = int(np.prod(shape[1:])) if len(shape) > 1 else 1
        per = max(1, 200000 // rest)
        for s in range(0, shape[0], per):
            sub = [axes[0][s:s + per]] + list(axes[1:])
            mesh = np.meshgrid(*sub, indexing="ij")
            got = self.evaluate(*[m.ravel() for m in mesh], method=method, outputs=outputs, fill=False)
            res[s:s + per] = got.reshape(tuple(a.size for a in sub) + (n_sel,))
        return res


def _probor(a, b):
    return a + b - a * b


def _safe_div(num, den, where_zero):
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(den == 0, where_zero, num / np.where(den == 0, 1.0, den))


def _hamacher_sum(a, b):
    # (a + b - 2ab) / (1 - ab) rewritten with the rests qa = 1 - a, qb = 1 - b as
    # (a qb + b qa) / (qa + a qb): sums of non-negative products, no cancellation. Its own
    # form loses every digit near 1 (both differences go to 0 as ab rounds to 1: a cut of 1
    # gave anything in [0, 2]); here a or b = 1 gives exactly 1 (and both 1, den 0: 1)
    qa, qb = 1.0 - a, 1.0 - b
    return _safe_div(a * qb + b * qa, qa + a * qb, 1.0)


# T-norms and S-norms by their .fis names, as fuzzylite defines them
NORMS = {
    "min": np.minimum, "prod": np.multiply, "max": np.maximum, "probor": _probor,
    "sum": np.add,
    "einstein_product": lambda a, b: a * b / (2.0 - (a + b - a * b)),
    "einstein_sum": lambda a, b: (a + b) / (1.0 + a * b),
    "hamacher_product": lambda a, b: _safe_div(a * b, a + b - a * b, 0.0),
    "hamacher_sum": lambda a, b: _hamacher_sum(a, b),
    "bounded_difference": lambda a, b: np.maximum(0.0, a + b - 1.0),
    "bounded_sum": lambda a, b: np.minimum(1.0, a + b),
    "drastic_product": lambda a, b: np.where(np.maximum(a, b) == 1.0, np.minimum(a, b), 0.0),
    "drastic_sum": lambda a, b: np.where(np.minimum(a, b) == 0.0, np.maximum(a, b), 1.0),
    "nilpotent_minimum": lambda a, b: np.where(a + b > 1.0, np.minimum(a, b), 0.0),
    "nilpotent_maximum": lambda a, b: np.where(a + b < 1.0, np.maximum(a, b), 1.0),
}


def hedge(name: str, mu, style: str = "fuzzylite"):
    """A hedge on a membership: fuzzylite's definitions, or Octave's powers (style "octave":
    somewhat 0.5, very 2, extremely 3)."""
    if name == "somewhat":
        return np.sqrt(mu)
    if name == "very":
        return mu * mu
    if name == "extremely" and style == "octave":
        return mu ** 3
    if name == "extremely":
        return np.where(mu <= 0.5, 2.0 * mu * mu, 1.0 - 2.0 * (1.0 - mu) ** 2)
    if name == "seldom":
        return np.where(mu <= 0.5, np.sqrt(mu / 2.0), 1.0 - np.sqrt((1.0 - mu) / 2.0))
    if name == "any":
        return np.ones_like(mu)
    raise ValueError(f"unknown hedge {name!r}")


def _defuzz_sampled(out: _Output, cut: np.ndarray, method: str, ts, imp: str, agg: str) -> np.ndarray:
    """The aggregate at out.xs only, summed there: MATLAB's evalfis / fuzzylite's defuzzifiers."""
    xs = out.xs
    f = np.zeros((cut.shape[0], xs.size))
    for t in range(cut.shape[1]):
        c = cut[:, t:t + 1]
        if np.isnan(c).all():
            continue
        g = NORMS[imp](np.nan_to_num(c, nan=0.0), out.ms[ts[t]][None, :])
        f = NORMS[agg](f, g) if agg != "max" else np.maximum(f, g)
    total = f.sum(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        if method == "centroid":
            r = (f @ xs) / total
        elif method == "bisector":     # the first sample where the running sum reaches half
            k = np.argmax(np.cumsum(f, axis=1) >= total[:, None] / 2, axis=1)
            r = xs[k]
        else:
            mx = f.max(axis=1, keepdims=True)
            top = (f == mx)
            if method == "mom":
                r = (top * xs).sum(axis=1) / top.sum(axis=1)
            else:       # MATLAB's som / lom: the smallest / largest magnitude among the maxima
                mag = np.where(top, np.abs(xs), np.inf if method == "som" else -np.inf)
                r = xs[np.argmin(mag, axis=1) if method == "som" else np.argmax(mag, axis=1)]
    return np.where(total > 0, r, np.nan)

def _defuzz(out: _Output, cut: np.ndarray, method: str, term_set=None, imp: str = "min",
            agg: str = "max") -> np.ndarray:
    """Crisp values for rows of term levels `cut` (N, K); term k implies output set
    term_set[k] (default: term k is set k)."""
    n = cut.shape[0]
    ts = list(range(cut.shape[1])) if term_set is None else term_set
    active = [t for t in range(cut.shape[1]) if not np.isnan(cut[0, t])]
    if imp not in ("min", "prod") or agg not in ("max", "sum", "probor"):
        from lut_gen.mamdani_general import defuzz_general
        return defuzz_general(out, cut, method, ts, active, imp, agg, MAX_SET_EPS * out.var.span,
                              (NORMS, _bisector, _maximum))
    if agg not in ("max", "sum"):
        out = out.refined(PROBOR_SPLIT)
    u = out.u
    # the aggregate is piecewise linear between the samples and these points (NaN: absent)
    ex = _bends(out, cut, ts, active, imp, agg)
    # the aggregated set at the universe samples and at the bends
    fb = np.zeros((n, u.size))
    fe = np.zeros(ex.shape)
    exz = np.where(np.isnan(ex), u[0], ex)
    for t in active:
        m, c = out.m[ts[t]], cut[:, t:t + 1]
        if imp == "min" and agg == "max":
            np.maximum(fb, np.minimum(c, m[None, :]), out=fb)
            np.maximum(fe, np.minimum(c, np.interp(exz, u, m)), out=fe)
            continue
        # (any other T-norm implies a set that bends between the samples: it is taken
        # piecewise linear through them, as a scaled set is)
        gb = NORMS[imp](c, m[None, :])
        ge = NORMS[imp](c, np.interp(exz, u, m))
        if agg == "max":
            np.maximum(fb, gb, out=fb)
            np.maximum(fe, ge, out=fe)
        elif agg == "sum":
            fb += gb
            fe += ge
        else:
            fb = NORMS[agg](fb, gb)
            fe = NORMS[agg](fe, ge)
    with np.errstate(divide="ignore", invalid="ignore"):
        if method == "centroid":
            return _centroid(out, fb, ex, fe)
        if method == "bisector":
            return _bisector(*_sorted(u, fb, exz, fe))
        if method in ("mom", "som", "lom") and agg == "probor":
            return _probor_maximum(out, cut, ts, active, imp, _sorted(u, fb, exz, fe)[0], method,
                                   MAX_SET_EPS * out.var.span)
        if method in ("mom", "som", "lom"):
            return _maximum(*_sorted(u, fb, exz, fe), method, MAX_SET_EPS * out.var.span)
    raise ValueError(f"unknown defuzzifier {method!r}")


def _bends(out: _Output, cut, ts, active, imp: str, agg: str) -> np.ndarray:
    """(N, E) points besides the samples where the aggregate bends, NaN where absent. Each
    implied set is linear between the samples and, clipped, the points where it meets its
    cut; a sum of such sets bends nowhere else. A max also bends where two of them cross:
    two clipped edges (fixed points: _Output.meets), an edge and another set's cut level
    (the edge's crossing of that level), or two scaled sets (found per row)."""
    n = cut.shape[0]
    cols = [out.crossings(ts[t], cut[:, t]) for t in active] if imp == "min" else []
    if agg == "max":
        for i, a in enumerate(active):
            for b in active[i + 1:]:
                sa, sb = ts[a], ts[b]
                if sa == sb:
                    continue
                if imp == "min":
                    meets = out.meets[min(sa, sb), max(sa, sb)]
                    cols += [out.crossings(sa, cut[:, b]), out.crossings(sb, cut[:, a]),
                             np.broadcast_to(meets, (n, meets.size))]
                else:
                    imply = NORMS[imp]
                    cols.append(_sign_changes(out.u, imply(cut[:, a:a + 1], out.m[sa]) - imply(cut[:, b:b + 1], out.m[sb])))
    return np.concatenate(cols, axis=1) if cols else np.zeros((n, 0))


def _sign_changes(u: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Where the piecewise-linear d (sampled on u, last axis) changes sign strictly inside a
    sample interval: 1-D d gives those points, 2-D d per row (N, most in a row), NaN-padded."""
    lo, hi = d[..., :-1], d[..., 1:]
    hit = lo * hi < 0
    with np.errstate(divide="ignore", invalid="ignore"):
        x = u[:-1] + np.diff(u) * lo / (lo - hi)
    if d.ndim == 1:
        return x[hit]
    k = int(hit.sum(axis=1).max(initial=0))
    return np.sort(np.where(hit, x, np.nan), axis=1)[:, :k]


def _centroid(out: _Output, fb, ex, fe):
    # Area and first moment of the piecewise-linear function through the samples (a
    # weighted sum: the trapezoid rule), then each crossing point inserted in turn, which
    # replaces the segment (L, R) it falls in by (L, e) and (e, R).
    u = out.u
    w0, w1 = _weights(out)
    area = fb @ w0
    mom = fb @ w1
    order = np.argsort(np.where(np.isnan(ex), np.inf, ex), axis=1)
    ex = np.take_along_axis(ex, order, axis=1)
    fe = np.take_along_axis(fe, order, axis=1)
    rows = np.arange(ex.shape[0])
    prev_x = np.full(ex.shape[0], -np.inf)
    prev_f = np.zeros(ex.shape[0])
    for k in range(ex.shape[1]):
        e, fv = ex[:, k], fe[:, k]
        ok = ~np.isnan(e)
        j = np.clip(np.searchsorted(u, np.where(ok, e, u[0]), "right") - 1, 0, u.size - 2)
        lx, lf = u[j], fb[rows, j]
        later = prev_x >= lx
        lx, lf = np.where(later, prev_x, lx), np.where(later, prev_f, lf)
        rx, rf = u[j + 1], fb[rows, j + 1]
        da, dm = _insert(lx, lf, e, fv, rx, rf)
        area += np.where(ok, da, 0.0)
        mom += np.where(ok, dm, 0.0)
        prev_x = np.where(ok, e, prev_x)
        prev_f = np.where(ok, fv, prev_f)
    return np.where(area > 0, mom / area, np.nan)


def _weights(out: _Output):
    """Trapezoid-rule weights: area = f @ w0, first moment = f @ w1 of the piecewise-linear f
    through the samples of out's universe."""
    if not hasattr(out, "_w"):
        u = out.u
        dx = np.diff(u)
        w0 = np.zeros(u.size)
        w1 = np.zeros(u.size)
        w0[:-1] += dx / 2
        w0[1:] += dx / 2
        w1[:-1] += dx * (2 * u[:-1] + u[1:]) / 6
        w1[1:] += dx * (u[:-1] + 2 * u[1:]) / 6
        out._w = (w0, w1)
    return out._w


def _interp1(x: float, xp: list, fp: list) -> float:
    """np.interp for one x (same arithmetic), on Python lists."""
    if x <= xp[0]:
        return fp[0]
    if x >= xp[-1]:
        return fp[-1]
    k = bisect_right(xp, x) - 1
    if xp[k] == x:
        return fp[k]
    return (fp[k + 1] - fp[k]) / (xp[k + 1] - xp[k]) * (x - xp[k]) + fp[k]


def _crossings_one(out: _Output, t: int, y: float) -> list:
    """_Output.crossings for one level, on Python lists (same arithmetic)."""
    if not hasattr(out, "_lists"):
        out._lists = (out.u.tolist(), [m.tolist() for m in out.m],
                      [m[:p + 1].tolist() for m, p in zip(out.m, out.peak)],
                      [(-m[p:]).tolist() for m, p in zip(out.m, out.peak)])
    u, ms, rises, falls = out._lists
    mt, p = ms[t], out.peak[t]
    if y == 0.0:
        k_lo = bisect_right(rises[t], 0.0)
        cnt = bisect_left(falls[t], 0.0)
    else:
        k_lo = bisect_left(rises[t], y)
        cnt = bisect_right(falls[t], -y)
    res = []
    for i, ok in ((k_lo - 1, k_lo > 0), (p + cnt - 1, p + cnt - 1 < len(u) - 1)):
        if ok and y <= mt[p]:
            res.append(u[i] + (y - mt[i]) * (u[i + 1] - u[i]) / (mt[i + 1] - mt[i]))
    return res


def _centroid_one(out: _Output, cuts: list) -> float:
    """_centroid for a single point."""
    w0, w1 = out._w
    act = [(t, c) for t, c in enumerate(cuts) if c is not None]
    fb = None
    for t, c in act:
        v = np.minimum(c, out.m[t])
        fb = v if fb is None else np.maximum(fb, v)
    area = float(fb @ w0)
    mom = float(fb @ w1)
    ex = []
    for t, c in act:
        ex += _crossings_one(out, t, c)
    # the bends where two clipped sets cross (as _bends; a set cut at 0 crosses nothing)
    live = [(t, c) for t, c in act if c > 0]
    for i, (a, ca) in enumerate(live):
        for b, cb in live[i + 1:]:
            ex += _crossings_one(out, a, cb) + _crossings_one(out, b, ca)
            ex += out.meets[a, b].tolist()
    ex.sort()
    u, ms = out._lists[0], out._lists[1]
    prev_x, prev_f = -np.inf, 0.0
    n = len(u)
    for e in ex:
        fv = max(min(c, _interp1(e, u, ms[t])) for t, c in act)
        j = min(max(bisect_right(u, e) - 1, 0), n - 2)
        lx, lf = u[j], float(fb[j])
        if prev_x >= lx:
            lx, lf = prev_x, prev_f
        da, dm = _insert(lx, lf, e, fv, u[j + 1], float(fb[j + 1]))
        area += da
        mom += dm
        prev_x, prev_f = e, fv
    return mom / area if area > 0 else float("nan")


def _seg(x1, y1, x2, y2):
    dx = x2 - x1
    return dx * (y1 + y2) / 2, dx * (y1 * (2 * x1 + x2) + y2 * (x1 + 2 * x2)) / 6


def _insert(lx, lf, e, fv, rx, rf):
    a1, m1 = _seg(lx, lf, e, fv)
    a2, m2 = _seg(e, fv, rx, rf)
    a0, m0 = _seg(lx, lf, rx, rf)
    return a1 + a2 - a0, m1 + m2 - m0


def _sorted(u, fb, exz, fe):
    """The aggregate's points (samples and bends) sorted per row: x, f (N, P)."""
    n = fb.shape[0]
    x = np.concatenate([np.broadcast_to(u, (n, u.size)), exz], axis=1)
    f = np.concatenate([fb, fe], axis=1)
    order = np.argsort(x, axis=1, kind="stable")
    return np.take_along_axis(x, order, axis=1), np.take_along_axis(f, order, axis=1)


def _probor_maximum(out: _Output, cut, ts, active, imp: str, x, method, eps):
    # Between two of the points x (samples, bends) every implied set g is linear, so
    # log P = sum log(1 - g) is concave there: P's least value on each piece is at one of its
    # ends, or P is constant on it (every g constant). The maximum set is then the points x
    # where P is within PROBOR_TIE of its least (relative), and the segments between two of
    # them whose middle is too (a concave log P at three equal points is constant between).
    def rest(pts):
        p = np.ones(pts.shape)
        for t in active:
            p *= 1.0 - NORMS[imp](cut[:, t:t + 1], np.interp(pts, out.u, out.m[ts[t]]))
        return p

    p = rest(x)
    low = p.min(axis=1, keepdims=True)
    at = p <= low * (1.0 + PROBOR_TIE)
    flat = at[:, 1:] & at[:, :-1] & (rest((x[:, 1:] + x[:, :-1]) / 2) <= low * (1.0 + PROBOR_TIE))
    return _maximum(x, 1.0 - p, method, eps, at=at, seg=flat)


def _maximum(x, f, method, eps, at=None, seg=None):
    # The maximum set M: where the aggregate is within MAX_TIE of its top (the points are
    # every bend, so M is a union of whole segments and single points). som / lom: its ends.
    # mom: the middle of M by length, the limit of MATLAB's and skfuzzy's mean of the
    # universe points where the set is maximal as their even universe gets fine (two tied
    # plateaus weigh by their lengths; the mean may fall between them); where M has no
    # length (peaks at a cut of 1), the mean of its points, points closer than eps one point.
    # (at, seg: the points of M and the segments between them in M, where the caller knows)
    top = f.max(axis=1)
    if at is None:
        at = f >= (top - MAX_TIE)[:, None]
    if seg is None:
        seg = at[:, 1:] & at[:, :-1]
    if method == "som":
        r = np.where(at, x, np.inf).min(axis=1)
    elif method == "lom":
        r = np.where(at, x, -np.inf).max(axis=1)
    else:
        dx = np.diff(x, axis=1) * seg
        length = dx.sum(axis=1)
        mid = (dx * (x[:, 1:] + x[:, :-1])).sum(axis=1) / 2
        first = at.copy()
        first[:, 1:] &= ~(at[:, :-1] & (np.diff(x, axis=1) <= eps))
        pts = (first * x).sum(axis=1) / first.sum(axis=1)
        r = np.where(length > eps, mid / np.where(length > eps, length, 1.0), pts)
    return np.where(top > 0, r, np.nan)


def _bisector(x, f):
    # The running area of the piecewise-linear set, the first segment where it reaches half
    # the total, then the point of that segment where the area from its left end x1 is what
    # is missing ("need"): with f = p + s t there, p t + s t^2 / 2 = need, solved as
    # t = 2 need / (p + sqrt(p^2 + 2 s need)). One form for a flat, rising, falling or
    # zero-starting segment, and no cancellation where s is tiny: the textbook root
    # (-p + sqrt(...)) / s returned the segment's left end where two clipped sets meet at
    # the same level and rounding leaves a 1e-16 slope. Zero-width and zero-height segments
    # add nothing and carry the running sum on (skfuzzy resets it to 0 after a gap in the
    # set and then bisects the part after the gap alone); where the half ends exactly at a
    # gap, every point of the gap bisects and this returns its left end.
    x1, x2, p, q = x[:, :-1], x[:, 1:], f[:, :-1], f[:, 1:]
    w = x2 - x1
    area = np.where(w > 0, 0.5 * w * (p + q), 0.0)
    acc = np.cumsum(area, axis=1)
    total = acc[:, -1]
    half = total / 2.0
    idx = np.argmax(acc >= half[:, None], axis=1)
    rows = np.arange(x.shape[0])
    need = half - np.where(idx > 0, acc[rows, np.maximum(idx - 1, 0)], 0.0)
    a, w, p, q = x1[rows, idx], w[rows, idx], p[rows, idx], q[rows, idx]
    s = (q - p) / w
    t = 2.0 * need / (p + np.sqrt(np.maximum(p * p + 2.0 * s * need, 0.0)))
    return np.where(total > 0, a + np.clip(t, 0.0, w), np.nan)
