/* Rule-level inference (firmware_py/fuzzy_rules.py), the same integers. */
#include "fuzzy_rules.h"

#include <string.h>

#include "fx.h"
#include "lut_table.h"

#define KIND_RULES 1u
#define KIND_EXACT 2u
#define X_BITS 20
#define MAX_KNOTS 1024u
#define MAX_TABLE_POINTS 256u
#define PIECE_SIZE 20u

static const char OUT_NAMES[4][8] = {"kx", "ky", "kth", "kd"};

/* (n 2**16 + w // 2) // w for 0 <= n < w: in two base-2**8 steps of 32-bit division when
 * w <= 2**24 (each partial remainder < w), else in 64 bits */
static int32_t slope_q16(uint32_t n, uint32_t w)
{
    uint32_t h = w >> 1, t, q;
    if (w > (1u << 24))
        return (int32_t)((((uint64_t)n << 16) + h) / w);
    t = (n << 8) + (h >> 8);
    q = t / w;
    t = ((t - q * w) << 8) + (h & 0xffu);
    return (int32_t)((q << 8) + t / w);
}

/* _membership: the Q16 membership of x in the trapezoid (a, b, c, d) */
static int32_t membership(int32_t x, int32_t a, int32_t b, int32_t c, int32_t d)
{
    if (b <= x && x <= c)
        return 65536;
    if (a < x && x < b)
        return slope_q16((uint32_t)x - (uint32_t)a, (uint32_t)b - (uint32_t)a);
    if (c < x && x < d)
        return slope_q16((uint32_t)d - (uint32_t)x, (uint32_t)d - (uint32_t)c);
    return 0;
}

/* _rdiv: num / den rounded to nearest (den > 0), Python's floor */
static int64_t rdiv(int64_t num, int64_t den)
{
    return fx_floordiv(2 * num + den, 2 * den);
}

static uint32_t align4(uint32_t off)
{
    return off + (4u - off % 4u) % 4u;
}

