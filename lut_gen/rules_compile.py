"""Compile a spec into the rule-level kinds of the .flut (format version 2): `rules`, `exact`.

The front end is the same for both: each input's sets as trapezoid pieces (vertices in the
input's Q format; a wrapped set as its copies shifted by the period), the rule table as set
indices. Per output the firmware then has the clip level of each output set and needs the
centroid F(c) of max_j min(c_j, mu_j(u)). Outputs whose sets have the same shape relative to
their range (k_x and k_y in the paper spec) share one "shape":
  * exact: the shape's knots (every vertex, every crossing of two sets' edges, the range
    ends) in a normalised Q20 coordinate and each set's membership there (Q15); the
    firmware integrates the piecewise-linear aggregate in closed form.
  * rules: a table of F over the clip levels the rules can reach (normalised to the range,
    u16 Q16), breakpoints chosen greedily against those reachable clip vectors until the
    max error is below tol (the firmware interpolates it like a surface table).
Layout: docs/flut-format.md; reader: firmware_py/fuzzy_rules.py.
"""
from __future__ import annotations

import struct

import numpy as np

from firmware_py import fuzzy_rules as fr
from firmware_py import lut as fw

from . import artifact
from .mamdani import FIS
from specfmt.fis_spec import Spec, mf_value
from .tables import candidate_axis, q16

# what each kind can defuzzify, and why not the rest (refused at build time)
SUPPORTED = {"surface": ("centroid", "bisector", "mom", "som", "lom"),
             "rules": ("centroid", "bisector"),
             "exact": ("centroid",)}
WHY_NOT = {
    ("rules", "mom"): "the mean/smallest/largest of maximum jumps where two clip levels tie, "
                      "which no interpolated clip-space table can follow",
    ("exact", "bisector"): "the bisector of a piecewise-linear area needs a square root; the "
                           "exact kind has only the centroid's closed form",
    ("exact", "mom"): "not implemented in the exact kind's closed form (only the centroid is)",
}


def refuse_reason(kind: str, defuzzifier: str) -> str | None:
    """Why `kind` cannot do `defuzzifier` (None: it can)."""
    if defuzzifier in SUPPORTED[kind]:
        return None
    key = (kind, "mom" if defuzzifier in ("som", "lom") else defuzzifier)
    why = WHY_NOT.get(key, "not supported")
    return (f"the {kind} kind cannot do the {defuzzifier} defuzzifier: {why} "
            f"(it supports {', '.join(SUPPORTED[kind])}; the surface kind supports all)")


def spec_refusal(spec: Spec, kind: str) -> str | None:
    """Why the rules / exact kind cannot represent spec exactly (None: it can). The firmware
    computes trapezoid memberships from vertices, rule firing as the min over all three
    inputs, and each output set's clip level as the max over its rules, all in integers."""
    why = []
    if spec.sugeno:
        why.append("a Takagi-Sugeno system (the firmware's inference is Mamdani)")
    if spec.defuzz_sampling != "exact":
        why.append(f"defuzz_sampling {spec.defuzz_sampling} (the firmware's centroid is the exact one)")
    if spec.and_method != "min":
        why.append(f"and_method {spec.and_method} (the firing is a min)")
    if spec.implication != "min":
        why.append(f"implication {spec.implication} (the output sets are clipped, not scaled)")
    if spec.aggregation != "max":
        why.append(f"aggregation {spec.aggregation} (one clip level per output set: the max over its rules)")
    for what, bad in (("OR rules", [r for r in range(len(spec.rules)) if spec.connection(r) == "or"]),
                      ("NOT", [r for r, ru in enumerate(spec.rules) if any(k is not None and k < 0 for k in ru)]),
                      ("don't-care", [r for r, ru in enumerate(spec.rules) if any(k is None for k in ru)]),
                      ("rule weights", [r for r in range(len(spec.rules)) if spec.weight(r) != 1.0]),
                      ("hedges", [r for r in range(len(spec.hedges)) if any(spec.hedges[r])])):
        if bad:
            why.append(f"{what} (rule {', '.join(str(r + 1) for r in bad[:5])}{', ...' if len(bad) > 5 else ''})")
    for v in spec.inputs + spec.outputs:
        for s_ in v.sets:
            if s_.kind not in ("trimf", "trapmf"):
                why.append(f"{v.name}.{s_.label} is {s_.kind} (not piecewise linear: memberships come from "
                           "trapezoid vertices)")
            elif s_.degenerate:
                why.append(f"{v.name}.{s_.label} is a zero-width {s_.kind}")
    if not why:
        return None
    return (f"the {kind} kind cannot represent this system exactly: " + "; ".join(why[:6])
            + ("; ..." if len(why) > 6 else "") + " (use --kind surface, which tabulates any system)")


