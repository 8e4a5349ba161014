"""Breakpoint selection and quantization: from the float FIS to int16 tables.

Every table is built on a candidate grid: per input axis, the MF vertices, `sub` evenly
spaced points inside every interval between neighbouring vertices (the surface bends most
there), and an even grid, all rounded to Q16 input units. The float FIS is evaluated once on
the product of these grids; that is also the dense validation set.

Per output:
  * an axis the output does not depend on (no variation along it anywhere on the grid) is
    dropped;
  * breakpoints start at the MF vertices; then, greedily, the worst-error point of the
    validation grid names one interval per kept axis, and the candidate that splits one of
    them (at its middle candidate-grid point) and lowers the max error the most per added
    byte is taken, until the max error is below the target (--tol mode), or no split fits
    the byte budget any more (--max-bytes mode, the output with the worst error goes first);
  * then breakpoints are pruned again while the error allows (early splits can become
    redundant): in --tol mode down to the target, in --max-bytes mode down to the error
    reached, and the freed bytes are spent again (two rounds); in --max-bytes mode the
    search also starts from the range ends alone and the better result is kept;
  * values are int16 in the largest Q format that holds the output's range.
Errors are measured on the quantized table, interpolated linearly per axis (the firmware's
arithmetic in float; lut_gen then re-verifies through firmware_py.lut itself).
"""
from __future__ import annotations

import dataclasses

import numpy as np

from .mamdani import FIS
from specfmt.fis_spec import var_vertices

Q_IN = 16
ONE = 1 << Q_IN
# the candidate / validation grid is evaluated whole: beyond this many points (four inputs
# at the default density) --grid-sub, then --grid-even, are lowered until it fits
MAX_GRID_POINTS = 1_500_000


def q16(x) -> np.ndarray:
    return np.floor(np.asarray(x, dtype=float) * ONE + 0.5).astype(np.int64)


@dataclasses.dataclass
class Table:
    name: str
    axes: tuple                  # input index per kept axis
    bps: list                    # per axis: np.int64 Q16 breakpoints
    values: np.ndarray           # int16 raw values, shape = len(bps[i])...
    frac_bits: int
    max_err: float = float("nan")   # fraction of the output range, on the validation grid
    rms_err: float = float("nan")

    @property
    def nbytes(self) -> int:
        return surface_bytes([len(b) for b in self.bps])


def surface_bytes(counts) -> int:
    """Data bytes of one surface table in the .flut: int32 breakpoints + int16 values,
    4-aligned (a rules shape's: rules_compile.shape_bytes; an artifact's own bytes are its file)."""
    nv = int(np.prod(counts)) if len(counts) else 1
    v = 2 * nv
    return 4 * int(sum(counts)) + v + (-v) % 4


def frac_bits_for(lo: float, hi: float) -> int:
    m = max(abs(lo), abs(hi))
    f = 15
    while f > 0 and m * (1 << f) > 32767:
        f -= 1
    return f


def candidate_axis(var, sub: int, even: int) -> np.ndarray:
    """Q16 candidate coordinates of one input axis."""
    v = var_vertices(var)
    pts = list(v) + list(np.linspace(var.lo, var.hi, even))
    for a, b in zip(v, v[1:]):
        pts += list(np.linspace(a, b, sub + 2)[1:-1])
    return np.unique(q16(pts))


def interp_matrix(x: np.ndarray, bp: np.ndarray):
    """Linear interpolation (clamped) at x from nodes bp, as (lower node index, weight of
    the upper node) per x: each x blends two nodes."""
    xf = np.clip(x.astype(float), bp[0], bp[-1])
    i = np.clip(np.searchsorted(bp, xf, "right") - 1, 0, len(bp) - 2)
    w = (xf - bp[i]) / (bp[i + 1] - bp[i])
    return i, w


def apply_separable(values: np.ndarray, mats: list) -> np.ndarray:
    """values interpolated along each axis in turn (the table on the validation grid)."""
    out = values
    for k, (i, w) in enumerate(mats):
        shape = [1] * out.ndim
        shape[k] = len(w)
        w = w.reshape(shape)
        lo = np.take(out, i, axis=k)
        hi = np.take(out, i + 1, axis=k)
        out = lo + (hi - lo) * w
    return out


def _no_output_reason(fis: FIS, grid, truth) -> str:
    """Why the FIS gives no output at the first such grid point."""
    at = tuple(int(k[0]) for k in np.nonzero(np.isnan(truth).any(axis=-1)))
    return no_output_reason(fis, [float(g[k]) / ONE for g, k in zip(grid, at)])


