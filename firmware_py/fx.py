"""Fixed-point primitives: rounding shifts, saturation, integer division, binary angles.

Conventions (docs/contracts.md): a value "Qn" is the integer round(x * 2**n). Most firmware
quantities are Q16 of their SI unit and must fit an int32; a product of two int32 values is
formed in (what would be in C) an int64 and shifted back with rounding.

Angles are binary angles (BAM): the full circle is 2**bits, so wrap-around is a mask and a
difference of two angles is exact. The sine table has 4096 intervals over the circle with
Q30 entries and linear interpolation; the error bounds are stated at `sin_q30` and tested
against math.sin in tests/test_fw_fx.py.

The tables and the constant pi are built here from integer arithmetic alone. There is no
atan2 and no square root: headings arrive as binary angles (POSE_FIX.TH, REF_ORIGIN.TH)
and no law takes a norm.
"""
from __future__ import annotations

INT32_MAX = (1 << 31) - 1
INT32_MIN = -(1 << 31)
ONE_Q16 = 1 << 16
MASK32 = (1 << 32) - 1

# pi * 2**62, rounded (from the decimal expansion 3.14159265358979323846264338327950288...).
PI_Q62 = 14488038916154245685
TWO_PI_Q62 = PI_Q62 << 1


def rshift_round(x: int, n: int) -> int:
    """x / 2**n rounded to nearest, halves toward +infinity (an add and an arithmetic shift)."""
    if n <= 0:
        return x << -n
    return (x + (1 << (n - 1))) >> n


def mul_q(a: int, b: int, n: int = 16) -> int:
    """(a * b) / 2**n rounded: the product of a Qp and a Qq value is Q(p+q-n)."""
    return (a * b + (1 << (n - 1))) >> n