int fuzzy_rules_load_body(fw_artifact_t *art, const uint8_t *data, uint32_t off,
                          uint32_t end, uint32_t kind)
{
    uint32_t k, i, n_pieces, n_rules, n_shapes;
    const uint8_t *p;
    if (kind != KIND_RULES && kind != KIND_EXACT)
        return TE_KIND;
    if (!(FW_KINDS & (kind == KIND_EXACT ? FW_KINDS_EXACT : FW_KINDS_RULES)))
        return TE_CAPACITY;
    if (off + 16u > end)
        return TE_RULE_BASE;
    p = data + off;
    n_pieces = rd_u16(p);
    n_rules = rd_u16(p + 2);
    n_shapes = p[4];
    off += 16u;
    for (k = 0; k < 3; k++)
        art->n_sets[k] = p[5 + k];
    if (art->n_sets[0] < 1 || art->n_sets[1] < 1 || art->n_sets[2] < 1 || n_rules < 1
        || n_shapes < 1)
        return TE_RULE_BASE;
    for (k = 0; k < 3; k++) {
        int64_t lo, hi;
        uint32_t fr, ns;
        if (off + 12u > end)
            return TE_RANGES;
        lo = rd_i32(data + off);
        hi = rd_i32(data + off + 4);
        fr = data[off + 8];
        ns = data[off + 9];
        if (!(lo < hi) || fr < 16 || fr > 24 || ns != art->n_sets[k])
            return TE_RANGES;
        art->in_lo[k] = (int32_t)lo;
        art->in_hi[k] = (int32_t)hi;
        art->in_sh[k] = (uint8_t)(fr - 16u);
        off += 12u;
    }
    for (k = 0; k < 4; k++) {
        int64_t lo, span;
        uint32_t ns, shape;
        if (off + 24u > end)
            return TE_OUTPUTS;
        if (!lut_table_name_ok(data + off, 8))
            return TE_NAME;
        lo = rd_i32(data + off + 8);
        span = rd_i32(data + off + 12);
        ns = data[off + 16];
        shape = data[off + 17];
        if (span <= 0 || ns < 1 || shape >= n_shapes)
            return TE_OUTPUTS;
        art->out_lo[k] = (int32_t)lo;
        art->out_span[k] = (int32_t)span;
        art->out_sets[k] = (uint8_t)ns;
        art->out_shape[k] = (uint8_t)shape;
        off += 24u;
    }
    for (k = 0; k < 4; k++)
        if (memcmp(data + off - 24u * (4u - k), OUT_NAMES[k], 8) != 0)
            return TE_OUTPUTS;
    art->piece_off = off;
    art->n_pieces = (uint16_t)n_pieces;
    for (k = 0; k < n_pieces; k++) {
        uint32_t in, s;
        int64_t a, b, c, d;
        if (off + PIECE_SIZE > end)
            return TE_PIECES;
        in = data[off];
        s = data[off + 1];
        a = rd_i32(data + off + 4);
        b = rd_i32(data + off + 8);
        c = rd_i32(data + off + 12);
        d = rd_i32(data + off + 16);
        if (in >= 3 || s >= art->n_sets[in] || !(a <= b && b <= c && c <= d && a < d))
            return TE_PIECES;
        off += PIECE_SIZE;
    }
    if ((uint64_t)off + (uint64_t)n_rules * 7u > end)
        return TE_RULES;
    art->rule_off = off;
    art->n_rules = (uint16_t)n_rules;
    for (k = 0; k < n_rules; k++) {
        for (i = 0; i < 7; i++) {
            uint32_t n = i < 3 ? art->n_sets[i] : art->out_sets[i - 3];
            if (data[off + i] >= n)
                return TE_RULES;
        }
        off += 7u;
    }
    /* the rules as the full grid of antecedents, each input's set at a fixed stride in the
     * list (lut-gen writes them so): the inference then visits only the rules whose
     * antecedents all hold, found by index */
    art->rules_grid = n_rules == art->n_sets[0] * art->n_sets[1] * art->n_sets[2]
        && n_rules <= 255u;
    for (i = 0; i < 3; i++) {
        art->rule_stride[i] = 0;
        for (k = 0; k < n_rules; k++)
            if (data[art->rule_off + 7u * k + i] == 1) {
                art->rule_stride[i] = (uint8_t)k;
                break;
            }
    }
    for (k = 0; k < n_rules && art->rules_grid; k++) {
        const uint8_t *q = data + art->rule_off + 7u * k;
        if ((uint32_t)q[0] * art->rule_stride[0] + (uint32_t)q[1] * art->rule_stride[1]
            + (uint32_t)q[2] * art->rule_stride[2] != k)
            art->rules_grid = 0;
    }
    off = align4(off);
    if (n_shapes > FW_MAX_SHAPES)
        return TE_CAPACITY;
    art->n_shapes = (uint8_t)n_shapes;
    for (k = 0; k < n_shapes; k++) {
        if ((FW_KINDS & FW_KINDS_EXACT) && kind == KIND_EXACT) {
            fw_exact_shape_t *sh = &art->u.xshape[k];
            uint32_t nk, ns;
            if (off + 4u > end)
                return TE_SHAPES;
            nk = rd_u16(data + off);
            ns = data[off + 2];
            off += 4u;
            if (nk < 2 || nk > MAX_KNOTS || ns < 1)
                return TE_SHAPES;
            if (off + 4u * nk > end)
                return TE_SHAPES;
            sh->knot_off = off;
            off += 4u * nk;
            if (off + 2u * nk * ns > end)
                return TE_SHAPES;
            sh->mu_off = off;
            off = align4(off + 2u * nk * ns);
            if (rd_u32(data + sh->knot_off) != 0
                || rd_u32(data + sh->knot_off + 4u * (nk - 1u)) != (1u << X_BITS))
                return TE_SHAPES;
            for (i = 1; i < nk; i++)
                if (rd_u32(data + sh->knot_off + 4u * i) <= rd_u32(data + sh->knot_off + 4u * (i - 1u)))
                    return TE_SHAPES;
            for (i = 0; i < nk * ns; i++)
                if (rd_u16(data + sh->mu_off + 2u * i) > (1u << 15))
                    return TE_SHAPES;
            sh->n_knots = (uint16_t)nk;
            sh->n_sets = (uint8_t)ns;
        } else {
            fw_table_t *t = &art->u.rshape[k];
            uint32_t na, mask, a, n_bits = 0, nv = 1, s = 1;
            if (off + 8u > end)
                return TE_SHAPES;
            na = data[off];
            mask = data[off + 1];
            memset(t, 0, sizeof *t);
            for (a = 0; a < 8; a++)
                if (mask >> a & 1u) {
                    if (n_bits < 3)
                        t->axes[n_bits] = (uint8_t)a;
                    n_bits++;
                }
            if (na < 1 || na > 3 || n_bits != na)
                return TE_SHAPES;
            for (a = 0; a < na; a++) {
                uint32_t c = rd_u16(data + off + 2u + 2u * a);
                if (c < 2 || c > MAX_TABLE_POINTS)
                    return TE_SHAPES;
                t->count[a] = (uint16_t)c;
            }
            off += 8u;
            t->n_axes = (uint8_t)na;
            t->u16 = 1;
            for (a = 0; a < na; a++) {
                uint32_t c = t->count[a];
                if (off + 2u * c > end)
                    return TE_SHAPES;
                for (i = 1; i < c; i++)
                    if (rd_u16(data + off + 2u * i) <= rd_u16(data + off + 2u * (i - 1u)))
                        return TE_SHAPES;
                if (rd_u16(data + off + 2u * (c - 1u)) > (1u << 15))
                    return TE_SHAPES;
                t->bp_off[a] = off;
                off += 2u * c;
                nv *= c;
            }
            if (off + 2u * nv > end)
                return TE_SHAPES;
            t->val_off = off;
            off = align4(off + 2u * nv);
            for (a = na; a-- > 0;) {
                t->stride[a] = s;
                s *= t->count[a];
            }
        }
    }
    if (off != end)
        return TE_SIZE;
    for (k = 0; k < 4; k++) {
        uint32_t ns = art->out_sets[k], sh = art->out_shape[k];
        if (kind == KIND_EXACT && art->u.xshape[sh].n_sets != ns)
            return TE_SHAPES;
        if (kind == KIND_RULES && 1u + art->u.rshape[sh].axes[art->u.rshape[sh].n_axes - 1] > ns)
            return TE_SHAPES;
    }
    for (k = 0; k < 3; k++)
        if (art->n_sets[k] > FW_MAX_SETS)
            return TE_CAPACITY;
    for (k = 0; k < 4; k++)
        if (art->out_sets[k] > FW_MAX_SETS)
            return TE_CAPACITY;
    art->kind = kind == KIND_EXACT ? FW_KIND_EXACT : FW_KIND_RULES;
    return TE_NONE;
}

