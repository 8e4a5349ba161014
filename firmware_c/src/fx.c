/* Fixed-point primitives (firmware_py/fx.py); fx.h says how Python's integer semantics
 * are kept. */
#include "fx.h"

int64_t fx_div_round(int64_t a, int64_t b)
{
    if (b < 0) {
        a = -a;
        b = -b;
    }
    /* both floor divisions of non-negative numbers: C's / is the same there (in 32 bits
     * when they fit: no 64-bit library division on a 32-bit core) */
    if (a >= 0) {
        if (a < (INT64_C(1) << 29) && b < (INT64_C(1) << 29))
            return (int32_t)((uint32_t)(2 * a + b) / (uint32_t)(2 * b));
        return (2 * a + b) / (2 * b);
    }
    if (-a < (INT64_C(1) << 29) && b < (INT64_C(1) << 29))
        return -(int32_t)((uint32_t)(-2 * a + b) / (uint32_t)(2 * b));
    return -((-2 * a + b) / (2 * b));
}

/* --- signed 128-bit intermediates (two's complement hi:lo) ----------------------------- */

typedef struct {
    int64_t hi;
    uint64_t lo;
} s128;

static uint64_t umag(int64_t v)
{
    return v >= 0 ? (uint64_t)v : (uint64_t)(-(v + 1)) + 1u;
}

/* the full unsigned product of a and b */
static void umul64(uint64_t a, uint64_t b, uint64_t *hi, uint64_t *lo)
{
    uint64_t a0 = a & FX_MASK32, a1 = a >> 32, b0 = b & FX_MASK32, b1 = b >> 32;
    uint64_t p00 = a0 * b0, p01 = a0 * b1, p10 = a1 * b0, p11 = a1 * b1;
    uint64_t mid = (p00 >> 32) + (p01 & FX_MASK32) + (p10 & FX_MASK32);
    *lo = (p00 & FX_MASK32) | (mid << 32);
    *hi = p11 + (p01 >> 32) + (p10 >> 32) + (mid >> 32);
}

static s128 s128_neg(uint64_t hi, uint64_t lo)
{
    s128 r;
    uint64_t nlo = ~lo + 1u;
    uint64_t nhi = ~hi + (nlo == 0 ? 1u : 0u);
    r.hi = (int64_t)nhi;
    r.lo = nlo;
    return r;
}

static s128 s128_mul(int64_t a, int64_t b)
{
    uint64_t hi, lo;
    s128 r;
    umul64(umag(a), umag(b), &hi, &lo);
    if ((a < 0) != (b < 0))
        return s128_neg(hi, lo);
    r.hi = (int64_t)hi;
    r.lo = lo;
    return r;
}

static s128 s128_add(s128 a, s128 b)
{
    s128 r;
    r.lo = a.lo + b.lo;
    r.hi = (int64_t)((uint64_t)a.hi + (uint64_t)b.hi + (r.lo < a.lo ? 1u : 0u));
    return r;
}

static s128 s128_of(int64_t v)
{
    s128 r;
    r.hi = v < 0 ? -1 : 0;
    r.lo = (uint64_t)v;
    return r;
}

/* floor(x / 2**n), 1 <= n <= 63, the low 64 bits */
static int64_t s128_asr(s128 x, unsigned n)
{
    return (int64_t)((x.lo >> n) | ((uint64_t)x.hi << (64 - n)));
}

/* a count times a calibration factor (v, w, the odometry): |a| < 2**16, |b| < 2**46 */
#define SMALL16(v) ((v) < 65536 && (v) > -65536)
#define BELOW46(v) ((v) < (INT64_C(1) << 46) && (v) > -(INT64_C(1) << 46))

/* the product of two values that fit int32: one 32x32->64 multiply on a 32-bit core */
#define MUL32(a, b) ((int64_t)(int32_t)(a) * (int32_t)(b))

int64_t fx_mulsr_wide(int64_t a, int64_t b, unsigned n)
{
    if ((SMALL16(a) && BELOW46(b)) || (SMALL16(b) && BELOW46(a)))   /* |a * b| < 2**62 */
        return fx_asr(a * b + (INT64_C(1) << (n - 1)), n);
    return s128_asr(s128_add(s128_mul(a, b), s128_of(INT64_C(1) << (n - 1))), n);
}

#define LIM61 (INT64_C(1) << 61)

int64_t fx_mul2sr(int64_t a, int64_t b, int64_t c, int64_t d, unsigned n)
{
    if (FX_FITS32(a) && FX_FITS32(b) && FX_FITS32(c) && FX_FITS32(d)) {
        int64_t p = MUL32(a, b), q = MUL32(c, d);   /* each fits: |.| <= 2**62 */
        if (p < LIM61 && p > -LIM61 && q < LIM61 && q > -LIM61)
            return fx_asr(p + q + (INT64_C(1) << (n - 1)), n);
    }
    return s128_asr(s128_add(s128_add(s128_mul(a, b), s128_mul(c, d)),
                             s128_of(INT64_C(1) << (n - 1))), n);
}