def _trap(mf) -> tuple:
    p = mf.params
    return (p[0], p[1], p[1], p[2]) if mf.kind == "trimf" else tuple(p)


def vertex_frac_bits(var) -> int:
    """The most fractional bits (16..24) that keep every vertex and range end in int32."""
    m = max([abs(var.lo), abs(var.hi)] + [abs(p) + (var.span if var.wrap else 0)
                                          for s in var.sets for p in s.params])
    f = 24
    while f > 16 and m * (1 << f) >= 2 ** 31 - 1:
        f -= 1
    if m * (1 << f) >= 2 ** 31 - 1:
        raise ValueError(f"input {var.name}: vertices up to {m:g} do not fit the Q16 int32 format")
    return f


def input_pieces(var) -> tuple[int, list]:
    """(frac bits, [(set, a, b, c, d)]) of one input: each set's trapezoid, plus on a wrapped
    universe its copies shifted by +-period that reach into the range."""
    f = vertex_frac_bits(var)
    shifts = (0.0, var.span, -var.span) if var.wrap else (0.0,)
    out = []
    for s, mf in enumerate(var.sets):
        for sh in shifts:
            v = [p + sh for p in _trap(mf)]
            if sh and not (v[0] <= var.hi and v[3] >= var.lo):
                continue
            out.append((s,) + tuple(int(np.floor(p * (1 << f) + 0.5)) for p in v))
    return f, out


# ---------------------------------------------------------------- output shapes

def normalised_sets(var) -> list:
    """Each set's trapezoid in the coordinate (u - lo) / span."""
    return [tuple((p - var.lo) / var.span for p in _trap(mf)) for mf in var.sets]


def _mu(tr, x):
    a, b, c, d = tr
    from specfmt.fis_spec import MF
    return mf_value(MF("x", "trapmf", (a, b, c, d)), x)


def shape_key(var) -> tuple:
    return tuple(tuple(int(round(p * (1 << fr.X_BITS))) for p in t) for t in normalised_sets(var))


def shapes_of(spec: Spec) -> tuple[list, list]:
    """(shape index per output, first output index of each shape)."""
    keys, first, idx = [], [], []
    for j, o in enumerate(spec.outputs):
        k = shape_key(o)
        if k not in keys:
            keys.append(k)
            first.append(j)
        idx.append(keys.index(k))
    return idx, first


def exact_knots(var) -> tuple[list, list]:
    """(knots Q20, per set the Q15 membership at each knot) of one output's shape."""
    sets = normalised_sets(var)
    pts = {0.0, 1.0}
    for t in sets:
        pts.update(p for p in t if 0.0 < p < 1.0)
    base = sorted(pts)
    extra = []
    for p, q in zip(base, base[1:]):
        mp = [float(_mu(t, p)) for t in sets]
        mq = [float(_mu(t, q)) for t in sets]
        for j in range(len(sets)):
            for k in range(j + 1, len(sets)):
                dp, dq = mp[j] - mp[k], mq[j] - mq[k]
                if dp * dq < 0:
                    extra.append(p + dp / (dp - dq) * (q - p))
    one = 1 << fr.X_BITS
    knots = sorted({int(round(x * one)) for x in base + extra})
    mus = [[int(np.floor(float(_mu(t, k / one)) * 32768 + 0.5)) for k in knots] for t in sets]
    return knots, mus


