"""C for the rules / exact kinds: the artifact's rule base as arrays and a gains function
that computes, bit for bit, what firmware_py.fuzzy_rules.RuleArtifact.gains() returns.

C99, int64 arithmetic, no division of negative numbers except through fl_div (floor, as
Python's //); right shifts of negative values assume an arithmetic shift (gcc, clang)."""
from __future__ import annotations

from firmware_py import fuzzy_rules as fr
from .cgen import array as _array




_CODE = r"""
/* floor(a / b) for b > 0 (Python's //) */
static inline int64_t P_fl_div(int64_t a, int64_t b) {
    int64_t q = a / b;
    return (a % b != 0 && a < 0) ? q - 1 : q;
}
/* a / b rounded to nearest, b > 0 (fuzzy_rules._rdiv) */
static inline int64_t P_rdiv(int64_t a, int64_t b) { return P_fl_div(2 * a + b, 2 * b); }

static inline int64_t P_mf(int64_t x, const int32_t *v) {
    int64_t a = v[0], b = v[1], c = v[2], d = v[3];
    if (b <= x && x <= c) return 65536;
    if (a < x && x < b) return (((x - a) << 16) + ((b - a) >> 1)) / (b - a);
    if (c < x && x < d) return (((d - x) << 16) + ((d - c) >> 1)) / (d - c);
    return 0;
}

#if P_KIND == 2
/* normalised centroid, Q20 of the range (fuzzy_rules.RuleArtifact._exact) */
static inline int64_t P_defuzz(int k, const int64_t *c) {
    int sh = P_out_shape[k];
    int nk = P_shape_nknots[sh], ns = P_shape_nsets[sh];
    const uint32_t *kn = P_knots + P_shape_knot_off[sh];
    const uint16_t *mu = P_mu + P_shape_mu_off[sh];
    int64_t a2 = 0, m6 = 0;
    for (int i = 0; i + 1 < nk; i++) {
        int64_t lc[P_MAX_SETS], lml[P_MAX_SETS], lmr[P_MAX_SETS], xs[P_MAX_SETS * P_MAX_SETS];
        int nl = 0, nx = 0;
        for (int s = 0; s < ns; s++) {
            int64_t ml = (int64_t)mu[s * nk + i] << 1, mr = (int64_t)mu[s * nk + i + 1] << 1;
            if ((ml || mr) && c[s]) { lc[nl] = c[s]; lml[nl] = ml; lmr[nl] = mr; nl++; }
        }
        if (!nl) continue;
        int64_t xl = kn[i], xr = kn[i + 1], w = xr - xl;
        for (int p = 0; p < nl; p++) {
            int64_t ml = lml[p], mr = lmr[p];
            if (ml == mr) continue;
            int64_t lo = ml < mr ? ml : mr, hi = ml < mr ? mr : ml;
            for (int q = 0; q < nl; q++) {
                int64_t lv = lc[q];
                if (lo < lv && lv < hi)
                    xs[nx++] = mr > ml ? xl + P_rdiv((lv - ml) * w, mr - ml) : xl + P_rdiv((ml - lv) * w, ml - mr);
            }
        }
        int64_t fl = 0, fr = 0;
        for (int p = 0; p < nl; p++) {
            int64_t g = lc[p] < lml[p] ? lc[p] : lml[p];
            if (g > fl) fl = g;
            g = lc[p] < lmr[p] ? lc[p] : lmr[p];
            if (g > fr) fr = g;
        }
        for (int p = 1; p < nx; p++)            /* insertion sort: a handful of points */
            for (int q = p; q > 0 && xs[q - 1] > xs[q]; q--) { int64_t t = xs[q]; xs[q] = xs[q - 1]; xs[q - 1] = t; }
        int64_t px = xl, pf = fl;
        for (int p = 0; p < nx; p++) {
            int64_t x = xs[p];
            if (x <= px || x >= xr) continue;
            int64_t f = 0;
            for (int q = 0; q < nl; q++) {
                int64_t m = lml[q] + P_rdiv((lmr[q] - lml[q]) * (x - xl), w);
                int64_t g = lc[q] < m ? lc[q] : m;
                if (g > f) f = g;
            }
            int64_t dx = x - px;
            a2 += dx * (pf + f);
            m6 += dx * (pf * (2 * px + x) + f * (px + 2 * x));
            px = x; pf = f;
        }
        int64_t dx = xr - px;
        a2 += dx * (pf + fr);
        m6 += dx * (pf * (2 * px + xr) + fr * (px + 2 * xr));
    }
    if (a2 <= 0) return 0;
    return P_rdiv(m6, 3 * a2);
}
#else
/* one axis of the clip-space table at a time, last axis first (lut.Table._blend) */
static inline int64_t P_blend(int sh, int64_t base, int k, const int64_t *ts, const int64_t *stride) {
    if (k == P_shape_naxes[sh]) return (int64_t)P_vals[P_shape_val_off[sh] + base];
    int64_t lo = P_blend(sh, base, k + 1, ts, stride);
    int64_t hi = ts[k] ? P_blend(sh, base + stride[k], k + 1, ts, stride) : lo;
    return lo + (((hi - lo) * ts[k] + (1 << 15)) >> 16);
}
/* normalised centroid, Q20 of the range, from the Q16 table (lut.Table.lookup) */
static inline int64_t P_defuzz(int k, const int64_t *c) {
    int sh = P_out_shape[k], na = P_shape_naxes[sh];
    int64_t ts[3], stride[3], base = 0, s = 1;
    for (int a = na - 1; a >= 0; a--) { stride[a] = s; s *= P_shape_count[sh][a]; }
    for (int a = 0; a < na; a++) {
        const uint16_t *b = P_bps + P_shape_bp_off[sh][a];
        int n1 = P_shape_count[sh][a] - 1;
        int64_t v = c[P_shape_axis[sh][a]];
        if (v <= (int64_t)b[0] << 1) { ts[a] = 0; continue; }
        if (v >= (int64_t)b[n1] << 1) { base += (n1 - 1) * stride[a]; ts[a] = 1 << 16; continue; }
        int i = 0;
        while (i + 1 < n1 && ((int64_t)b[i + 1] << 1) <= v) i++;
        int64_t lo = (int64_t)b[i] << 1, w = ((int64_t)b[i + 1] << 1) - lo;
        base += i * stride[a];
        ts[a] = (((v - lo) << 16) + (w >> 1)) / w;
    }
    return P_blend(sh, base, 0, ts, stride) << (P_X_BITS - 16);
}
#endif

/* (kx, ky, kth, kd) in Q16 at the error (Q16 m, m, rad): RuleArtifact.gains() */
static inline void P_gains(int32_t ex, int32_t ey, int32_t eth, int32_t out[4]) {
    int64_t x[3] = {ex, ey, eth};
    int64_t mu[3][P_MAX_SETS] = {{0}};
    for (int i = 0; i < 3; i++) {
        if (P_in_mag[i] && x[i] < 0) x[i] = -x[i];
        int64_t v = x[i] * ((int64_t)1 << P_in_shift[i]);
        if (v < P_in_lo[i]) v = P_in_lo[i];
        else if (v > P_in_hi[i]) v = P_in_hi[i];
        x[i] = v;
    }
    for (int p = 0; p < P_N_PIECES; p++) {
        int64_t m = P_mf(x[P_piece_in[p]], P_piece_v[p]);
        if (m > mu[P_piece_in[p]][P_piece_set[p]]) mu[P_piece_in[p]][P_piece_set[p]] = m;
    }
    int64_t clip[4][P_MAX_SETS] = {{0}};
    for (int r = 0; r < P_N_RULES; r++) {
        const uint8_t *q = P_rules[r];
        int64_t f = mu[0][q[0]];
        if (mu[1][q[1]] < f) f = mu[1][q[1]];
        if (mu[2][q[2]] < f) f = mu[2][q[2]];
        for (int j = 0; j < 4; j++)
            if (f > clip[j][q[3 + j]]) clip[j][q[3 + j]] = f;
    }
    for (int k = 0; k < 4; k++)
        out[k] = (int32_t)(P_out_lo[k] + ((P_defuzz(k, clip[k]) * P_out_span[k] + (1 << (P_X_BITS - 1))) >> P_X_BITS));
}
"""