/* --- inference ------------------------------------------------------------------------ */

/* _exact: the normalised centroid (Q20 of the output range) of max_j min(c_j, mu_j(u)) */
static int64_t exact_centroid(const fw_artifact_t *art, const fw_exact_shape_t *sh,
                              const int32_t *c)
{
    const uint8_t *knots = art->data + sh->knot_off, *mu = art->data + sh->mu_off;
    uint32_t nk = sh->n_knots, ns = sh->n_sets, i, s, t;
    int64_t a2 = 0, m6 = 0;
#define ML(s) ((int64_t)rd_u16(mu + 2u * ((s) * nk + i)) << 1)
#define MR(s) ((int64_t)rd_u16(mu + 2u * ((s) * nk + i + 1u)) << 1)
    for (i = 0; i + 1u < nk; i++) {
        int64_t xl = rd_u32(knots + 4u * i), xr = rd_u32(knots + 4u * (i + 1u));
        int64_t w = xr - xl, fl = 0, fr = 0, px, pf, dx;
        int live = 0;
        /* the sets nonzero on this interval and clipped above zero ("live") */
        for (s = 0; s < ns; s++) {
            int64_t ml = ML(s), mr = MR(s), g;
            if ((ml == 0 && mr == 0) || c[s] == 0)
                continue;
            live = 1;
            g = c[s] < ml ? c[s] : ml;
            if (g > fl)
                fl = g;
            g = c[s] < mr ? c[s] : mr;
            if (g > fr)
                fr = g;
        }
        if (!live)
            continue;
        px = xl;
        pf = fl;
        /* the interior kinks in rising order (firmware_py sorts them and skips those not
         * beyond the last; here the next one is searched each time: no array) */
        for (;;) {
            int64_t x = xr, f = 0;
            int found = 0;
            for (s = 0; s < ns; s++) {
                int64_t ml = ML(s), mr = MR(s), lo_m, hi_m;
                if ((ml == 0 && mr == 0) || c[s] == 0 || ml == mr)
                    continue;
                lo_m = ml < mr ? ml : mr;
                hi_m = ml < mr ? mr : ml;
                for (t = 0; t < ns; t++) {
                    int64_t lv = c[t], k;
                    if ((ML(t) == 0 && MR(t) == 0) || lv == 0)
                        continue;
                    if (!(lo_m < lv && lv < hi_m))
                        continue;
                    k = mr > ml ? xl + rdiv((lv - ml) * w, mr - ml)
                                : xl + rdiv((ml - lv) * w, ml - mr);
                    if (k > px && k < x) {
                        x = k;
                        found = 1;
                    }
                }
            }
            if (!found)
                break;
            for (s = 0; s < ns; s++) {
                int64_t ml = ML(s), mr = MR(s), m, g;
                if ((ml == 0 && mr == 0) || c[s] == 0)
                    continue;
                m = ml + rdiv((mr - ml) * (x - xl), w);
                g = c[s] < m ? c[s] : m;
                if (g > f)
                    f = g;
            }
            dx = x - px;
            a2 += dx * (pf + f);
            m6 += dx * (pf * (2 * px + x) + f * (px + 2 * x));
            px = x;
            pf = f;
        }
        dx = xr - px;
        a2 += dx * (pf + fr);
        m6 += dx * (pf * (2 * px + xr) + fr * (px + 2 * xr));
    }
#undef ML
#undef MR
    if (a2 <= 0)
        return 0;
    return rdiv(m6, 3 * a2);
}