def _jump_points(var) -> np.ndarray:
    """Q16 points either side of where a set of var jumps, inside its range."""
    pts = []
    for s in var.sets:
        p = s.params
        if s.kind in ("rectmf", "binarymf"):
            pts += list(p[:2] if s.kind == "rectmf" else p[:1])
        elif s.degenerate:
            pts.append(p[1])
        elif s.kind == "discretemf":
            xs = p[0::2]
            pts += [a for a, b in zip(xs, xs[1:]) if a == b]
    q = q16(pts) if pts else np.zeros(0, dtype=np.int64)
    out = np.concatenate([q - 1, q, q + 1])
    return out[(out >= q16(var.lo)) & (out <= q16(var.hi))]


def no_rule_region(fis: FIS, grid, raw) -> str:
    """Where on the grid no rule fires (the bounding box of those points) and what the
    outputs are there."""
    dead = np.isnan(raw).any(axis=-1)
    box = []
    covered = np.zeros_like(dead)
    # slabs: the values of one input at which no rule fires whatever the others are
    for a, (v, g) in enumerate(zip(fis.inputs, grid)):
        others = tuple(k for k in range(dead.ndim) if k != a)
        ks = np.flatnonzero(dead.all(axis=others) if others else dead)
        if not len(ks):
            continue
        sl = [slice(None)] * dead.ndim
        sl[a] = ks
        covered[tuple(sl)] = True
        parts = np.split(ks, np.flatnonzero(np.diff(ks) > 1) + 1)
        txt = [f"{g[p[0]] / ONE:g}" if len(p) == 1 else f"[{g[p[0]] / ONE:g}, {g[p[-1]] / ONE:g}]"
               for p in parts[:4]]
        box.append(f"{v.name} = {' or '.join(txt)}" + (" ..." if len(parts) > 4 else ""))
    rest = np.argwhere(dead & ~covered)
    if len(rest):
        first = ", ".join(f"{v.name}={g[k] / ONE:g}" for v, g, k in zip(fis.inputs, grid, rest[0]))
        box.append(f"{len(rest)} other points, the first at {first}")
    how = "the midpoint of its range" if fis.spec.no_rule == "midpoint" else "system.no_rule"
    vals = ", ".join(f"{o.name}={d:g}" for o, d in zip(fis.outputs, fis.default))
    return (f"no rule fires at {int(dead.sum())} of {dead.size} grid points ({', '.join(box)}): "
            f"each output there is {how} ({vals}; system.no_rule, import --no-rule)")


def no_output_reason(fis: FIS, xs) -> str:
    """Why the FIS gives no output at the point xs: a combination of the sets active there
    that no rule covers (fix the rules), or else sets that leave it uncovered."""
    import itertools

    from specfmt.fis_spec import membership
    where = ", ".join(f"{v.name}={x:g}" for v, x in zip(fis.inputs, xs))
    active = [[j for j, mf in enumerate(v.sets) if float(membership(v, mf, np.array([x]))[0]) > 0]
              for v, x in zip(fis.inputs, xs)]
    bare = [v.name for v, a in zip(fis.inputs, active) if not a]
    if not fis.spec.plain:
        return (f"the FIS gives no output at {where} (no rule fires there): fix the sets or the "
                f"rules" + (f" (no set of {', '.join(bare)} covers it)" if bare else ""))
    if bare:
        return (f"the FIS gives no output at {where}: no set of {', '.join(bare)} covers it "
                f"(no rule fires): fix the sets")
    ruled = {r[:len(fis.inputs)] for r in fis.spec.rules}
    for c in itertools.product(*active):
        if c not in ruled:
            names = ", ".join(f"{v.name}={v.sets[k].label}" for v, k in zip(fis.inputs, c))
            return (f"the FIS gives no output at {where}: rules.table has no rule for {names} "
                    f"(no rule fires): add that rule")
    return f"the FIS gives no output at {where} (no rule fires): fix the sets or the rules"