def div_round(a: int, b: int) -> int:
    """a / b rounded to nearest (halves away from zero); b must be non-zero.

    Used at configuration time (reciprocals of calibration constants), never per tick."""
    if b < 0:
        a, b = -a, -b
    if a >= 0:
        return (2 * a + b) // (2 * b)
    return -((-2 * a + b) // (2 * b))


def recip(d: int, bits: int) -> int:
    """The integer reciprocal round(2**bits / d): x / d becomes (x * recip(d, bits)) >> bits."""
    return div_round(1 << bits, d)


def fits_int32(x: int) -> bool:
    return INT32_MIN <= x <= INT32_MAX


class Saturator:
    """Clamps to int32 and counts every clamp: an arithmetic overflow the firmware reports."""

    __slots__ = ("count",)

    def __init__(self) -> None:
        self.count = 0

    def sat32(self, x: int) -> int:
        if x > INT32_MAX:
            self.count += 1
            return INT32_MAX
        if x < INT32_MIN:
            self.count += 1
            return INT32_MIN
        return x


# Overflow check of many values at once: x fits an int32 iff 0 <= x + 2**31 < 2**32, so
# ((a + OVF_BIAS) | (b + OVF_BIAS) | ...) >> 32 is 0 iff every one of them fits (a negative
# term makes the OR negative, a term >= 2**32 sets a bit above bit 31). The control tick
# uses this instead of clamping each intermediate: any overflow faults the tick anyway.
OVF_BIAS = 1 << 31


def clamp(x: int, lo: int, hi: int) -> int:
    return lo if x < lo else hi if x > hi else x


# --- binary angles -------------------------------------------------------------------------

SIN_BITS = 12                       # 4096 table intervals over the full circle
_SIN_N = 1 << SIN_BITS
_FRAC_BITS = 32 - SIN_BITS          # position of a 32-bit BAM inside one table interval
_FRAC_MASK = (1 << _FRAC_BITS) - 1
_FRAC_HALF = 1 << (_FRAC_BITS - 1)
QUARTER_BAM = 1 << 30
HALF_BAM = 1 << 31


def _sin_q62(x_q62: int) -> int:
    """sin(x) for 0 <= x <= pi/2 by its Taylor series in Q62 (only used to build the table)."""
    x2 = (x_q62 * x_q62) >> 62
    term = x_q62
    total = 0
    n = 0
    while term:
        total += term
        term = -((term * x2) >> 62) // ((2 * n + 2) * (2 * n + 3))
        n += 1
    return total


def _build_sin_table() -> tuple[int, ...]:
    quarter = _SIN_N >> 2
    half_pi = PI_Q62 >> 1
    q = [rshift_round(_sin_q62(div_round(half_pi * i, quarter)), 32) for i in range(quarter + 1)]
    table = []
    for k in range(_SIN_N + 1):
        quadrant, i = divmod(k % _SIN_N, quarter)
        if quadrant == 0:
            table.append(q[i])
        elif quadrant == 1:
            table.append(q[quarter - i])
        elif quadrant == 2:
            table.append(-q[i])
        else:
            table.append(-q[quarter - i])
    return tuple(table)


SIN_TABLE_Q30 = _build_sin_table()   # 4097 entries, the last equal to the first


def sin_q30(bam: int) -> int:
    """sin of a 32-bit binary angle, Q30.

    Error bound: linear interpolation over an interval h = 2*pi/4096 errs by at most
    h**2/8 = 2.95e-7; table entries and the result are rounded to Q30 (2 * 4.7e-10). So
    |sin_q30(b) / 2**30 - sin(2*pi*b / 2**32)| <= 3.0e-7."""
    bam &= MASK32
    i = bam >> _FRAC_BITS
    s0 = SIN_TABLE_Q30[i]
    return s0 + (((SIN_TABLE_Q30[i + 1] - s0) * (bam & _FRAC_MASK) + _FRAC_HALF) >> _FRAC_BITS)


# Per interval: (sin, cos, sin step, cos step), so that sincos_q30 is one lookup (the same
# numbers as SIN_TABLE_Q30; a C port would index SIN_TABLE_Q30 twice instead).
_Q = _SIN_N >> 2
_SINCOS = tuple((SIN_TABLE_Q30[i], SIN_TABLE_Q30[(i + _Q) % _SIN_N],
                 SIN_TABLE_Q30[i + 1] - SIN_TABLE_Q30[i],
                 SIN_TABLE_Q30[(i + _Q) % _SIN_N + 1] - SIN_TABLE_Q30[(i + _Q) % _SIN_N])
                for i in range(_SIN_N))
_IDX_MASK = _SIN_N - 1


def sincos_q30(bam: int) -> tuple[int, int]:
    """(sin, cos) of a 32-bit binary angle in one call, Q30, the sin_q30 bound each."""
    s0, c0, ds, dc = _SINCOS[(bam >> _FRAC_BITS) & _IDX_MASK]
    f = bam & _FRAC_MASK
    return (s0 + ((ds * f + _FRAC_HALF) >> _FRAC_BITS),
            c0 + ((dc * f + _FRAC_HALF) >> _FRAC_BITS))


def cos_q30(bam: int) -> int:
    """cos of a 32-bit binary angle, Q30, same bound as sin_q30."""
    return sin_q30(bam + QUARTER_BAM)


def sin_q16(bam: int) -> int:
    """sin, Q16: the sin_q30 bound plus half a Q16 step, |error| <= 7.9e-6."""
    return (sin_q30(bam) + (1 << 13)) >> 14


def cos_q16(bam: int) -> int:
    return (sin_q30(bam + QUARTER_BAM) + (1 << 13)) >> 14


def bam_signed(bam: int) -> int:
    """A 32-bit angle as a signed integer in (-2**31, 2**31]: the angle wrapped to (-pi, pi]."""
    bam &= MASK32
    return bam - (1 << 32) if bam > HALF_BAM else bam


TWO_PI_Q29 = rshift_round(TWO_PI_Q62, 33)   # < 2**32: times an int32 it fits an int64


def bam_to_rad_q16(bam: int) -> int:
    """A binary angle as Q16 radians wrapped to (-pi, pi]: (-2**31, 2**31] times 2*pi in Q29,
    an int64 product; error <= half a Q16 step + 3e-5 of one (the constant's rounding)."""
    return (bam_signed(bam) * TWO_PI_Q29 + (1 << 44)) >> 45


INV_TWO_PI_Q64 = div_round(1 << 126, TWO_PI_Q62)   # 2**64 / (2*pi)
INV_TWO_PI_Q36 = rshift_round(INV_TWO_PI_Q64, 28)  # 2**36 / (2*pi), for int64 products


def rad_to_angle(rad: int, frac_bits: int, angle_bits: int) -> int:
    """Q(frac_bits) radians to a binary angle of angle_bits (not wrapped: mask it yourself).

    Error <= half an angle step plus |rad| * 2**-64 relative (the constant's rounding)."""
    return rshift_round(rad * INV_TWO_PI_Q64, 64 + frac_bits - angle_bits)


def rad_q16_to_bam(rad_q16: int) -> int:
    return rad_to_angle(rad_q16, 16, 32) & MASK32


# --- decimal text to fixed point (CLI values such as "0.25") ---------------------------------

def parse_fixed(text: str, frac_bits: int) -> int:
    """A decimal string ("-1.25", "3", ".5", "2e-3" is not accepted) as round(x * 2**frac_bits).

    Raises ValueError with a message naming the text when it is not a plain decimal."""
    s = text.strip()
    neg = s.startswith("-")
    if s[:1] in "+-" and s:
        s = s[1:]
    whole, dot, frac = s.partition(".")
    if (not whole and not frac) or not (whole + frac).isdigit() or not (whole + frac).isascii():
        raise ValueError(f"not a decimal number: {text!r}")
    digits = int(whole + frac) if whole + frac else 0
    scale = 10 ** len(frac)
    value = (digits * (1 << frac_bits) * 2 + scale) // (2 * scale)
    return -value if neg else value
