"""The integer laws (14), (17), (19)-(20) against a float implementation on random states,
within the bounds firmware_py/laws.py states (LSB = 2**-16 of the SI unit)."""
from __future__ import annotations

import math
import random

import pytest

from firmware_py import controller as ctl
from firmware_py import fx, laws
from test_fw_support import PAPER, FakeArtifact

LSB = 2.0 ** -16
RNG = random.Random(14)
N = 3000


def q16(x):
    return int(round(x * 65536))


def bam(rad):
    return fx.rad_q16_to_bam(q16(rad))


def rad_of(b):
    return fx.bam_to_rad_q16(b) / 65536


def test_body_error():
    for _ in range(N):
        dx, dy = q16(RNG.uniform(-5, 5)), q16(RNG.uniform(-5, 5))
        b = RNG.randrange(1 << 32)
        th = 2 * math.pi * b / 2 ** 32
        ex, ey, ovf = laws.body_error(dx, dy, b)
        assert ovf == 0
        fdx, fdy = dx * LSB, dy * LSB
        bound = LSB + 3.0e-7 * (abs(fdx) + abs(fdy))
        assert abs(ex * LSB - (math.cos(th) * fdx + math.sin(th) * fdy)) <= bound
        assert abs(ey * LSB - (-math.sin(th) * fdx + math.cos(th) * fdy)) <= bound


def test_kinematic_law_14():
    worst = [0.0, 0.0]
    for _ in range(N):
        ex, ey = q16(RNG.uniform(-1, 1)), q16(RNG.uniform(-1, 1))
        b = RNG.randrange(1 << 32)
        eth = 2 * math.pi * b / 2 ** 32
        vr, wr = q16(RNG.uniform(-2, 2)), q16(RNG.uniform(-3, 3))
        kx, ky, kth = (q16(RNG.uniform(0, 60)) for _ in range(3))
        vc, wc, ovf = laws.kinematic(ex, ey, b, vr, wr, kx, ky, kth)
        assert ovf == 0
        f = [x * LSB for x in (ex, ey, vr, wr, kx, ky, kth)]
        fex, fey, fvr, fwr, fkx, fky, fkth = f
        want_vc = fvr * math.cos(eth) + fkx * fex
        want_wc = fwr + fky * fvr * fey + fkth * fvr * math.sin(eth)
        b_vc = LSB + 3.0e-7 * abs(fvr)
        b_wc = 2 * LSB + 2 ** -17 * (abs(fey) + 1) + 3.0e-7 * abs(fkth * fvr)
        assert abs(vc * LSB - want_vc) <= b_vc
        assert abs(wc * LSB - want_wc) <= b_wc
        worst = [max(worst[0], abs(vc * LSB - want_vc)), max(worst[1], abs(wc * LSB - want_wc))]
    assert worst[1] > 0.5 * LSB       # the comparison is not vacuous


def test_acceleration_law_19_20():
    rate = fx.div_round(1000000 << 16, 1000)
    assert rate == 1000 << 16                       # dt = 1 ms: the derivative is exact
    for _ in range(N):
        vc, wc, vcp, wcp, v, w = (q16(RNG.uniform(-3, 3)) for _ in range(6))
        kd = q16(RNG.uniform(0, 60))
        uv, uw, ovf = laws.acceleration(vc, wc, vcp, wcp, v, w, kd, rate)
        assert ovf == 0
        fkd = kd * LSB
        want_uv = (vc - vcp) * LSB / 1e-3 + fkd * (vc - v) * LSB
        want_uw = (wc - wcp) * LSB / 1e-3 + fkd * (wc - w) * LSB
        assert abs(uv * LSB - want_uv) <= 1.5 * LSB
        assert abs(uw * LSB - want_uw) <= 1.5 * LSB
    # another period: 1/dt is rounded to Q16
    rate = fx.div_round(1000000 << 16, 1250)
    uv, _, _ = laws.acceleration(q16(0.5), 0, q16(0.25), 0, q16(0.5), 0, 0, rate)
    assert abs(uv * LSB - 0.25 / 1.25e-3) <= 1.5 * LSB + 200 * 2 ** -17 / (rate * 1.25e-3)


