"""hil.report.metrics and hil.report.lyapunov on synthetic signals whose answers are known in
closed form."""
import math

import numpy as np
import pytest

from hil.report import lyapunov, metrics

DT = 1e-3


def _t(T):
    return np.arange(0.0, T, DT)


def test_exponential_decay_from_initial_offset():
    t = _t(5.0)
    tau, A = 0.4, 0.2
    e = A * np.exp(-t / tau)
    m = metrics.error_metrics(t, e, band_floor=0.001)
    assert m["peak"] == pytest.approx(A)
    assert m["t_peak"] == 0.0
    # Falls to 50 % at tau ln 2, to the 2 % band (4 mm > 1 mm floor) at tau ln 50.
    assert m["delay_time"] == pytest.approx(tau * math.log(2), abs=DT)
    assert m["band"] == pytest.approx(0.02 * A)
    assert m["settling_time"] == pytest.approx(tau * math.log(50), abs=DT)
    assert m["steady_window_start"] == pytest.approx(tau * math.log(50), abs=DT)


def test_negative_error_uses_magnitude():
    t = _t(2.0)
    e = -0.1 * np.exp(-t / 0.2)
    pk, tp = metrics.peak(t, e)
    assert pk == pytest.approx(0.1) and tp == 0.0
    assert metrics.delay_time(t, e) == pytest.approx(0.2 * math.log(2), abs=DT)


def test_start_at_zero_transient():
    # e = t exp(-t/tau): peak tau/e at t = tau; half the peak again at the root of
    # s exp(1 - s) = 1/2 with s = t/tau > 1, s = 2.678346990...
    t = _t(10.0)
    tau = 0.5
    e = t * np.exp(-t / tau)
    pk, tp = metrics.peak(t, e)
    assert tp == pytest.approx(tau, abs=DT)
    assert pk == pytest.approx(tau / math.e, rel=1e-6)
    assert metrics.delay_time(t, e) == pytest.approx(2.678346990 * tau, abs=DT)


def test_band_floor_dominates_small_peaks():
    t = _t(3.0)
    e = 0.01 * np.exp(-t / 0.1)  # 2 % of 1 cm is 0.2 mm, below the 1 mm floor
    m = metrics.error_metrics(t, e, band_floor=0.001)
    assert m["band"] == 0.001
    assert m["settling_time"] == pytest.approx(0.1 * math.log(10), abs=DT)


def test_never_settles_and_steady_window_fallbacks():
    t = _t(4.0)
    e = 0.05 * np.cos(2 * math.pi * t)  # a sustained oscillation never enters a 1 mm band
    assert metrics.settling_time(t, e, band=0.001) is None
    # Its own band holds a sustained oscillation (tail rule): "settled" from the start.
    assert metrics.error_metrics(t, e, band_floor=0.001)["settling_time"] == 0.0
    m = metrics.error_metrics(t, e, band_floor=0.001, band=0.001)
    assert m["settling_time"] is None
    assert m["steady_window_start"] == pytest.approx(2.0, abs=DT)
    # Whole periods in the window: RMS a / sqrt 2, peak-to-peak 2a.
    assert m["rms_after_settling"] == pytest.approx(0.05 / math.sqrt(2), rel=1e-3)
    assert m["ripple"] == pytest.approx(0.1, rel=1e-4)
    m2 = metrics.error_metrics(t, e, band_floor=0.001, band=0.001, steady_from=3.5)
    assert m2["steady_window_start"] == 3.5


def test_settling_ignores_early_excursions_but_not_late_ones():
    t = _t(2.0)
    e = np.zeros_like(t)
    e[100] = 1.0           # an early spike: settled after it
    assert metrics.settling_time(t, e, 0.01) == pytest.approx(0.101, abs=1e-9)
    e[-1] = 1.0            # out of band at the end: not settled
    assert metrics.settling_time(t, e, 0.01) is None


