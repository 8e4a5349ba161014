"""Reference evaluation: exact where closed forms exist, consistent across segments."""
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from specfmt.reference import Reference, Segment, figure8
from specfmt.scenario import load_scenario


def test_straight_line_with_acceleration():
    ref = Reference([Segment(4.0, 0.5, 0.0, 0.25, 0.0)], origin=(1.0, 2.0, math.pi / 2))
    st = ref.at(2.0)
    assert st.x == pytest.approx(1.0, abs=1e-12)
    assert st.y == pytest.approx(2.0 + 0.5 * 2 + 0.5 * 0.25 * 4, rel=1e-12)
    assert st.v == 1.0 and st.a == 0.25


def test_circle_closed_form():
    v, w = 0.5, 0.25
    ref = Reference([Segment(30.0, v, w)])
    for t in (0.0, 1.3, 7.7, 29.9):
        st = ref.at(t)
        R = v / w
        assert (st.x, st.y, st.theta) == pytest.approx((R * math.sin(w * t), R * (1 - math.cos(w * t)), w * t), abs=1e-10)


def test_ramped_segments_match_an_independent_integration():
    segs = [Segment(1.0, 0.5, 0.0, 0.0, 0.5), Segment(2.0, 0.5, 0.5, 0.1, -0.5),
            Segment(1.5, 0.7, -0.5, -0.2, 0.2)]
    ref = Reference(segs, origin=(0.3, -0.2, 0.1))

    def velocities(t):
        t0 = 0.0
        for s in segs:
            if t < t0 + s.duration_s or s is segs[-1]:
                u = t - t0
                return s.v_r + s.a_r * u, s.omega_r + s.alpha_r * u
            t0 += s.duration_s

    def f(t, q):
        v, w = velocities(t)
        return [v * math.cos(q[2]), v * math.sin(q[2]), w]

    sol = solve_ivp(f, (0, 4.5), [0.3, -0.2, 0.1], t_eval=[0.5, 1.0, 2.2, 3.0, 4.4],
                    rtol=1e-12, atol=1e-13, max_step=0.01)
    for k, t in enumerate(sol.t):
        st = ref.at(float(t))
        assert (st.x, st.y, st.theta) == pytest.approx(tuple(sol.y[:, k]), abs=1e-8)
    # omega_r and v_r are continuous at the boundaries
    assert ref.at(1.0 - 1e-12).omega == pytest.approx(ref.at(1.0).omega, abs=1e-9)


def test_reference_holds_after_the_end():
    ref = Reference([Segment(1.0, 0.5, 0.0, 0.0, 0.3)])
    end = ref.at(1.0)
    later = ref.at(3.0)
    assert later.omega == pytest.approx(0.3) and later.alpha == 0.0
    assert later.theta == pytest.approx(end.theta + 0.3 * 2.0)


def test_figure8_loops_turn_full_circles_and_come_back():
    segs = figure8(60.0, 0.5, 1.5, 1.0)
    ref = Reference(segs)
    # the crossings are mid-way through the 2*ramp reversals: every crossing is at the
    # start point, and a full figure eight returns the heading
    t0 = 0.0
    mids = []
    for s in segs:
        if s.alpha_r != 0 and s.omega_r != 0:
            mids.append(t0 + s.duration_s / 2)
        t0 += s.duration_s
    assert len(mids) >= 2
    for t in mids[:3]:
        st = ref.at(t)
        assert math.hypot(st.x, st.y) < 2e-3, (t, st)
    assert abs(ref.at(mids[1]).theta) < 1e-9          # +loop then -loop: heading back to 0
    assert 5.5 < ref.at(mids[0]).theta < 2 * math.pi  # closing needs a bit under 2 pi


def test_scenario_reference_origin_applies():
    sc = load_scenario("scenarios/lateral_offset.toml")
    st = sc.reference().at(2.0)
    assert (st.x, st.y) == pytest.approx((1.0, 0.5))
    sample = sc.reference().sample(0.5, 5)
    assert np.allclose(sample["x"], [0, 0.25, 0.5, 0.75, 1.0])


def _bits(a):
    return np.asarray(a, dtype=float).view(np.int64)


@pytest.mark.parametrize("segments, origin, dt, n", [
    # straight, at constant speed and accelerating, zeros of both signs; then the tail
    ([Segment(0.7, 0.4, 0.0), Segment(0.5, -0.3, -0.0, 0.2, -0.0), Segment(0.3, 0.0, 0.0)],
     (-0.0, 0.0, -0.0), 0.001, 1700),
    # turning, ramped, a segment shorter than a tick, then the tail (a turn held)
    ([Segment(0.4, 0.5, 0.3, 0.1, -0.4), Segment(0.0005, 0.2, -1.0), Segment(0.6, 0.6, 0.0, 0.0, 2.0)],
     (0.3, -1.2, 2.9), 0.0013, 1100),
])
def test_tick_poses_are_the_at_calls_bit_for_bit(segments, origin, dt, n):
    ref = Reference(segments, origin)
    got = ref.tick_poses(dt, n)
    want = [ref.at(k * dt) for k in range(n)]
    for arr, name in zip(got, ("x", "y", "theta")):
        assert np.array_equal(_bits(arr), _bits([getattr(w, name) for w in want])), name


def test_tick_poses_of_a_long_straight_scenario():
    """lateral_offset's one 15 s straight, where the poses cost the most (at(t) integrates
    from the segment's start): the same bits as at() for a stretch far into it."""
    sc = load_scenario("scenarios/lateral_offset.toml")
    ref, dt = sc.reference(), sc.control_period_s
    got = ref.tick_poses(dt, 9000)
    for k in range(8000, 9000, 7):
        st = ref.at(k * dt)
        assert (got[0][k], got[1][k], got[2][k]) == (st.x, st.y, st.theta)
