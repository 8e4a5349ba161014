"""The control laws of the paper in Q16 integers (each product rounded back to Q16).

Every Q16 value is meant to fit an int32 (products of two are int64 before the shift).
Each function returns its results and, last, an overflow word: 0 when every result and
intermediate fitted an int32, non-zero otherwise (fx.OVF_BIAS explains the check); the tick
turns a non-zero word into an OVERFLOW fault with zero torque, so nothing is clamped here.
Angles come in as 32-bit binary angles so that their sine and cosine are table lookups.
Error bounds against a float implementation are stated per function and tested in
tests/test_fw_laws.py (LSB = 2**-16 of the SI unit).
"""
from __future__ import annotations

from .fx import OVF_BIAS as _B
from .fx import sincos_q30

_R15 = 1 << 15
_R29 = 1 << 29
_R24 = 1 << 24


def body_error(dx: int, dy: int, th_bam: int) -> tuple[int, int, int]:
    """[e_x, e_y] = R(theta)^T [dx, dy]: Q16 in, Q16 out.

    |error| <= 1 LSB + 3.0e-7 * (|dx| + |dy|) (the table bound on cos and sin)."""
    s, c = sincos_q30(th_bam)
    ex = (c * dx + s * dy + _R29) >> 30
    ey = (c * dy - s * dx + _R29) >> 30
    return ex, ey, ((dx + _B) | (dy + _B) | (ex + _B) | (ey + _B)) >> 32


def kinematic(ex: int, ey: int, eth_bam: int, vr: int, wr: int,
              kx: int, ky: int, kth: int) -> tuple[int, int, int]:
    """Law (14): v_c = v_r cos e_th + k_x e_x; w_c = w_r + k_y v_r e_y + k_th v_r sin e_th.

    |v_c error| <= 1 LSB + 3.0e-7 |v_r|;
    |w_c error| <= 2 LSB + 2**-17 (|e_y| + 1) + 3.0e-7 |k_th v_r| (k_y v_r and k_th v_r
    are rounded to Q16 before their second product)."""
    s, c = sincos_q30(eth_bam)
    vc = ((vr * c + _R29) >> 30) + ((kx * ex + _R15) >> 16)
    kyvr = (ky * vr + _R15) >> 16
    kthvr = (kth * vr + _R15) >> 16
    wc = wr + ((kyvr * ey + _R15) >> 16) + ((kthvr * s + _R29) >> 30)
    return vc, wc, ((vc + _B) | (wc + _B) | (kyvr + _B) | (kthvr + _B)) >> 32


def acceleration(vc: int, wc: int, vc_prev: int, wc_prev: int, v: int, w: int, kd: int,
                 rate_q16: int) -> tuple[int, int, int]:
    """Law (19)-(20): u = dv_c/dt + K_d (v_c - v), K_d = diag(k_d, k_d), with dv_c/dt the
    one-tick difference (v_c - v_c_prev) * rate, rate_q16 = round(2**16 / dt).

    |error| <= 1 LSB + (the derivative's) 0.5 LSB; the derivative is exact for dt = 1 ms
    (the rate is an integer then), else off by <= 2**-17 / (rate * dt) relative."""
    dv, dw = vc - vc_prev, wc - wc_prev
    ev, ew = vc - v, wc - w
    uv = ((dv * rate_q16 + _R15) >> 16) + ((kd * ev + _R15) >> 16)
    uw = ((dw * rate_q16 + _R15) >> 16) + ((kd * ew + _R15) >> 16)
    return uv, uw, ((dv + _B) | (dw + _B) | (ev + _B) | (ew + _B) | (uv + _B) | (uw + _B)) >> 32


def computed_torque(uv: int, uw: int, v: int, w: int, m_q16: int, i_q16: int, md_q16: int,
                    r_q24: int, r_over_half_track_q24: int) -> tuple[int, int, int]:
    """Law (17) in the P frame: tau = B^-1 (M u + V(v) v), with M = diag(m, I),
    V(v) = [[0, -m d w], [m d w, 0]], B^-1 = (r/2) [[1, 1/R], [1, -1/R]]. Returns
    (tau_r, tau_l, overflow) in Q16 N*m, before the drive limit.

    |error| <= 2 LSB + (r/2)(1 + 1/R) (2 LSB + 2**-17 (|w| + |v|)) (each Q16 product is
    rounded; the constants are those of the calibration, exactly)."""
    mdw = (md_q16 * w + _R15) >> 16
    force = ((m_q16 * uv + _R15) >> 16) - ((mdw * w + _R15) >> 16)
    moment = ((i_q16 * uw + _R15) >> 16) + ((mdw * v + _R15) >> 16)
    fr = force * r_q24
    mr = moment * r_over_half_track_q24
    tr = (fr + mr + _R24) >> 25
    tl = (fr - mr + _R24) >> 25
    return tr, tl, ((mdw + _B) | (force + _B) | (moment + _B) | (tr + _B) | (tl + _B)) >> 32