class Compiler:
    """Holds the candidate grid, the truth on it, and builds tables for each output."""

    def __init__(self, fis: FIS, sub: int = 8, even: int = 21, progress=None):
        self.fis = fis

        def grid(sub, even):
            return [candidate_axis(v, sub, even if not v.wrap else 2 * even - 1) for v in fis.inputs]
        self.grid = grid(sub, even)
        asked = (sub, even)
        while int(np.prod([len(g) for g in self.grid])) > MAX_GRID_POINTS and (sub > 1 or even > 5):
            sub, even = (sub - 1, even) if sub > 1 else (sub, even - 2)
            self.grid = grid(sub, even)
        self.grid_sub, self.grid_even = sub, even
        if (sub, even) != asked and progress:
            progress(f"--grid-sub {asked[0]} --grid-even {asked[1]} would make a grid of more than "
                     f"{MAX_GRID_POINTS} points: using --grid-sub {sub} --grid-even {even}")
        self.verts = [np.unique(q16(var_vertices(v))) for v in fis.inputs]
        if progress:
            progress(f"evaluating the FIS on the {'x'.join(str(len(g)) for g in self.grid)} validation grid")
        # a set that jumps (Rectangle, Binary, a zero-width set, a Discrete step) makes the
        # outputs jump: candidates one Q16 step either side hold the jump within that step
        self._edges = [_jump_points(v) for v in fis.inputs]
        self.grid = [np.unique(np.concatenate([g, e])) for g, e in zip(self.grid, self._edges)]
        raw = fis.evaluate_grid(*[g / ONE for g in self.grid], fill=False)
        if np.isnan(raw).any():
            if fis.spec.no_rule == "refuse":
                raise ValueError(_no_output_reason(fis, self.grid, raw))
            if progress:
                progress("warning: " + no_rule_region(fis, self.grid, raw))
            # the outputs jump where the default begins: candidates one Q16 step either side
            # of the region let a table hold the jump within that step
            dead = np.isnan(raw).any(axis=-1)
            for a, g in enumerate(self.grid):
                at = np.unique(g[np.nonzero(dead)[a]])
                lo, hi = q16(fis.inputs[a].lo), q16(fis.inputs[a].hi)
                self._edges[a] = np.clip(np.concatenate([self._edges[a], at, at - 1, at + 1]), lo, hi)
                self.grid[a] = np.unique(np.concatenate([g, self._edges[a]]))
            raw = fis.evaluate_grid(*[g / ONE for g in self.grid], fill=False)
        self.truth = fis.fill(raw)
        self.progress = progress
        self._ctx = {}
        self.rounds = 2     # prune-and-regrow rounds in --max-bytes mode
        self._frac = self._frac_bits()

    def _frac_bits(self) -> list:
        """The Q format of each output: its range, or the values where they leave it (a
        Takagi-Sugeno linear output is not bounded by its range)."""
        t = self.truth.reshape(-1, self.truth.shape[-1])
        return [frac_bits_for(min(o.lo, float(t[:, j].min())), max(o.hi, float(t[:, j].max())))
                for j, o in enumerate(self.fis.outputs)]

    def output_index(self, name: str) -> int:
        return self.fis.names.index(name)

    def depends(self, j: int) -> tuple:
        """Input axes output j varies along."""
        t = self.truth[..., j]
        span = self.fis.outputs[j].span
        return tuple(a for a in range(t.ndim)
                     if np.max(np.abs(t - np.take(t, [0], axis=a))) > 1e-9 * span)

    def _sub_truth(self, j, axes):
        t = self.truth[..., j]
        idx = tuple(slice(None) if a in axes else 0 for a in range(t.ndim))
        return t[idx]

    def _quantize(self, j, vals):
        f = self._frac[j]
        return np.clip(np.floor(vals * (1 << f) + 0.5), -32768, 32767)

    def context(self, j):
        """(kept axes, their validation grids, the truth on them) for output j. An output
        with at most two kept axes gets its own finer grid (it is cheap)."""
        if j in self._ctx:
            return self._ctx[j]
        axes = self.depends(j)
        if len(axes) <= 2:
            grids = [np.unique(np.concatenate([candidate_axis(self.fis.inputs[a], 30 if len(axes) == 1 else 12,
                                                              401 if len(axes) == 1 else 61), self._edges[a]]))
                     for a in axes]
            coords = [grids[axes.index(a)] / ONE if a in axes else self.grid[a][:1] / ONE
                      for a in range(len(self.fis.inputs))]
            truth = self.fis.evaluate_grid(*coords, outputs=[self.fis.names[j]])[..., 0].reshape(
                tuple(len(g) for g in grids))
        else:
            grids = [self.grid[a] for a in axes]
            truth = self._sub_truth(j, axes)
        self._ctx[j] = (axes, grids, truth)
        return self._ctx[j]

    def errors(self, j, axes, sel, truth_sub=None, slab=None):
        """|table - truth| / range on the validation grid (or, with slab = (k, lo, hi), on
        the grid rows lo..hi of the k-th kept axis only)."""
        _, grids, t = self.context(j)
        vals = t[np.ix_(*sel)] if sel else t
        qv = self._quantize(j, vals) / (1 << self._frac[j])
        xs = list(grids)
        if slab is not None:
            k, lo, hi = slab
            xs[k] = xs[k][lo:hi + 1]
            t = t[(slice(None),) * k + (slice(lo, hi + 1),)]
        mats = [interp_matrix(x, g[s]) for x, g, s in zip(xs, grids, sel)]
        return np.abs(apply_separable(qv, mats) - t) / self.fis.outputs[j].span

    def build(self, tol: float = 0.005, max_bytes: int | None = None, margin: float = 0.8) -> list:
        """Tables for every output: meeting tol * margin on the validation grid at the least
        bytes found, or (max_bytes) the least worst-output error found within the budget."""
        self._frac = self._frac_bits()
        target = tol * margin
        if max_bytes is None:
            st = self._grow(self._start("vertices"), target, None)
            for x in st:
                self._prune(x, target)
        else:
            # both starts: the vertex grid is the better one unless it eats the budget
            best = None
            for start in ("vertices", "ends"):
                st0 = self._start(start)
                if sum(surface_bytes([len(s) for s in x["sel"]]) for x in st0) > max_bytes:
                    continue
                st = self._grow(st0, target, max_bytes)
                for _ in range(self.rounds):
                    # free the bytes of breakpoints the final tables do not need, spend again
                    worst = max(x["err"].max() for x in st)
                    for x in st:
                        self._prune(x, worst)
                        x["done"] = False
                    st = self._grow(st, target, max_bytes)
                worst = max(x["err"].max() for x in st)
                if best is None or worst < best[0]:
                    best = (worst, st)
            if best is None:
                small = sum(surface_bytes([2] * len(x["axes"])) for x in self._start("ends"))
                raise ValueError(f"--max-bytes {max_bytes} is below the {small} bytes of the smallest tables")
            st = best[1]
        return self._tables(st)

    def _start(self, how: str) -> list:
        st = []
        for j in range(len(self.fis.outputs)):
            axes, grids, ts = self.context(j)
            if how == "vertices":
                sel = [sorted(set(np.searchsorted(g, self.verts[a]).tolist())) for a, g in zip(axes, grids)]
            else:
                sel = [[0, len(g) - 1] for g in grids]
            st.append({"j": j, "axes": axes, "sel": sel, "truth": ts,
                       "err": self.errors(j, axes, sel, ts), "done": False})
        return st

    def _grow(self, st, target, max_bytes):
        outs = self.fis.outputs
        used = sum(surface_bytes([len(s) for s in x["sel"]]) for x in st)
        it = 0
        while True:
            live = [x for x in st if not x["done"] and (max_bytes is not None or x["err"].max() > target)]
            if not live:
                break
            x = max(live, key=lambda s: s["err"].max())
            budget = None if max_bytes is None else max_bytes - used
            step = self._refine(x, budget)
            if step is None:
                x["done"] = True
                continue
            used += step
            it += 1
            if self.progress and it % 25 == 0:
                self.progress(f"refining: {it} breakpoints added, {used} bytes, worst "
                              + ", ".join(f"{outs[s['j']].name} {s['err'].max():.4f}" for s in st))
        return st

    def _prune(self, x, target):
        """Drop breakpoints (the greedy's early ones can become redundant) while the max
        error stays within target."""
        removed = True
        while removed:
            removed = False
            for k in range(len(x["axes"])):
                p = 1
                while p < len(x["sel"][k]) - 1:
                    s = x["sel"][k]
                    lo, hi = s[p - 1], s[p + 1]
                    sel = [list(t) for t in x["sel"]]
                    del sel[k][p]
                    part = self.errors(x["j"], x["axes"], sel, x["truth"], slab=(k, lo, hi))
                    if part.max() <= target:
                        x["sel"] = sel
                        x["err"][(slice(None),) * k + (slice(lo, hi + 1),)] = part
                        removed = True
                    else:
                        p += 1

    def _tables(self, st) -> list:
        outs = self.fis.outputs
        tables = []
        for x in st:
            j = x["j"]
            vals = x["truth"][np.ix_(*x["sel"])] if x["sel"] else x["truth"]
            tables.append(Table(name=outs[j].name, axes=x["axes"],
                                bps=[g[s] for g, s in zip(self.context(j)[1], x["sel"])],
                                values=self._quantize(j, vals).astype(np.int16), frac_bits=self._frac[j],
                                max_err=float(x["err"].max()), rms_err=float(np.sqrt(np.mean(x["err"] ** 2)))))
        return tables

    def _refine(self, x, budget):
        e = x["err"]
        if not x["axes"]:
            return None
        w = np.unravel_index(np.argmax(e), e.shape)
        emax = e[tuple(w)]
        nd = e.ndim
        best = None
        for k, a in enumerate(x["axes"]):
            s = x["sel"][k]
            pos = np.searchsorted(s, w[k], "right") - 1
            pos = min(max(pos, 0), len(s) - 2)
            lo, hi = s[pos], s[pos + 1]
            if hi - lo < 2:
                continue        # no candidate point between these two breakpoints
            mid = (lo + hi) // 2
            counts = [len(t) for t in x["sel"]]
            add = surface_bytes(counts[:k] + [counts[k] + 1] + counts[k + 1:]) - surface_bytes(counts)
            if budget is not None and add > budget:
                continue
            sel = [list(t) for t in x["sel"]]
            sel[k] = sorted(s + [mid])
            part = self.errors(x["j"], x["axes"], sel, x["truth"], slab=(k, lo, hi))
            # the max outside the slab is unchanged by the split
            prof = e.max(axis=tuple(d for d in range(nd) if d != k))
            outside = max(prof[:lo].max(initial=0.0), prof[hi + 1:].max(initial=0.0))
            new_max = max(outside, part.max())
            wl = tuple(w[d] if d != k else w[k] - lo for d in range(nd))
            score = ((emax - new_max) / add, (emax - part[wl]) / add)
            if best is None or score > best[0]:
                best = (score, sel, part, add, (k, lo, hi))
        if best is None:
            return None
        _, x["sel"], part, add, (k, lo, hi) = best
        e[(slice(None),) * k + (slice(lo, hi + 1),)] = part
        return add

    def uniform(self, tables: list) -> list:
        """Uniform grids with the same breakpoint counts (so the same bytes) as `tables`."""
        res = []
        for t in tables:
            j = self.output_index(t.name)
            bps = [np.unique(q16(np.linspace(self.fis.inputs[a].lo, self.fis.inputs[a].hi, len(b))))
                   for a, b in zip(t.axes, t.bps)]
            res.append(self.grid_table(j, t.axes, bps))
        return res

    def uniform_for_bytes(self, budget: int) -> list:
        """Uniform grids within `budget` data bytes in all: every axis of every table gets
        its vertex count times one common factor, the largest that fits."""
        deps = [self.depends(j) for j in range(len(self.fis.outputs))]
        base = [[len(self.verts[a]) for a in d] for d in deps]

        def counts(f):
            return [[max(2, int(round(b * f))) for b in bs] for bs in base]

        f = 0.01
        while sum(surface_bytes(c) for c in counts(f * 1.01)) <= budget and f < 1e3:
            f *= 1.01
        res = []
        for j, (d, cs) in enumerate(zip(deps, counts(f))):
            bps = [np.unique(q16(np.linspace(self.fis.inputs[a].lo, self.fis.inputs[a].hi, c)))
                   for a, c in zip(d, cs)]
            res.append(self.grid_table(j, d, bps))
        return res

    def grid_table(self, j: int, axes: tuple, bps: list) -> Table:
        """A table with the given breakpoints, values from the FIS at the nodes, its error
        measured on the validation grid like the compiler's own tables."""
        o = self.fis.outputs[j]
        f = self._frac[j]
        coords = [bps[axes.index(a)] / ONE if a in axes else self.grid[a][:1] / ONE
                  for a in range(len(self.fis.inputs))]
        vals = self.fis.evaluate_grid(*coords, outputs=[o.name])[..., 0].reshape(tuple(len(b) for b in bps))
        q = np.clip(np.floor(vals * (1 << f) + 0.5), -32768, 32767)
        _, grids, t = self.context(j)
        mats = [interp_matrix(g, b) for g, b in zip(grids, bps)]
        e = np.abs(apply_separable(q / (1 << f), mats) - t) / o.span
        return Table(name=o.name, axes=axes, bps=bps, values=q.astype(np.int16), frac_bits=f,
                     max_err=float(e.max()), rms_err=float(np.sqrt(np.mean(e ** 2))))