/* q = floor(hi:lo / d) of an unsigned 128-bit value by d > 0 (the low 64 bits of q) */
static uint64_t udiv128(uint64_t hi, uint64_t lo, uint64_t d, uint64_t *rem)
{
    uint64_t q = 0, r = 0;
    int i;
    if (hi < d) {                 /* the quotient fits 64 bits: long division by bits */
        r = hi;
        for (i = 63; i >= 0; i--) {
            uint64_t top = r >> 63;
            r = (r << 1) | ((lo >> i) & 1u);
            q <<= 1;
            if (top || r >= d) {
                r -= d;
                q |= 1u;
            }
        }
    } else {
        q = UINT64_MAX;           /* does not fit: the caller's result is out of range */
    }
    *rem = r;
    return q;
}

/* floor(u / 15625) for 0 <= u < 2**58, by a multiply (Granlund and Montgomery: with
 * m = ceil(2**72 / 15625), floor(u * m / 2**72) is the quotient for every such u): the
 * reference divides by 10**6 = 15625 * 2**6 every tick, a library call on a 32-bit core */
static uint64_t udiv15625(uint64_t u)
{
    uint64_t hi, lo;
    umul64(u, UINT64_C(302231454903657294), &hi, &lo);    /* m, 59 bits */
    return hi >> 8;
}

/* Python's n // (15625 << k), k < 58 */
static int64_t floordiv15625k(int64_t n, unsigned k)
{
    int64_t m = fx_asr(n, k);             /* floor(floor(n / 2**k) / 15625) = n // (15625 2**k) */
    if (m >= 0)
        return (int64_t)udiv15625((uint64_t)m);
    return -(int64_t)udiv15625((uint64_t)(-(m + 1)) + 15625u);   /* -ceil(-m / 15625) */
}

int64_t fx_muldiv(int64_t a, int64_t b, int64_t c, int64_t d)
{
    s128 p;
    uint64_t hi, lo, q, rem;
    int64_t n;
    if (FX_FITS32(a) && FX_FITS32(b) && c < (INT64_C(1) << 61) && c > -(INT64_C(1) << 61)) {
        n = MUL32(a, b) + c;
    } else {
        p = s128_add(s128_mul(a, b), s128_of(c));
        if ((p.hi != 0 || p.lo >> 63) && (p.hi != -1 || !(p.lo >> 63)))
            goto wide;            /* a * b + c needs more than 64 bits */
        n = (int64_t)p.lo;
    }
    if (d == INT64_C(1000000))
        return floordiv15625k(n, 6);
    if (d == INT64_C(2000000))
        return floordiv15625k(n, 7);
    return fx_floordiv(n, d);
wide:
    if (p.hi >= 0) {
        q = udiv128((uint64_t)p.hi, p.lo, (uint64_t)d, &rem);
        return (int64_t)q;
    }
    /* floor of a negative quotient: -ceil(|p| / d) */
    {
        s128 m = s128_neg((uint64_t)p.hi, p.lo);
        hi = (uint64_t)m.hi;
        lo = m.lo;
    }
    q = udiv128(hi, lo, (uint64_t)d, &rem);
    return -(int64_t)q - (rem != 0 ? 1 : 0);
}

/* --- binary angles ------------------------------------------------------------------ */

#define FRAC_BITS 20              /* 32 - fx.SIN_BITS */
#define FRAC_MASK ((UINT32_C(1) << FRAC_BITS) - 1u)
#define FRAC_HALF (INT64_C(1) << (FRAC_BITS - 1))
#define QUARTER 1024              /* table intervals in a quarter circle */

/* the estimate of the entry between two stored ones a, b (gen_tables.py sin_between) */
static inline int32_t sin_between(uint32_t a, uint32_t b, uint32_t k, int8_t res)
{
    uint32_t sum = a + b;
    return (int32_t)((sum >> 1) + (((sum >> FX_SIN_ODD_SHIFT) * k) >> 16)) + res;
}

/* quarter-wave entry 2j (j in 0..512) */
static inline uint32_t sin_even(uint32_t j)
{
#ifdef FX_SIN_SPARSE
    uint32_t k = j >> 1, a = (uint32_t)FX_SIN_KNOT_Q30[k];
    if (!(j & 1u))
        return a;
    return (uint32_t)sin_between(a, (uint32_t)FX_SIN_KNOT_Q30[k + 1u], FX_SIN_MID_K,
                                 FX_SIN_MID_RES[k]);
#else
    return (uint32_t)FX_SIN_EVEN_Q30[j];
#endif
}

/* quarter-wave entries b and b + 1 (b in 0..1023): one of them even, stored, the other odd,
 * rebuilt from the even pair around it (gen_tables.py sin_odd), in 32 bits */
static inline void sin_pair(uint32_t b, int32_t *lo, int32_t *hi)
{
    uint32_t j = b >> 1, e0 = sin_even(j), e1 = sin_even(j + 1u);
    int32_t odd = sin_between(e0, e1, FX_SIN_ODD_K, FX_SIN_ODD_RES[j]);
    if (b & 1u) {
        *lo = odd;
        *hi = (int32_t)e1;
    } else {
        *lo = (int32_t)e0;
        *hi = odd;
    }
}