def rules_c(art, p: str) -> list:
    """Lines of C: the rule base, the shapes and `<p>_gains()` for a rules/exact artifact."""
    P = p
    max_sets = max([r[3] for r in art.ranges] + [o[3] for o in art.outputs])
    pieces = [(i,) + pc for i, ps in enumerate(art.pieces) for pc in ps]
    L = [f"/* {art.kind} kind: rule-level integer inference (firmware_py/fuzzy_rules.py) */",
         f"#define {P}_KIND {art.kind_code}", f"#define {P}_X_BITS {fr.X_BITS}",
         f"#define {P}_MAX_SETS {max_sets}", f"#define {P}_N_PIECES {len(pieces)}",
         f"#define {P}_N_RULES {len(art.rules)}"]
    L += _array("int64_t", f"{P}_in_lo", [r[0] for r in art.ranges])
    L += _array("int64_t", f"{P}_in_hi", [r[1] for r in art.ranges])
    L += _array("uint8_t", f"{P}_in_shift", [r[2] - 16 for r in art.ranges])
    L += _array("uint8_t", f"{P}_in_mag", [1 if f & 1 else 0 for f in art.input_flags])
    L += _array("uint8_t", f"{P}_piece_in", [pc[0] for pc in pieces])
    L += _array("uint8_t", f"{P}_piece_set", [pc[1] for pc in pieces])
    L.append(f"static const int32_t {P}_piece_v[{len(pieces)}][4] = {{")
    L += [f"    {{{pc[2]}, {pc[3]}, {pc[4]}, {pc[5]}}}," for pc in pieces] + ["};"]
    w = len(art.rules[0])
    L.append(f"static const uint8_t {P}_rules[{len(art.rules)}][{w}] = {{")
    L += ["    {" + ", ".join(map(str, r)) + "}," for r in art.rules] + ["};"]
    L += _array("int64_t", f"{P}_out_lo", [o[1] for o in art.outputs])
    L += _array("int64_t", f"{P}_out_span", [o[2] for o in art.outputs])
    L += _array("uint8_t", f"{P}_out_shape", [o[4] for o in art.outputs])
    if art.kind == "exact":
        knots, mus, koff, moff, nk, ns = [], [], [], [], [], []
        for kn, intervals in art.shapes:
            n = len(kn)
            sets = 1 + max(s for *_, act in intervals for s, _, _ in act)
            rows = [[0] * n for _ in range(sets)]
            for xl, _, _, act in intervals:
                i = kn.index(xl)
                for s, ml, mr in act:
                    rows[s][i], rows[s][i + 1] = ml >> 1, mr >> 1
            koff.append(len(knots))
            moff.append(len(mus))
            knots += list(kn)
            mus += [v for r in rows for v in r]
            nk.append(n)
            ns.append(sets)
        L += _array("uint32_t", f"{P}_knots", knots) + _array("uint16_t", f"{P}_mu", mus)
        L += _array("uint16_t", f"{P}_shape_knot_off", koff) + _array("uint16_t", f"{P}_shape_mu_off", moff)
        L += _array("uint16_t", f"{P}_shape_nknots", nk) + _array("uint8_t", f"{P}_shape_nsets", ns)
    else:
        bps, vals, boff, voff = [], [], [], []
        for t in art.shapes:
            row = []
            for b in t.bps:
                row.append(len(bps))
                bps += [v >> 1 for v in b]
            boff.append(row + [0] * (3 - len(row)))
            voff.append(len(vals))
            vals += list(t.values)
        L += _array("uint16_t", f"{P}_bps", bps) + _array("uint16_t", f"{P}_vals", vals)
        L += _array("uint32_t", f"{P}_shape_val_off", voff)
        L += _array("uint8_t", f"{P}_shape_naxes", [len(t.axes) for t in art.shapes])
        for name, rows in (("axis", [list(t.axes) for t in art.shapes]),
                           ("count", [[len(b) for b in t.bps] for t in art.shapes]), ("bp_off", boff)):
            L.append(f"static const uint16_t {P}_shape_{name}[{len(art.shapes)}][3] = {{")
            L += ["    {" + ", ".join(map(str, (r + [0, 0, 0])[:3])) + "}," for r in rows] + ["};"]
    L += _CODE.replace("P_", f"{P}_").splitlines()
    return L