# ---------------------------------------------------------------- reachable clip levels

def _sample_axes(fis: FIS, n_random: int, seed: int) -> tuple[list, list]:
    """(grid axes, random columns) of the points the clip levels are sampled at: the grid of
    every vertex, boundary and in-between point, and n_random uniform points."""
    rng = np.random.default_rng(seed)
    axes = [candidate_axis(v, 4, 21 if not v.wrap else 41) / 65536 for v in fis.inputs]
    return axes, [rng.uniform(v.lo, v.hi, n_random) for v in fis.inputs]


def reachable_clips(fis: FIS, n_random: int = 60000, seed: int = 2024) -> list:
    """Per output, the (N, n_sets) clip levels the rules produce over the input space: at
    random points and on the grid of every vertex, boundary and in-between points."""
    axes, rand = _sample_axes(fis, n_random, seed)
    grid = np.meshgrid(*axes, indexing="ij")
    cols = [np.concatenate([g.ravel(), r]) for g, r in zip(grid, rand)]
    res = [[] for _ in fis.outputs]
    for s in range(0, cols[0].size, 20000):
        cuts = fis.cuts(*[c[s:s + 20000] for c in cols])
        for j, c in enumerate(cuts):
            res[j].append(np.nan_to_num(c, nan=0.0))
    return [unique_rows(np.round(np.concatenate(r) * 65536) / 65536) for r in res]


# a clip level counts as fired when it survives reachable_clips' rounding to 1/65536:
# round(c * 65536) > 0 (half to even), i.e. c > 2^-17
FIRED = 2.0 ** -17


def unfired_output(fis: FIS, n_random: int = 60000, seed: int = 2024) -> int | None:
    """The first output j for which reachable_clips(fis)[j] has a row whose largest clip is
    0 (no rule fires there), or None: the same answer at the same points, without the clip
    levels. A rule fires above FIRED at a point iff each of its antecedent memberships does
    (the firing is their min), so per input only the pattern of sets above FIRED matters:
    the few distinct patterns along each axis are crossed once, then looked up per point.
    The exact kind needs only this answer from the clip levels; this is most of its build.
    Only the fast (plain, piecewise-linear) system: otherwise None is not promised (ask
    reachable_clips)."""
    assert fis.fast
    axes, rand = _sample_axes(fis, n_random, seed)
    pats, grid_ids, rand_ids = [], [], []
    for i, (ax, r) in enumerate(zip(axes, rand)):
        x = fis.fold(i, np.concatenate([ax, r]))
        order = np.argsort(x, kind="stable")       # np.interp is ~3x faster on sorted points
        xs = x[order]
        code_s = np.zeros(x.shape, np.int64)        # the pattern as bits (one per set)
        for k, mm in enumerate(fis.in_m[i]):
            code_s |= (np.interp(xs, fis.in_u[i], mm) > FIRED).astype(np.int64) << k
        code = np.empty_like(code_s)
        code[order] = code_s
        if len(fis.in_m[i]) <= 16:                  # the distinct codes by a lookup, not a sort
            seen = np.zeros(1 << len(fis.in_m[i]), bool)
            seen[code] = True
            p = np.flatnonzero(seen)
            inv = (np.cumsum(seen) - 1)[code]
        else:
            p, inv = np.unique(code, return_inverse=True)
            inv = inv.ravel()
        pats.append((p[:, None] >> np.arange(len(fis.in_m[i]))) & 1 == 1)
        grid_ids.append(inv[:len(ax)])
        rand_ids.append(inv[len(ax):])
    ante = fis._ante
    for j, concl in enumerate(fis._concl):
        rules = np.unique(np.concatenate([rs for rs in concl if len(rs)] or [np.zeros(0, int)]))
        fires = np.zeros([len(p) for p in pats], bool)
        for r in rules:
            a = ante[r]
            term = pats[0][:, a[0]]
            for i in range(1, len(pats)):
                term = np.multiply.outer(term, pats[i][:, a[i]])
            fires |= term
        if not fires[np.ix_(*grid_ids)].all() or not fires[tuple(rand_ids)].all():
            return j
    return None


