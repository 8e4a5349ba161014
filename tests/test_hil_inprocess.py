"""The in-process lockstep loop: the integer firmware against the plant, deterministic to
the byte, through a plain FIFO and through python-can's virtual bus; and the fixed-point
firmware against the float oracle."""
import numpy as np
import pytest

from hil.report import buslog
from hil.run import classical, inprocess, runner
from hil.studies import oracle
from specfmt.scenario import load_scenario

SMOKE = "scenarios/short_smoke.toml"
CLASSICAL = (20.0, 20.0, 5.0, 30.0)


@pytest.fixture(scope="module")
def smoke():
    return load_scenario(SMOKE)


@pytest.fixture(scope="module")
def classical_art(smoke):
    return classical.ScaledClassical(None, CLASSICAL, vehicle=smoke.vehicle)


@pytest.fixture(scope="module")
def classical_direct(smoke, classical_art):
    return runner.simulate(smoke, "classical", artifact=classical_art, link="direct")


def test_lockstep_run_is_complete_and_byte_identical_run_to_run(smoke, classical_art,
                                                                 classical_direct):
    r1, fw1, pl1 = classical_direct
    r2, _, _ = runner.simulate(smoke, "classical", artifact=classical_art, link="direct")
    t1, t2 = r1.torque_frames(), r2.torque_frames()
    assert len(t1) == smoke.n_ticks          # one TORQUE_CMD per tick, none missed
    assert t1 == t2
    assert len(fw1["tick"]) == len(pl1["tick"]) == smoke.n_ticks
    assert int(pl1["missed"].sum()) == 0
    assert r1.fw.fault_history == []
    # every reference segment was queued
    assert r1.next_seg == len(smoke.segments)


def test_virtual_bus_gives_the_same_torque_bytes_as_the_fifo(smoke, classical_art,
                                                             classical_direct):
    rv, _, _ = runner.simulate(smoke, "classical", artifact=classical_art, link="virtual")
    assert rv.torque_frames() == classical_direct[0].torque_frames()


def test_recorded_frames_decode_to_the_traced_torques(classical_direct):
    r, fw, _ = classical_direct
    tau = buslog.torques(r.messages)
    # the trace holds Q16 N*m, the wire mN*m rounded: they agree to half a mN*m
    np.testing.assert_allclose(tau[:, 0], fw["tau_r"] / 65536, atol=0.5e-3 + 1e-9)
    np.testing.assert_allclose(tau[:, 1], fw["tau_l"] / 65536, atol=0.5e-3 + 1e-9)


def test_fixed_point_classical_stays_within_a_millimetre_of_the_float_oracle(smoke,
                                                                            classical_direct):
    from hil.report import trace as trace_mod
    _, fw, pl = classical_direct
    fixed = trace_mod.merge(fw, pl, smoke.reference(), smoke.control_period_s)
    flt = oracle.run(smoke, oracle.classical_gains(*CLASSICAL))
    d = oracle.deviation(fixed, flt)
    assert d["ticks"] == smoke.n_ticks
    assert d["pose_deviation_max_m"] < 1e-3
    # the commands track each other closely apart from start-up transients
    assert d["torque_deviation_rms_nm"] < 1.0


def test_scaled_classical_gains_change_the_run(smoke, classical_direct):
    art = classical.ScaledClassical(None, tuple(2 * g for g in CLASSICAL), vehicle=smoke.vehicle)
    r, fw, _ = runner.simulate(smoke, "classical", artifact=art, link="direct")
    assert fw["kx"][0] == 40 * 65536 and fw["kd"][0] == 60 * 65536
    assert r.torque_frames() != classical_direct[0].torque_frames()




def test_fixed_point_fuzzy_against_the_float_fuzzy_oracle(smoke, paper_artifact):
    from lut_gen.mamdani import FIS
    from specfmt.fis_spec import load_spec

    from hil.report import trace as trace_mod
    r, fw, pl = runner.simulate(smoke, "fuzzy", artifact=paper_artifact)
    assert r.fw.fault_history == []
    fixed = trace_mod.merge(fw, pl, smoke.reference(), smoke.control_period_s)
    fis = FIS.from_spec(load_spec("specs/paper_fis.toml"))
    # the first 1.5 s (start-up transient, the straight and the ramp into the arc) keeps
    # the test quick; the FIS runs every tick
    flt = oracle.run(smoke, oracle.fuzzy_gains(fis), n_ticks=1500)
    d = oracle.deviation(fixed, flt)
    assert d["ticks"] == 1500
    assert d["pose_deviation_max_m"] <= 1e-3          # the target: 1 mm
    # tables hold the gains to < 1 % of their range (lut-gen's tolerance); allow the
    # deviation a closed loop adds on top
    ranges = {o.name: o.hi - o.lo for o in fis.outputs}
    for k, dev in d["gain_deviation_max"].items():
        assert dev < 0.1 * ranges[k], k
    # and the fuzzy gains really moved (this is not the classical run again)
    assert np.ptp(fixed["kx"]) > 0.5
