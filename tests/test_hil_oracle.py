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


def test_the_pose_gate_rejects_outliers_and_a_run_of_them_is_pose_lost():
    """As firmware_py.pose: a fix farther than pose_gate_mm from the estimate in x or y is
    not fused (faults_demo's 0.3 m outliers moved the float robot by 31 mm before); the
    pose_gate_limit-th in a row is POSE_LOST, zero torque from then on."""
    from firmware_py.config import FirmwareConfig
    cfg = FirmwareConfig()
    sc = load_scenario(SMOKE)
    ctl = oracle.FloatController(sc.vehicle, 1e-3, sc.segments, (0.0, 0.0, 0.0),
                                 oracle.classical_gains(20, 20, 5, 30))
    assert ctl.est.gate_m == cfg.pose_gate_mm / 1000 and ctl.est.gate_limit == cfg.pose_gate_limit
    ctl.tick(0, 0)
    off = ctl.est.gate_m + 1e-3
    ctl.pose_fix(off, 0.0, 0.0)
    assert ctl.pose == (0.0, 0.0, 0.0) and ctl.rejected == 1 and ctl.pend is None
    ctl.pose_fix(off - 2e-3, 0.0, 0.0)            # inside the gate: fused, the run of outliers ends
    assert ctl.pose[0] == pytest.approx(0.25 * (off - 2e-3)) and ctl.outliers == 0
    for _ in range(ctl.est.gate_limit):
        assert not ctl.fault
        ctl.pose_fix(0.0, -off, 0.0)
    assert ctl.fault == oracle.FAULT_POSE_LOST and ctl.rejected == 1 + ctl.est.gate_limit
    assert ctl.tick(0, 0) == (0.0, 0.0)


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


def _table_gains(artifact, scale=1.0):
    """The firmware's table read in float: a gain function as cheap as the FIS is slow."""
    q = 65536.0

    def gains(ex, ey, eth):
        k = artifact.gains(abs(round(ex * q)), abs(round(ey * q)), round(eth * q))
        return tuple(scale * v / q for v in k)
    return gains


@pytest.mark.parametrize("name, ticks, lo, hi", [("heading_opp", 3600, 3e-4, math.inf),
                                                 ("short_smoke", 2000, 0.0, 1e-5)])
def test_where_the_float_loop_lost_its_path_a_billionth_moves_it(paper_artifact, name, ticks,
                                                                 lo, hi):
    """Why hil compare does not hold a run whose float loop ends in TRACKING_LOST to the 1 mm
    bound: heading_opp's fuzzy loop (the robot spinning with its torques saturated until
    TRACKING_LOST at ~3.5 s) moves its own robot by a third of the bound and more (1.1 mm
    measured) when every gain is multiplied by 1 + 1e-9, where a tracking run moves by
    micrometres. No arithmetic is that close to the float one."""
    sc = load_scenario(f"scenarios/{name}.toml")
    base = oracle.run(sc, _table_gains(paper_artifact), n_ticks=ticks)
    bent = oracle.run(sc, _table_gains(paper_artifact, 1 + 1e-9), n_ticks=ticks)
    moved = oracle.deviation(base, bent)["pose_deviation_max_m"]
    assert lo < moved < hi
    lost = name == "heading_opp"
    assert (base["fault"][-1] == oracle.FAULT_TRACKING_LOST) == lost


def test_the_float_oracle_runs_without_the_runner():
    """The oracle stands beside the runs, not above them: running it (as hil compare's worker
    does) loads neither the runner nor the in-process loop (test_fw_config_scenario checks
    that it reads the firmware's defaults and codes)."""
    import subprocess
    import sys
    code = ("import sys; "
            f"from {oracle.__name__} import controller_for, classical_gains; "
            "from specfmt.scenario import load_scenario; "
            f"controller_for(load_scenario({SMOKE!r}), classical_gains(20, 20, 5, 30)); "
            "sys.exit(sorted(m for m in sys.modules if m in ('hil.run.runner', 'hil.run.inprocess')) or 0)")
    done = subprocess.run([sys.executable, "-c", code], timeout=120, capture_output=True, text=True,
                          check=False)
    assert done.returncode == 0, done.stderr