/* a firing rule raises its four consequents' clip levels to f (written out: the loop over
 * the outputs cost about 12 instructions an output on the M4, this about 5) */
static inline void clip_max(int32_t clip[4][FW_MAX_SETS], const uint8_t *q, int32_t f)
{
    int32_t *c0 = &clip[0][q[3]], *c1 = &clip[1][q[4]], *c2 = &clip[2][q[5]],
            *c3 = &clip[3][q[6]];
    if (f > *c0)
        *c0 = f;
    if (f > *c1)
        *c1 = f;
    if (f > *c2)
        *c2 = f;
    if (f > *c3)
        *c3 = f;
}

void fuzzy_rules_gains(const fw_artifact_t *art, const int64_t x[3], int64_t g[4])
{
    /* memberships and clip levels are Q16 in 0..1: int32 (the stack of a small core) */
    int32_t mu[3][FW_MAX_SETS], clip[4][FW_MAX_SETS], xin[3];
    const uint8_t *d = art->data;
    uint32_t k, r;
    for (k = 0; k < 3; k++) {
        /* the input in its vertex units, clamped to its range (int32 from there on) */
        int64_t v = fx_shl(x[k], art->in_sh[k]);
        xin[k] = (int32_t)(v < art->in_lo[k] ? art->in_lo[k] : v > art->in_hi[k] ? art->in_hi[k] : v);
    }
    /* whole arrays of a size known here, the loops unrolled into stores in line: memset
     * was a call each (126 instructions a tick on the M4 for the paper's 5 sets) */
#pragma GCC unroll 16
    for (k = 0; k < 3; k++)
#pragma GCC unroll 16
        for (r = 0; r < FW_MAX_SETS; r++)
            mu[k][r] = 0;
#pragma GCC unroll 16
    for (k = 0; k < 4; k++)
#pragma GCC unroll 16
        for (r = 0; r < FW_MAX_SETS; r++)
            clip[k][r] = 0;
    /* memberships: per input, the largest of its sets' pieces at the clamped input */
    for (k = 0; k < art->n_pieces; k++) {
        const uint8_t *p = d + art->piece_off + k * PIECE_SIZE;
        uint32_t in = p[0], s = p[1];
        int32_t v = xin[in], a, b, c, e, m;
        a = (int32_t)rd_i32(p + 4);
        b = (int32_t)rd_i32(p + 8);
        c = (int32_t)rd_i32(p + 12);
        e = (int32_t)rd_i32(p + 16);
        if ((a < v && v < e) || (b <= v && v <= c)) {
            m = membership(v, a, b, c, e);
            if (m > mu[in][s])
                mu[in][s] = m;
        }
    }
    /* clips: per output set, the largest firing strength of the rules that conclude it
     * (every rule in turn: max does not depend on the order firmware_py visits them in) */
    if (art->rules_grid) {
        uint32_t s0, s1, s2, n1 = art->n_sets[1], n2 = art->n_sets[2];
        uint32_t t0 = art->rule_stride[0], t1 = art->rule_stride[1], t2 = art->rule_stride[2];
        for (s0 = 0; s0 < art->n_sets[0]; s0++) {
            int32_t u0 = mu[0][s0];
            if (u0 == 0)
                continue;
            for (s1 = 0; s1 < n1; s1++) {
                int32_t u01 = mu[1][s1] < u0 ? mu[1][s1] : u0;
                if (u01 == 0)
                    continue;
                for (s2 = 0; s2 < n2; s2++) {
                    int32_t f = mu[2][s2] < u01 ? mu[2][s2] : u01;
                    const uint8_t *q = d + art->rule_off + 7u * (s0 * t0 + s1 * t1 + s2 * t2);
                    if (f == 0)
                        continue;
                    clip_max(clip, q, f);
                }
            }
        }
    } else {
        for (r = 0; r < art->n_rules; r++) {
            const uint8_t *q = d + art->rule_off + 7u * r;
            int32_t f = mu[0][q[0]], u;
            if (f == 0)
                continue;
            u = mu[1][q[1]];
            f = u < f ? u : f;
            u = mu[2][q[2]];
            f = u < f ? u : f;
            if (f == 0)
                continue;
            clip_max(clip, q, f);
        }
    }
    for (k = 0; k < 4; k++) {
        uint32_t sh = art->out_shape[k];
        int64_t z = (FW_KINDS & FW_KINDS_EXACT) && art->kind == FW_KIND_EXACT
            ? exact_centroid(art, &art->u.xshape[sh], clip[k])
            : lut_table_lookup_u16(&art->u.rshape[sh], d, clip[k]) << (X_BITS - 16);
        g[k] = art->out_lo[k] + fx_asr(z * art->out_span[k] + (INT64_C(1) << (X_BITS - 1)),
                                       X_BITS);
    }
}