def test_ripple_after_settling_under_noise():
    # A decay, then a small triangular ripple of amplitude 3 mm from t = 2 s.
    t = _t(6.0)
    tri = 0.003 * (2 * np.abs(2 * ((t * 2) % 1.0) - 1) - 1)
    e = 0.2 * np.exp(-t / 0.2) + np.where(t >= 2.0, tri, 0.0)
    m = metrics.error_metrics(t, e, band_floor=0.001)
    # band = 2 % of 0.2 = 4 mm holds the 3 mm ripple, so the run settles during the decay.
    assert m["settling_time"] == pytest.approx(0.2 * math.log(50), abs=DT)
    # From the settling time the window still holds the end of the decay (4 mm down to 0)
    # above the ripple's -3 mm trough; from the disturbance start it is the ripple alone.
    assert m["ripple"] == pytest.approx(0.004 + 0.003, rel=2e-2)
    m2 = metrics.error_metrics(t, e, band_floor=0.001, steady_from=2.0)
    assert m2["ripple"] == pytest.approx(0.006, rel=1e-2)
    assert m2["rms_after_settling"] == pytest.approx(0.003 / math.sqrt(3), rel=1e-2)


def test_band_rises_above_a_sustained_disturbance():
    # 5 cm decay then a 3 mm triangular ripple to the end: 2 % of the peak is 1 mm, below
    # the ripple, so the band is 1.25 x 3 mm and the decay enters it at 0.2 ln(0.05/0.00375).
    t = _t(10.0)
    tri = 0.003 * (2 * np.abs(2 * ((t * 2) % 1.0) - 1) - 1)
    e = 0.05 * np.exp(-t / 0.2) + np.where(t >= 2.0, tri, 0.0)
    m = metrics.error_metrics(t, e, band_floor=0.001)
    assert m["band"] == pytest.approx(1.25 * 0.003, rel=1e-3)
    assert m["settling_time"] == pytest.approx(0.2 * math.log(0.05 / 0.00375), abs=2 * DT)
    assert metrics.tail_level(t, e, 0.2) == pytest.approx(0.003, rel=1e-3)


def test_effort_and_saturation():
    n = 1000
    tr = np.full(n, 2.0)
    tl = np.full(n, -1.0)
    tl[:250] = -15.0
    eff = metrics.effort(tr, tl, DT)
    assert eff["effort_int_tau2"] == pytest.approx(0.75 * (4 + 1) + 0.25 * (4 + 225))
    assert eff["peak_torque"] == 15.0
    assert metrics.saturation_time(tr, tl, limit=15.0, dt=DT) == pytest.approx(0.25)
    assert metrics.saturation_time(tr, tl, limit=20.0, dt=DT) == 0.0


def test_worst_case_frame_bits_and_bus_load():
    assert metrics.can_frame_bits_worst(8) == 135
    assert metrics.can_frame_bits_worst(0) == 55
    assert metrics.can_frame_bits_worst(8, extended=True) == 160
    # 1 kHz of 8-byte frames on 1 Mbit/s
    assert metrics.bus_load([8] * 1000, 1.0) == pytest.approx(0.135)
    with pytest.raises(ValueError):
        metrics.can_frame_bits_worst(9)


def test_latency_stats():
    lat = np.arange(1, 101) * 1e-4
    s = metrics.latency_stats(lat)
    assert s["latency_p50_s"] == pytest.approx(50.5e-4)
    assert s["latency_p99_s"] == pytest.approx(99.01e-4)
    assert s["latency_max_s"] == pytest.approx(1e-2)
    assert metrics.latency_stats([])["latency_p50_s"] is None


def test_wrap_angle():
    a = metrics.wrap_angle([0.0, math.pi, -math.pi, 3 * math.pi / 2, -3 * math.pi / 2])
    assert a == pytest.approx([0.0, math.pi, math.pi, -math.pi / 2, math.pi / 2])


# --- Lyapunov monitor -------------------------------------------------------------------

def _closed_loop(kx, ky, kth, ur, wr, e0, T, dt):
    """Integrate the closed-loop error dynamics (16) with constant gains (RK4)."""
    def f(e):
        ex, ey, eth = e
        w = wr + ur * (ky * ey + kth * math.sin(eth))
        return np.array([w * ey - kx * ex, -w * ex + ur * math.sin(eth), -ur * (ky * ey + kth * math.sin(eth))])
    n = int(round(T / dt))
    out = np.empty((n, 3))
    e = np.array(e0, dtype=float)
    for i in range(n):
        out[i] = e
        k1 = f(e); k2 = f(e + dt / 2 * k1); k3 = f(e + dt / 2 * k2); k4 = f(e + dt * k3)
        e = e + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return out


