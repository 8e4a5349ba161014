/* Fixed-point primitives (firmware_py/fx.py), and the integer semantics of Python that C
 * does not have: Python's >> floors (C's >> of a negative value is implementation-defined),
 * // and % floor (C's / and % truncate toward zero), << of a negative value is a product
 * (undefined in C), and an int never overflows (a product that could exceed 64 bits goes
 * through the 128-bit helpers below, which give the exact result whenever it fits int64). */
#ifndef FX_H
#define FX_H

#include <stdint.h>

#define FX_INT32_MAX INT64_C(2147483647)
#define FX_INT32_MIN (-INT64_C(2147483647) - 1)
#define FX_ONE_Q16 65536
#define FX_MASK32 UINT64_C(0xFFFFFFFF)
#define FX_MASK48 UINT64_C(0xFFFFFFFFFFFF)
#define FX_HALF_BAM INT64_C(2147483648)
#define FX_TWO_PI_Q29 INT64_C(3373259426)      /* fx.TWO_PI_Q29 */
#define FX_INV_TWO_PI_Q36 INT64_C(10937044409) /* fx.INV_TWO_PI_Q36 */
#define FX_PI_Q62 UINT64_C(14488038916154245685) /* fx.PI_Q62 (TWO_PI_Q62 is twice it) */

/* the quarter wave fx.SIN_TABLE_Q30[0..1024]: its even entries, and each odd one as its
 * difference from the estimate of its two even neighbours (fx.c sin_odd, gen_tables.py) */
extern const int32_t FX_SIN_EVEN_Q30[513];
extern const int8_t FX_SIN_ODD_RES[512];
#define FX_SIN_ODD_SHIFT 12
#define FX_SIN_ODD_K 158u
/* FX_SIN_SPARSE (the M0+'s fixed build, cortexm.mk): of the even entries only every other
 * one is stored (FX_SIN_KNOT_Q30: fx.SIN_TABLE_Q30[4k]), the ones between as the int8
 * difference from the same estimate over two intervals (FX_SIN_MID_K: 1/cos(pi / 1024));
 * 768 B less flash, a few instructions more a lookup */
extern const int32_t FX_SIN_KNOT_Q30[257];
extern const int8_t FX_SIN_MID_RES[256];
#define FX_SIN_MID_K 632u

/* does x fit an int32 (fx.fits_int32; the OVF_BIAS word of the laws, one value) */
#define FX_FITS32(x) ((x) >= FX_INT32_MIN && (x) <= FX_INT32_MAX)

/* Python's x >> n for n in 0..63: floor(x / 2**n) (C's >> of a negative: impl.-defined) */
static inline int64_t fx_asr(int64_t x, unsigned n)
{
    return x >= 0 ? x >> n : ~(~x >> n);
}

/* Python's x << n when the result fits int64: x * 2**n (C's << of a negative: undefined) */
static inline int64_t fx_shl(int64_t x, unsigned n)
{
    return (int64_t)((uint64_t)x << n);
}

/* Python's a // b (b != 0): floor division (C's / truncates toward zero) */
static inline int64_t fx_floordiv(int64_t a, int64_t b)
{
    int64_t q;
    /* both in 32 bits (and not INT32_MIN, whose quotient by -1 is not): one 32-bit
     * division instead of the 64-bit library call of a 32-bit core */
    if (a > INT32_MIN && a <= INT32_MAX && b > INT32_MIN && b <= INT32_MAX) {
        int32_t a32 = (int32_t)a, b32 = (int32_t)b, q32 = a32 / b32;
        if ((a32 % b32 != 0) && ((a32 < 0) != (b32 < 0)))
            q32--;
        return q32;
    }
    q = a / b;
    if ((a % b != 0) && ((a < 0) != (b < 0)))
        q--;
    return q;
}

/* Python's x & mask of an int (two's complement of any width): mask < 2**63 */
static inline int64_t fx_and(int64_t x, uint64_t mask)
{
    return (int64_t)((uint64_t)x & mask);
}

static inline int64_t fx_clamp(int64_t x, int64_t lo, int64_t hi)
{
    return x < lo ? lo : x > hi ? hi : x;
}

/* fx.rshift_round: x / 2**n rounded, halves toward +infinity (n <= 0: x << -n) */
static inline int64_t fx_rshift_round(int64_t x, int n)
{
    if (n <= 0)
        return fx_shl(x, (unsigned)-n);
    return fx_asr(x + (INT64_C(1) << (n - 1)), (unsigned)n);
}

/* fx.div_round: a / b rounded to nearest, halves away from zero (b != 0) */
int64_t fx_div_round(int64_t a, int64_t b);

/* (a * b + 2**(n-1)) >> n, Python's floor, 1 <= n <= 62: exact whenever the result fits
 * int64 (the product may not: then it is formed in 128 bits, out of line in fx.c). */
int64_t fx_mulsr_wide(int64_t a, int64_t b, unsigned n);
static inline int64_t fx_mulsr(int64_t a, int64_t b, unsigned n)
{
    if (FX_FITS32(a) && FX_FITS32(b))      /* |a * b| <= 2**62: one 32x32 product */
        return fx_asr((int64_t)(int32_t)a * (int32_t)b + (INT64_C(1) << (n - 1)), n);
    return fx_mulsr_wide(a, b, n);
}
/* (a * b + c * d + 2**(n-1)) >> n, the same way */
int64_t fx_mul2sr(int64_t a, int64_t b, int64_t c, int64_t d, unsigned n);
/* (a * b + c) // d, Python's floor, d > 0, exact whenever the result fits int64 */
int64_t fx_muldiv(int64_t a, int64_t b, int64_t c, int64_t d);

/* fx.sincos_q30: (sin, cos) of a 32-bit binary angle, Q30 */
void fx_sincos_q30(uint32_t bam, int64_t *s, int64_t *c);

/* fx.bam_to_rad_q16: a 32-bit binary angle as Q16 radians wrapped to (-pi, pi] */
int64_t fx_bam_to_rad_q16(uint32_t bam);

/* unsigned 128-bit integers, for the derived constants of the calibration (computed once;
 * firmware_py uses its unbounded ints there) */
typedef struct {
    uint64_t hi, lo;
} fx_u128;

fx_u128 fx_u128_from(uint64_t v);
/* a * b; *ovf set when the product needs more than 128 bits */
fx_u128 fx_u128_mul(fx_u128 a, uint64_t b, int *ovf);
fx_u128 fx_u128_shl(fx_u128 a, unsigned n, int *ovf);
/* fx.div_round(a, b) of non-negative a, b (b != 0): (2a + b) // 2b; *ovf when it does not
 * fit int64 (or 2a + b needs more than 128 bits) */
int64_t fx_u128_div_round(fx_u128 a, fx_u128 b, int *ovf);

#endif
