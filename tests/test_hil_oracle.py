"""The float oracle on its own: closed loop on plant_sim's Plant (the fixed-point comparison
is in test_hil_inprocess.py)."""
import math

import numpy as np
import pytest

from hil.studies import oracle
from specfmt.scenario import load_scenario

SMOKE = "scenarios/short_smoke.toml"


@pytest.fixture(scope="module")
def classical_run():
    sc = load_scenario(SMOKE)
    return sc, oracle.run(sc, oracle.classical_gains(20, 20, 5, 30))


def test_classical_oracle_tracks_and_its_estimator_follows_the_plant(classical_run):
    sc, tr = classical_run
    assert len(tr["t"]) == sc.n_ticks
    # the estimator (odometry + 100 Hz fixes at gain 0.25) follows the true pose of P; the
    # slip noise (0.02 m/s in X, unseen by the wheels) makes it lag by about a millimetre
    est = np.hypot(tr["fw_x"] - tr["x"], tr["fw_y"] - tr["y"])
    assert est.max() < 2e-3
    # start-up: the reference leaves at 0.5 m/s from rest, e_x grows, then is pulled back
    peak = np.abs(tr["ex"]).max()
    assert 0.005 < peak < 0.05
    assert np.abs(tr["ex"][-200:]).max() < 0.3 * peak
    assert np.abs(tr["ey"]).max() < 0.005
    # torques never exceed the drive limit
    lim = sc.vehicle.torque_limit_nm
    assert np.abs(tr["tau_r"]).max() <= lim and np.abs(tr["tau_l"]).max() <= lim


def test_pose_fix_blending_and_encoder_wrap():
    sc = load_scenario(SMOKE)
    v = sc.vehicle
    ctl = oracle.FloatController(v, 1e-3, sc.segments, (0.0, 0.0, 0.0),
                                 oracle.classical_gains(20, 20, 5, 30))
    ctl.pose_fix(0.1, 0.0, 0.0)       # before tick 0: the start pose
    top = (1 << v.counter_bits) - 5
    ctl.tick(top, top)
    assert ctl.pose == (0.1, 0.0, 0.0)
    # both counters wrap forward by 10 counts: a straight 10-count step, not a huge jump back
    ctl.tick(5, 5)
    step = 10 * 2 * math.pi * v.wheel_radius_m / v.counts_per_rev
    assert ctl.pose[0] == pytest.approx(0.1 + step)
    ctl.pose_fix(0.2, 0.0, 0.0)       # later fixes are blended with the pose gain
    assert ctl.pose[0] == pytest.approx(0.1 + step + 0.25 * (0.2 - 0.1 - step))


def test_deviation_of_identical_runs_is_zero(classical_run):
    _, tr = classical_run
    d = oracle.deviation(tr, tr)
    assert d["pose_deviation_max_m"] == 0 and d["torque_deviation_max_nm"] == 0


def test_memoized_fuzzy_gains_are_exactly_the_evaluators():
    from lut_gen.mamdani import FIS
    from specfmt.fis_spec import load_spec
    fis = FIS.from_spec(load_spec("specs/paper_fis.toml"))
    g = oracle.fuzzy_gains(fis)
    rng = np.random.default_rng(7)
    pts = np.c_[rng.uniform(-0.25, 0.25, 120), rng.uniform(-0.25, 0.25, 120),
                rng.uniform(-math.pi, math.pi, 120)]
    pts[:60, :2] *= 0.02          # many points on the S plateau: the cache must hit
    pts = np.vstack([pts, pts[:10]])
    ref = fis.evaluate(np.abs(pts[:, 0]), np.abs(pts[:, 1]), pts[:, 2])
    got = np.array([g(*p) for p in pts])
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12)
    assert g.hits > 0 and g.misses > 0


def test_the_oracle_integrates_the_reference_the_firmware_receives():
    """figure8's 1/3 rad/s is 1365/4096 on the wire: the firmware integrates the segments as
    REF_SEG_A/B carry them, and so must the oracle's controller (the two robots end up
    5.8 mm apart at worst otherwise, and the oracle check fails)."""
    from firmware_py import config, reference, wire as fw_wire
    from hil.bus import wire
    from hil.run import session
    from specfmt.reference import Reference
    sc = load_scenario("scenarios/figure8.toml")
    ref = reference.Reference(config.FirmwareConfig(queue_depth=64))
    enc = wire.Encoder()
    for seq, seg in enumerate(sc.segments):
        a, b = session.segment_frames(enc, seq, seg)
        ref.on_seg_a(fw_wire.unpack(a.arbitration_id, a.data)[1])
        assert ref.on_seg_b(fw_wire.unpack(b.arbitration_id, b.data)[1])
    ref.start()
    sent = oracle.controller_for(sc, oracle.classical_gains(1, 1, 1, 1)).ref
    exact = Reference(sc.segments, sc.reference_origin())
    worst_sent = worst_exact = 0.0
    for k in range(1, 20001):                      # one loop and a half, 1 ms ticks
        assert ref.advance(1000) is not None
        if k % 100 == 0:
            x, y = ref.xr / 2 ** 32, ref.yr / 2 ** 32
            s, e = sent.at(k * 1e-3), exact.at(k * 1e-3)
            worst_sent = max(worst_sent, math.hypot(x - s.x, y - s.y))
            worst_exact = max(worst_exact, math.hypot(x - e.x, y - e.y))
    assert worst_sent < 1e-5           # the firmware's integrator against the float one
    assert worst_exact > 1e-3          # the quantization alone breaks the 1 mm check


def test_the_origin_as_sent_is_the_frames():
    from hil.bus import wire
    from hil.run import session
    enc = wire.Encoder()
    origin = (0.123456, -2.5, 2.967)
    _, sig = wire.decode(session.origin_frame(enc, origin))
    x, y, th = session.origin_as_sent(origin)
    assert (sig["X"], sig["Y"]) == (x, y) and abs(sig["TH"] - th) < 1e-12
    assert abs(th - 2.967) <= math.pi / 4096 and th != 2.967