def unique_rows(a: np.ndarray) -> np.ndarray:
    """np.unique(a, axis=0), the same rows in the same order, several times faster: one
    lexsort over the columns instead of a sort of whole rows as records."""
    a = np.ascontiguousarray(a)
    if len(a) == 0:
        return a.copy()
    s = a[np.lexsort(a.T[::-1])]
    keep = np.ones(len(s), bool)
    keep[1:] = (s[1:] != s[:-1]).any(axis=1)
    return s[keep]


def _F(fis: FIS, j: int, cut: np.ndarray, method: str) -> np.ndarray:
    """Normalised defuzzified value of output j's shape at clip rows `cut`."""
    o = fis.outputs[j]
    y = fis.defuzz(j, cut, method)
    y = (y - o.lo) / o.span
    return np.where(np.isnan(y), 0.5, y)      # no set fired: never reached, any value will do


def _interp(bps: list, vals: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Multilinear interpolation (clamped) of the node values at pts (N, n_axes)."""
    n = pts.shape[0]
    idx, ws = [], []
    for k, b in enumerate(bps):
        x = np.clip(pts[:, k], b[0], b[-1])
        i = np.clip(np.searchsorted(b, x, "right") - 1, 0, len(b) - 2)
        idx.append(i)
        ws.append((x - b[i]) / (b[i + 1] - b[i]))
    out = np.zeros(n)
    d = len(bps)
    for corner in range(1 << d):
        w = np.ones(n)
        ix = []
        for k in range(d):
            hi = corner >> (d - 1 - k) & 1
            w = w * (ws[k] if hi else 1 - ws[k])
            ix.append(idx[k] + hi)
        out += w * vals[tuple(ix)]
    return out


def shape_bytes(counts) -> int:
    """Bytes of one rules shape in the .flut: its record, u16 breakpoints and values, 4-aligned."""
    nv = int(np.prod(counts))
    v = 2 * (nv + sum(counts))
    return fr.RULES_SHAPE.size + v + (-v) % 4


class ShapeTable:
    """Greedy non-uniform breakpoints for one shape's clip-space table."""

    def __init__(self, fis: FIS, j: int, clips: np.ndarray, kinks, method: str):
        self.fis, self.j, self.method = fis, j, method
        lo, hi = clips.min(axis=0), clips.max(axis=0)
        self.axes = tuple(int(s) for s in np.flatnonzero(hi > lo))
        self.fixed = np.where(hi > lo, 0.0, lo)
        self.pts = clips[:, list(self.axes)]
        self.truth = _F(fis, j, clips, method)
        self.bps = []
        for k, s in enumerate(self.axes):
            a, b = int(np.floor(lo[s] * 32768)), int(np.ceil(hi[s] * 32768))
            self.bps.append(sorted({a, b} | {q for q in kinks if a < q < b}))
        self._cache = {}

    def nodes(self, bps) -> np.ndarray:
        """Node values (u16 Q16 of the normalised range) on the grid of Q15 breakpoints."""
        grid = np.meshgrid(*[np.array(b) / 32768 for b in bps], indexing="ij")
        shape = grid[0].shape
        cut = np.tile(self.fixed, (grid[0].size, 1))
        for k, s in enumerate(self.axes):
            cut[:, s] = grid[k].ravel()
        keys = [tuple(r) for r in np.round(cut * 32768).astype(np.int64)]
        todo = [i for i, kk in enumerate(keys) if kk not in self._cache]
        if todo:
            v = _F(self.fis, self.j, cut[todo], self.method)
            for i, x in zip(todo, v):
                self._cache[keys[i]] = x
        vals = np.array([self._cache[kk] for kk in keys]).reshape(shape)
        return np.clip(np.floor(vals * 65536 + 0.5), 0, 65535)

    def errors(self, bps) -> np.ndarray:
        q = self.nodes(bps) / 65536
        return np.abs(_interp([np.array(b) / 32768 for b in bps], q, self.pts) - self.truth)

    def build(self, target: float, max_bytes: int | None):
        err = self.errors(self.bps)
        while err.max() > target:
            w = int(np.argmax(err))
            best = None
            for k in range(len(self.axes)):
                b = self.bps[k]
                x = self.pts[w, k] * 32768
                i = min(max(int(np.searchsorted(b, x, "right")) - 1, 0), len(b) - 2)
                if b[i + 1] - b[i] < 2:
                    continue
                nb = [list(t) for t in self.bps]
                nb[k] = sorted(b + [(b[i] + b[i + 1]) // 2])
                add = shape_bytes([len(t) for t in nb]) - shape_bytes([len(t) for t in self.bps])
                if max_bytes is not None and shape_bytes([len(t) for t in nb]) > max_bytes:
                    continue
                e = self.errors(nb)
                score = ((err.max() - e.max()) / add, (err[w] - e[w]) / add)
                if best is None or score > best[0]:
                    best = (score, nb, e)
            if best is None:
                break
            _, self.bps, err = best
        self.err = err
        self.values = self.nodes(self.bps).astype(np.int64)
        return self

    @property
    def nbytes(self) -> int:
        return shape_bytes([len(b) for b in self.bps])


# ---------------------------------------------------------------- packing

def pack(spec: Spec, kind: str, calib: list, shapes: list, shape_of: list) -> bytes:
    code = {"rules": fr.KIND_RULES, "exact": fr.KIND_EXACT}[kind]
    body = artifact.controller_records(spec, calib)
    fronts = [input_pieces(v) for v in spec.inputs]
    n_pieces = sum(len(p) for _, p in fronts)
    body += fr.FUZZ.pack(n_pieces, len(spec.rules), len(shapes), *[len(v.sets) for v in spec.inputs])
    for v, (f, _) in zip(spec.inputs, fronts):
        body += fr.IRANGE.pack(int(np.floor(v.lo * (1 << f) + 0.5)), int(np.floor(v.hi * (1 << f) + 0.5)),
                               f, len(v.sets))
    for o, sh in zip(spec.outputs, shape_of):
        lo = int(q16(o.lo))
        body += fr.OUTPUT.pack(o.name.encode().ljust(8, b"\0"), lo, int(q16(o.hi)) - lo, len(o.sets), sh)
    for i, (_, ps) in enumerate(fronts):
        for p in ps:
            body += fr.PIECE.pack(i, *p)
    for r in spec.rules:
        body += bytes(r)
    artifact.pad4(body)
    for s in shapes:
        if kind == "exact":
            knots, mus = s
            body += fr.EXACT_SHAPE.pack(len(knots), len(mus))
            body += struct.pack(f"<{len(knots)}I", *knots)
            body += struct.pack(f"<{len(knots) * len(mus)}H", *[m for row in mus for m in row])
        else:
            counts = [len(b) for b in s.bps] + [0] * (3 - len(s.bps))
            body += fr.RULES_SHAPE.pack(len(s.axes), sum(1 << a for a in s.axes), *counts)
            for b in s.bps:
                body += struct.pack(f"<{len(b)}H", *b)
            body += struct.pack(f"<{s.values.size}H", *[int(v) for v in s.values.ravel(order="C")])
        artifact.pad4(body)
    return artifact.frame(fw.RULES_FORMAT_VERSION, spec, len(spec.outputs), len(calib), code, body)


def _no_fire_reason(fis: FIS, name: str) -> str:
    """Where and why no rule fires for output `name` (the firmware would have no centroid)."""
    from .tables import no_output_reason
    axes = [candidate_axis(v, 4, 21 if not v.wrap else 41) / 65536 for v in fis.inputs]
    truth = fis.evaluate_grid(*axes, outputs=[name], fill=False)[..., 0]
    bad = np.argwhere(np.isnan(truth))
    if len(bad):
        return (f"no rule fires for {name} somewhere on the input ranges (the firmware would have no "
                "centroid there): " + no_output_reason(fis, [float(a[k]) for a, k in zip(axes, bad[0])]))
    return (f"no rule fires for {name} somewhere on the input ranges (the firmware would have no "
            "centroid there): fix the sets or add rules")


def fuzzy_bytes(data: bytes, n_inputs: int, n_cal: int) -> int:
    """Bytes of the fuzzy system in a version-2 file: everything but header, input and
    calibration records and the CRC."""
    return len(data) - fw.HEADER.size - n_inputs * fw.INPUT.size - n_cal * fw.CALIB.size - fw.CRC.size


def compile_kind(spec: Spec, kind: str, calib: list, tol: float = 0.005, max_bytes: int | None = None,
                 margin: float = 0.6, progress=None) -> tuple[bytes, dict]:
    """(artifact bytes, compile details) of kind rules or exact. A rules table meets
    tol * margin at the reachable clip vectors it was fitted to; fresh inputs give clip
    vectors between those, with up to ~1.5x the error (measured: bench/results/lut.json),
    hence the margin."""
    why = spec_refusal(spec, kind) or refuse_reason(kind, spec.defuzzifier)
    if why:
        raise ValueError(why)
    if kind == "rules" and any(len(o.sets) > 3 for o in spec.outputs):
        raise ValueError("the rules kind tabulates the defuzzifier with one axis per output set and "
                         "supports at most 3 sets per output; use --kind exact or surface")
    shape_of, first = shapes_of(spec)
    fis = FIS.from_spec(spec)
    info = {"shapes": len(first), "shape_of": {o.name: s for o, s in zip(spec.outputs, shape_of)}}
    if progress:
        progress(f"{kind}: where the rules fire (random points and the vertex grid)" if kind == "exact"
                 else f"{kind}: clip levels the rules reach (random points and the vertex grid)")
    if kind == "exact" and fis.fast:
        # the clip levels would only be checked for points where no rule fires
        j = unfired_output(fis)
        if j is not None:
            raise ValueError(_no_fire_reason(fis, spec.outputs[j].name))
    else:
        clips = reachable_clips(fis)
        for o, c in zip(spec.outputs, clips):
            if (c.max(axis=1) <= 0).any():
                raise ValueError(_no_fire_reason(fis, o.name))
    if kind == "exact":
        shapes = [exact_knots(spec.outputs[j]) for j in first]
        info["knots"] = [len(k) for k, _ in shapes]
    else:
        shapes = []
        budget = None
        if max_bytes is not None:
            # the budget is for the whole fuzzy system: what the front end leaves, per shape
            front = fuzzy_bytes(pack(spec, kind, calib, [], shape_of), len(spec.inputs), len(calib))
            budget = (max_bytes - front) // len(first)
            if budget < shape_bytes([2, 2, 2]):
                raise ValueError(f"--max-bytes {max_bytes} leaves {max_bytes - front} bytes for "
                                 f"{len(first)} tables after the rule base's {front}")
            margin = 0.0          # least error within the budget
        for s, j in enumerate(first):
            members = [k for k, sh in enumerate(shape_of) if sh == s]
            c = unique_rows(np.concatenate([clips[k] for k in members]))
            kinks = {m for row in exact_knots(spec.outputs[j])[1] for m in row if 0 < m < 32768}
            if progress:
                progress(f"rules: table for shape {s} ({', '.join(spec.outputs[k].name for k in members)}) "
                         f"over {len(c)} reachable clip vectors")
            shapes.append(ShapeTable(fis, j, c, kinks, spec.defuzzifier).build(tol * margin, budget))
        info["tables"] = [{"outputs": [spec.outputs[k].name for k, sh in enumerate(shape_of) if sh == s],
                           "axes": [spec.outputs[first[s]].sets[a].label for a in t.axes],
                           "breakpoints": [len(b) for b in t.bps], "bytes": t.nbytes,
                           "max_err_reachable": float(t.err.max()), "points": int(t.pts.shape[0])}
                          for s, t in enumerate(shapes)]
    data = pack(spec, kind, calib, shapes, shape_of)
    info["fuzzy_bytes"] = fuzzy_bytes(data, len(spec.inputs), len(calib))
    return data, info