def test_v0_matches_definition():
    V = lyapunov.v0([0.3], [0.4], [math.pi / 2], [2.0])
    assert V[0] == pytest.approx(0.5 * 0.25 + 1.0 / 2.0)
    assert np.isnan(lyapunov.v0([0.0], [0.0], [0.1], [0.0])[0])


def test_monitor_on_closed_loop_with_constant_gains():
    # With constant gains, g' = 0 and (27) gives V0' = -kx ex^2 - ur kth sin^2(eth) / ky <= 0.
    kx, ky, kth, ur = 20.0, 20.0, 5.0, 0.5
    dt = 1e-3
    e = _closed_loop(kx, ky, kth, ur, wr=0.3, e0=(0.1, -0.05, 0.4), T=2.0, dt=dt)
    n = len(e)
    K = np.full(n, 1.0)
    mon = lyapunov.monitor(e[:, 0], e[:, 1], e[:, 2], kx * K, ky * K, kth * K, dt,
                           lyapunov.GainBounds(30, 30, 10))
    f = mon["fractions"]
    assert f["v0dot_nonpositive"] == 1.0
    assert f["bounds"] == 1.0 and f["ky_positive"] == 1.0 and f["k_zero_iff_e_zero"] == 1.0
    assert f["dky_dt_positive"] == 0.0  # constant k_y never increases: reported, not hidden
    assert f["all_hypotheses"] == 0.0
    # The backward difference agrees with (27) at the midpoint of each step.
    mid = 0.5 * (e[1:] + e[:-1])
    v27 = -kx * mid[:, 0] ** 2 - ur * kth * np.sin(mid[:, 2]) ** 2 / ky
    assert np.max(np.abs(mon["V0dot"][1:] - v27)) < 1e-3 * np.max(np.abs(v27))
    assert mon["V0_final"] < mon["V0"][0]


def test_monitor_flags_each_broken_hypothesis():
    n = 10
    dt = 0.01
    ex = np.linspace(0.1, 0.2, n)       # growing error: V0' > 0
    z = np.zeros(n)
    ky = np.linspace(1.0, 2.0, n)       # increasing: dky/dt > 0 except the first tick
    kx = np.full(n, 5.0)
    kx[3] = 50.0                        # above kx_max at one tick
    kth = np.full(n, 1.0)
    mon = lyapunov.monitor(ex, z, z, kx, ky, kth, dt, lyapunov.GainBounds(10, 10, 10))
    f = mon["fractions"]
    assert f["bounds"] == pytest.approx(0.9)
    assert f["dky_dt_positive"] == pytest.approx(0.9)
    assert f["all_hypotheses"] == pytest.approx(0.8)
    assert f["v0dot_nonpositive"] == pytest.approx(0.1)  # only the first tick
    # Zero error with non-zero gains (what a centroid defuzzifier always gives) breaks K=0<=>e=0.
    mon0 = lyapunov.monitor(z, z, z, kx, ky, kth, dt)
    assert mon0["fractions"]["k_zero_iff_e_zero"] == 0.0
    mon1 = lyapunov.monitor(z, z, z, z, -ky, z, dt)
    assert mon1["fractions"]["ky_positive"] == 0.0
    assert mon1["fractions"]["k_zero_iff_e_zero"] == 0.0


def test_startup_window_separates_the_transient_from_later_events():
    # A start-up decay of 2 cm, then at t = 6 s an arc-induced 3 cm bump: the run's peak is
    # the bump, the start-up figures (window t < 5 s) are the decay's.
    t = _t(10.0)
    e = 0.02 * np.exp(-t / 0.3) + 0.03 * np.exp(-((t - 6.0) / 0.2) ** 2)
    m = metrics.error_metrics(t, e, band_floor=0.001, transient_end=5.0)
    assert m["peak"] == pytest.approx(0.03, rel=1e-3) and m["t_peak"] == pytest.approx(6.0, abs=DT)
    assert m["startup_peak"] == pytest.approx(0.02) and m["startup_t_peak"] == 0.0
    assert m["delay_time"] == pytest.approx(0.3 * math.log(2), abs=DT)
    assert m["settling_time"] == pytest.approx(0.3 * math.log(20), abs=DT)  # 1 mm floor
    # the steady window starts at the settling time and holds the bump
    assert m["ripple"] == pytest.approx(0.03, rel=1e-3)