void fx_sincos_q30(uint32_t bam, int64_t *s, int64_t *c)
{
    /* fx._SINCOS per interval, from the one quarter wave (as fx.py's comment says a port
     * does): sin at interval i and i + 1 is +-q[a], +-q[a + 1] or +-q[1024 - a],
     * +-q[1023 - a] by quadrant, and cos is sin of the next quadrant; the signs before the
     * interpolation, as firmware_py's table has them. Entries and steps fit in int32. */
    uint32_t i = bam >> FRAC_BITS, a = i & (QUARTER - 1u);
    int32_t f = (int32_t)(bam & FRAC_MASK);
    int32_t p0, p1, m0, m1;
    int32_t s0, s1, c0, c1;
    sin_pair(a, &p0, &p1);
    sin_pair(QUARTER - 1u - a, &m1, &m0);
    switch (i >> 10) {
    case 0:
        s0 = p0; s1 = p1; c0 = m0; c1 = m1;
        break;
    case 1:
        s0 = m0; s1 = m1; c0 = -p0; c1 = -p1;
        break;
    case 2:
        s0 = -p0; s1 = -p1; c0 = -m0; c1 = -m1;
        break;
    default:
        s0 = -m0; s1 = -m1; c0 = p0; c1 = p1;
        break;
    }
    *s = s0 + fx_asr((int64_t)(s1 - s0) * f + FRAC_HALF, FRAC_BITS);
    *c = c0 + fx_asr((int64_t)(c1 - c0) * f + FRAC_HALF, FRAC_BITS);
}

int64_t fx_bam_to_rad_q16(uint32_t bam)
{
    int64_t b = bam > FX_HALF_BAM ? (int64_t)bam - (INT64_C(1) << 32) : (int64_t)bam;
    return fx_asr(b * FX_TWO_PI_Q29 + (INT64_C(1) << 44), 45);
}

/* --- unsigned 128-bit arithmetic (calibration) ---------------------------------------- */

fx_u128 fx_u128_from(uint64_t v)
{
    fx_u128 r;
    r.hi = 0;
    r.lo = v;
    return r;
}

fx_u128 fx_u128_mul(fx_u128 a, uint64_t b, int *ovf)
{
    fx_u128 r;
    uint64_t h1, l1, h2, l2;
    umul64(a.lo, b, &h1, &l1);
    umul64(a.hi, b, &h2, &l2);
    if (h2 != 0)
        *ovf = 1;
    r.lo = l1;
    r.hi = h1 + l2;
    if (r.hi < h1)
        *ovf = 1;
    return r;
}

fx_u128 fx_u128_shl(fx_u128 a, unsigned n, int *ovf)
{
    fx_u128 r;
    if (n == 0)
        return a;
    if (n >= 64) {
        if (a.hi != 0 || (n > 64 && (a.lo >> (128 - n)) != 0))
            *ovf = 1;
        r.hi = n == 64 ? a.lo : a.lo << (n - 64);
        r.lo = 0;
        return r;
    }
    if ((a.hi >> (64 - n)) != 0)
        *ovf = 1;
    r.hi = (a.hi << n) | (a.lo >> (64 - n));
    r.lo = a.lo << n;
    return r;
}

static int u128_ge(fx_u128 a, fx_u128 b)
{
    return a.hi > b.hi || (a.hi == b.hi && a.lo >= b.lo);
}

static fx_u128 u128_sub(fx_u128 a, fx_u128 b)
{
    fx_u128 r;
    r.lo = a.lo - b.lo;
    r.hi = a.hi - b.hi - (a.lo < b.lo ? 1u : 0u);
    return r;
}

int64_t fx_u128_div_round(fx_u128 a, fx_u128 b, int *ovf)
{
    fx_u128 num, den, r;
    uint64_t q = 0;
    int i;
    if (a.hi >> 63)
        *ovf = 1;
    num = fx_u128_shl(a, 1, ovf);
    num.lo += b.lo;
    num.hi += b.hi + (num.lo < b.lo ? 1u : 0u);
    if (b.hi >> 63)
        *ovf = 1;
    den = fx_u128_shl(b, 1, ovf);
    /* long division; the quotient must fit 63 bits */
    r.hi = r.lo = 0;
    for (i = 127; i >= 0; i--) {
        uint64_t bit = i >= 64 ? (num.hi >> (i - 64)) & 1u : (num.lo >> i) & 1u;
        uint64_t top = r.hi >> 63;
        r.hi = (r.hi << 1) | (r.lo >> 63);
        r.lo = (r.lo << 1) | bit;
        if (q >> 62)
            *ovf = 1;
        q <<= 1;
        if (top || u128_ge(r, den)) {
            r = u128_sub(r, den);
            q |= 1u;
        }
    }
    if (q >> 63)
        *ovf = 1;
    return (int64_t)(q & (UINT64_MAX >> 1));
}
