"""The control laws of the paper in Q16 integers (each product rounded back to Q16).

`sat` is a Saturator's sat32: every intermediate that leaves int32 is clamped and counted,
and the tick turns a count into an OVERFLOW fault. Angles come in as 32-bit binary angles
so that their sine and cosine are table lookups. Error bounds against a float
implementation are stated per function and tested in tests/test_fw_laws.py.
"""
from __future__ import annotations

from .fx import cos_q30, sin_q30

_R15 = 1 << 15
_R29 = 1 << 29
_R24 = 1 << 24


def body_error(dx: int, dy: int, th_bam: int, sat) -> tuple[int, int]:
    """[e_x, e_y] = R(theta)^T [dx, dy]: Q16 in, Q16 out.

    |error| <= 1 LSB + 3.0e-7 * (|dx| + |dy|) (the table bound on cos and sin)."""
    c, s = cos_q30(th_bam), sin_q30(th_bam)
    return sat((c * dx + s * dy + _R29) >> 30), sat((c * dy - s * dx + _R29) >> 30)


def kinematic(ex: int, ey: int, eth_bam: int, vr: int, wr: int,
              kx: int, ky: int, kth: int, sat) -> tuple[int, int]:
    """Law (14): v_c = v_r cos e_th + k_x e_x; w_c = w_r + k_y v_r e_y + k_th v_r sin e_th.

    |v_c error| <= 1 LSB + 3.0e-7 |v_r|;
    |w_c error| <= 2 LSB + 2**-17 (|e_y| + 1) + 3.0e-7 |k_th v_r| (k_y v_r and k_th v_r
    are rounded to Q16 before their second product)."""
    vc = sat(((vr * cos_q30(eth_bam) + _R29) >> 30) + ((kx * ex + _R15) >> 16))
    kyvr = sat((ky * vr + _R15) >> 16)
    kthvr = sat((kth * vr + _R15) >> 16)
    wc = sat(wr + ((kyvr * ey + _R15) >> 16) + ((kthvr * sin_q30(eth_bam) + _R29) >> 30))
    return vc, wc


def acceleration(vc: int, wc: int, dvc: int, dwc: int, v: int, w: int, kd: int,
                 sat) -> tuple[int, int]:
    """Law (19)-(20): u = dv_c/dt + K_d (v_c - v), K_d = diag(k_d, k_d). |error| <= 1 LSB."""
    return (sat(dvc + ((kd * sat(vc - v) + _R15) >> 16)),
            sat(dwc + ((kd * sat(wc - w) + _R15) >> 16)))


def difference_rate(now: int, prev: int, rate_q16: int, sat) -> int:
    """(now - prev) / dt with rate_q16 = round(2**16 / dt): exact for dt = 1 ms (rate is an
    integer then), else relative error <= 2**-17 / (rate * dt)."""
    return sat((sat(now - prev) * rate_q16 + _R15) >> 16)


def computed_torque(uv: int, uw: int, v: int, w: int, m_q16: int, i_q16: int, md_q16: int,
                    r_q24: int, r_over_half_track_q24: int, sat) -> tuple[int, int]:
    """Law (17) in the P frame: tau = B^-1 (M u + V(v) v), with M = diag(m, I),
    V(v) = [[0, -m d w], [m d w, 0]], B^-1 = (r/2) [[1, 1/R], [1, -1/R]]. Returns
    (tau_r, tau_l) Q16 N*m, before the drive limit.

    |error| <= 2 LSB + (r/2)(1 + 1/R) (2 LSB + 2**-17 (|w| + |v|)) (each Q16 product is
    rounded; the constants are those of the calibration, exactly)."""
    mdw = sat((md_q16 * w + _R15) >> 16)
    force = sat(((m_q16 * uv + _R15) >> 16) - ((mdw * w + _R15) >> 16))
    moment = sat(((i_q16 * uw + _R15) >> 16) + ((mdw * v + _R15) >> 16))
    fr = force * r_q24
    mr = moment * r_over_half_track_q24
    return sat((fr + mr + _R24) >> 25), sat((fr - mr + _R24) >> 25)