def test_computed_torque_17():
    cal = ctl.Calibration(FakeArtifact().calibration, dict(ctl.CALIBRATION_Q), 1)
    r = cal.r_q24 / 2 ** 24
    big_r = PAPER["half_track_m"]
    m, inertia, d = cal.m_q16 * LSB, cal.i_q16 * LSB, cal.d_q24 / 2 ** 24
    gain = (r / 2) * (1 + 1 / big_r)
    for _ in range(N):
        uv, uw = q16(RNG.uniform(-20, 20)), q16(RNG.uniform(-40, 40))
        v, w = q16(RNG.uniform(-2, 2)), q16(RNG.uniform(-4, 4))
        tr, tl, ovf = laws.computed_torque(uv, uw, v, w, cal.m_q16, cal.i_q16, cal.md_q16,
                                           cal.r_q24, cal.r_over_half_track_q24)
        assert ovf == 0
        fu = (uv * LSB, uw * LSB)
        fv, fw = v * LSB, w * LSB
        force = m * fu[0] - m * d * fw * fw           # M u + V(v) v, P frame
        moment = inertia * fu[1] + m * d * fw * fv
        want_r = (r / 2) * (force + moment / big_r)
        want_l = (r / 2) * (force - moment / big_r)
        bound = 2 * LSB + gain * (2 * LSB + 2 ** -17 * (abs(fw) + abs(fv))) \
            + 1e-7 * abs(moment) * r / big_r            # r/R rounded to Q24
        assert abs(tr * LSB - want_r) <= bound
        assert abs(tl * LSB - want_l) <= bound


def test_computed_torque_inverts_the_model():
    # tau from (17) put back into M v' + V v = B tau gives v' = u (perfect velocity tracking)
    cal = ctl.Calibration(FakeArtifact().calibration, dict(ctl.CALIBRATION_Q), 1)
    r, big_r, m, inertia, d = 0.1, 0.4, 30.0, 15.0, 0.5
    uv, uw, v, w = q16(1.5), q16(-2.0), q16(0.8), q16(0.6)
    tr, tl = (t * LSB for t in laws.computed_torque(uv, uw, v, w, cal.m_q16, cal.i_q16,
                                                    cal.md_q16, cal.r_q24,
                                                    cal.r_over_half_track_q24)[:2])
    fv, fw = v * LSB, w * LSB
    dv = ((tr + tl) / r + m * d * fw * fw) / m
    dw = (big_r * (tr - tl) / r - m * d * fw * fv) / inertia
    assert dv == pytest.approx(1.5, abs=1e-4) and dw == pytest.approx(-2.0, abs=1e-4)


def test_overflow_is_flagged():
    assert laws.kinematic(q16(30000), 0, 0, q16(2), 0, q16(100), 0, 0)[2] != 0
    assert laws.kinematic(q16(-30000), 0, 0, q16(2), 0, q16(100), 0, 0)[2] != 0
    assert laws.kinematic(q16(300), 0, 0, q16(2), 0, q16(100), 0, 0)[2] == 0
    rate = 1000 << 16
    assert laws.acceleration(q16(30), 0, q16(-30), 0, 0, 0, 0, rate)[2] != 0  # 60 m/s in 1 ms
    assert laws.acceleration(q16(0.03), 0, q16(-0.03), 0, 0, 0, 0, rate)[2] == 0
    assert laws.body_error(q16(40000), 0, 0)[2] != 0
    assert laws.acceleration(0, 0, 0, 0, q16(-30000), 0, q16(1), rate)[2] == 0
    assert laws.acceleration(0, 0, 0, 0, q16(-30000), 0, q16(2), rate)[2] != 0
    assert laws.computed_torque(q16(2000), 0, 0, 0, q16(30), q16(15), q16(15),
                                1 << 24, 1 << 24)[2] != 0                # 60000 N


def test_overflow_word_matches_the_int32_range():
    import itertools
    edge = [fx.INT32_MIN - 1, fx.INT32_MIN, -1, 0, fx.INT32_MAX, fx.INT32_MAX + 1]
    for a, b in itertools.product(edge, edge):
        word = ((a + fx.OVF_BIAS) | (b + fx.OVF_BIAS)) >> 32
        assert (word == 0) == (fx.fits_int32(a) and fx.fits_int32(b))


def test_calibration_constants():
    cal = ctl.Calibration(FakeArtifact().calibration, dict(ctl.CALIBRATION_Q), 4)
    r = cal.r_q24 / 2 ** 24
    mpc = 2 * math.pi * r / 65536
    assert cal.m_per_count_q48 / 2 ** 48 == pytest.approx(mpc, rel=1e-12)
    assert cal.th48_per_count / 2 ** 48 == pytest.approx(r / (65536 * 0.8), rel=1e-8)
    # 4 ticks of 10 counts on each wheel: v = 40 * mpc / 4 ms; omega = 0
    assert (40 * 2 * cal.kv >> 32) * LSB == pytest.approx(40 * mpc / 4e-3, abs=LSB)
    assert ((40 * cal.kw) >> 32) * LSB == pytest.approx(40 * mpc / 0.8 / 4e-3, abs=LSB)
    assert cal.rate_q16 == 1000 << 16
