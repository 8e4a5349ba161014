"""The fast engine (hil.engine) against the reference in-process path (hil.run.inprocess with
firmware_py and plant_sim in Python): on every scenario, fuzzy and classical, the same
torque frames, the same firmware trace and the same plant trace, bit for bit (lockstep.c
does plant_sim's float operations in plant_sim's order: no tolerance is needed anywhere),
and the same run endings (faults, supervision stops, watchdog, counters).

Runs are cut to a few seconds: enough for every scenario's segments to start streaming,
its noise and pose fixes to act, and faults_demo's torque-limit drop (1.5 s) to hit."""
from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from hil import engine
from hil.run import runner
from hil.engine import native
from hil.run.fw_twin import shortened
from hil.run.classical import ScaledClassical

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = sorted((ROOT / "scenarios").glob("*.toml"))
DURATION_S = 2.0

pytestmark = pytest.mark.skipif(not native.available()[0],
                                reason="no gcc: the fast engine cannot be built")


@pytest.fixture(scope="module")
def artifact(paper_flut):
    return runner.load_artifact(paper_flut)     # with its bytes, for the C core


def _same(ref, fast):
    """Every difference between the two runs, as text ([] when bit for bit the same)."""
    (r0, fw0, pl0), (r1, fw1, pl1) = ref, fast
    bad = []
    if r0.torque_frames() != r1.torque_frames():
        bad.append(f"torque frames: {len(r0.torque_frames())} vs {len(r1.torque_frames())}")
    for what, a_tr, b_tr in (("firmware", fw0, fw1), ("plant", pl0, pl1)):
        if set(a_tr) != set(b_tr):
            bad.append(f"{what} columns differ")
            continue
        for k in a_tr:
            a, b = np.asarray(a_tr[k], dtype=float), np.asarray(b_tr[k], dtype=float)
            # bits, not values: NaN where NaN, -0.0 where -0.0
            if a.shape != b.shape or not np.array_equal(a.view(np.int64), b.view(np.int64)):
                bad.append(f"{what} trace column {k}")
    fw_ref = r0.fw
    for name in ("fault", "faults", "drops", "lost", "pose_rejected", "stop_result", "stopping",
                 "stop_periods", "state", "ticks"):
        want = getattr(fw_ref, name)
        got = getattr(r1.fw, name)
        if name == "stop_result":
            from firmware_c.binding import STOP_RESULTS
            got = STOP_RESULTS[got]
        if bool(want) != bool(got) if name == "stopping" else want != got:
            bad.append(f"firmware {name}: {want} vs {got}")
    if list(fw_ref.fault_history)[-8:] != list(r1.fw.fault_history):
        bad.append(f"fault history {fw_ref.fault_history} vs {r1.fw.fault_history}")
    s = r0.plant.summary()
    c = r1.result.counts
    for k in ("ticks", "misses", "watchdog_trips", "stale", "pose_outliers", "torque_limited_ticks"):
        if s[k] != c[k]:
            bad.append(f"plant {k}: {s[k]} vs {c[k]}")
    return bad


def _both(sc, mode, art):
    ref = runner.simulate(sc, mode, artifact=art, engine="reference")
    fast = runner.simulate(sc, mode, artifact=art, engine="fast")
    assert isinstance(fast[0], engine.FastRun)
    return ref, fast


@pytest.mark.parametrize("path", SCENARIOS, ids=lambda p: p.stem)
@pytest.mark.parametrize("mode", ("fuzzy", "classical"))
def test_every_scenario_bit_for_bit(path, mode, artifact):
    sc = shortened(runner.load_scenario(path), DURATION_S)
    ref, fast = _both(sc, mode, artifact)
    assert _same(ref, fast) == []
    assert len(fast[2]["t"]) == sc.n_ticks


def test_classical_at_other_gains(artifact):
    """The C core reads the scaled gains from the table's bytes (with_calibration)."""
    sc = shortened(runner.load_scenario(ROOT / "scenarios/lateral_offset.toml"), 1.5)
    art = ScaledClassical(artifact, (1.3, 2.0, 0.7, 1.1))
    ref, fast = _both(sc, "classical", art)
    assert _same(ref, fast) == []
    plain = runner.simulate(sc, "classical", artifact=artifact, engine="fast")
    assert plain[0].torque_frames() != fast[0].torque_frames()


def test_noise_mismatch_friction_and_disturbance(artifact):
    """The parts of the plant no shipped scenario has all at once: pose noise with latency,
    displacement noise, friction and a torque disturbance (RK4's general path), mass
    mismatch, an encoder jump the firmware faults on (then its supervised stop)."""
    from specfmt import scenario as s
    sc = shortened(runner.load_scenario(ROOT / "scenarios/paper_mixed.toml"), 1.5)
    sc = dataclasses.replace(
        sc, noise=s.Noise("displacement", 0.02, 0.7, start_s=0.1),
        friction=s.Friction(viscous_v=0.3, coulomb_v=0.2, coulomb_omega=0.01),
        torque=s.TorqueDisturbance(force_n=0.2, moment_amplitude_nm=0.05, period_s=0.3),
        mismatch=s.Mismatch(mass_kg=1.2, inertia_kgm2=0.9),
        pose_sensor=s.PoseSensor(rate_hz=50, noise_xy_m=0.004, noise_theta_rad=0.01,
                                 latency_ms=7, seed=3),
        faults=s.PlantFaults(encoder_jumps=(s.EncoderJump(at_s=0.8, counts=4000, wheel="left"),)))
    for mode in ("fuzzy", "classical"):
        ref, fast = _both(sc, mode, artifact)
        assert _same(ref, fast) == []
        assert ref[0].fw.faults >= 1                  # the jump was seen and stopped the run
        assert np.any(fast[1]["fault"] != 0)


def test_falls_back_where_it_cannot_carry_the_run(artifact, capsys):
    from hil.bus.faults import BusFaultSpec
    sc = shortened(runner.load_scenario(ROOT / "scenarios/short_smoke.toml"), 0.5)
    spec = BusFaultSpec(drop=0.05, seed=2)
    assert "bus faults" in engine.why_not(sc, artifact, faults=spec)
    assert "virtual" in engine.why_not(sc, artifact, link="virtual")
    assert "table bytes" in engine.why_not(sc, ScaledClassical(None, (1, 1, 1, 1), sc.vehicle))
    r, _, _ = runner.simulate(sc, "fuzzy", artifact=artifact, faults=spec, engine="fast")
    assert not isinstance(r, engine.FastRun) and r.messages
    assert "running on the reference engine" in capsys.readouterr().err
    assert engine.why_not(sc, artifact) == ""


def test_reference_poses_are_the_at_calls():
    """merge's reference poses, cached per reference, are Reference.at's at every tick."""
    from hil.report.trace import reference_poses
    sc = runner.load_scenario(ROOT / "scenarios/figure8.toml")
    ref, dt = sc.reference(), sc.control_period_s
    t = np.arange(0, 2500, 7) * dt
    want = [ref.at(float(x)) for x in t]
    for _ in range(2):                                  # computed, then from the cache
        xr, yr, thr = reference_poses(sc.reference(), t, dt)
        assert np.array_equal(xr, [w.x for w in want]) and np.array_equal(yr, [w.y for w in want])
        assert np.array_equal(thr, [w.theta for w in want])
    odd = t + dt / 3                                    # not whole ticks: at() itself
    assert np.array_equal(reference_poses(ref, odd, dt)[0], [ref.at(float(x)).x for x in odd])


def test_reference_poses_keep_signed_zeros_apart():
    """Two references equal under == but not bit for bit (0.0 and -0.0 in the origin and
    the rate) have their own poses, whichever a process computed first: the cache once
    answered the second with the first's (+0.0 where the poses are -0.0)."""
    from hil.report.trace import reference_poses
    from specfmt.reference import Reference, Segment
    dt, n = 0.001, 40
    t = np.arange(n) * dt
    pos = Reference((Segment(1.0, 0.5, 0.0),), (0.0, 0.0, 0.0))
    neg = Reference((Segment(1.0, 0.5, -0.0),), (0.0, -0.0, -0.0))
    assert pos.segments == neg.segments and pos.origin == neg.origin
    for first, second in ((pos, neg), (neg, pos)):
        reference_poses(first, t, dt)
        got = reference_poses(second, t, dt)
        want = second.tick_poses(dt, n)
        for g, w in zip(got, want):
            assert g.tobytes() == w.tobytes()
    assert np.signbit(neg.tick_poses(dt, n)[1][0])      # tick 0 holds the origin's -0.0


class _MutedTorque:
    """The firmware, but from plant tick `since` on its TORQUE_CMDs never reach the bus:
    what native.run's mute_torque_from does to the C core (tests only)."""

    def __init__(self, fw, since):
        self._fw, self._since, self.run = fw, since, None

    def __getattr__(self, name):
        return getattr(self._fw, name)

    def _out(self, frames):
        from firmware_py import wire
        if self.run is None or self.run.plant.plant.tick < self._since:
            return frames
        return [f for f in frames if f[0] != wire.TORQUE_CMD]

    def on_frame(self, *a):
        return self._out(self._fw.on_frame(*a))

    def on_timer(self, *a):
        return self._out(self._fw.on_timer(*a))


def test_a_firmware_that_stops_answering_ends_the_same(artifact, monkeypatch):
    """From tick 300 on no TORQUE_CMD reaches the plant: every tick after it is the plant's
    lockstep timeout (a miss; the drive's watchdog trips), with the firmware's timer run in
    the wait. Both engines run it to the same end, with the same traces, frames and
    counters."""
    import functools

    from hil.run import setup
    since = 300
    sc = shortened(runner.load_scenario(ROOT / "scenarios/short_smoke.toml"), 0.8)
    made = []
    make_fw, make_run = setup.make_firmware, setup.make_run

    def muted_fw(*a, **kw):
        fw, key = make_fw(*a, **kw)
        made.append(_MutedTorque(fw, since))
        return made[-1], key

    def bound_run(sc, fw, *a, **kw):
        fw.run = make_run(sc, fw, *a, **kw)
        return fw.run

    with monkeypatch.context() as m:
        m.setattr(setup, "make_firmware", muted_fw)
        m.setattr(setup, "make_run", bound_run)
        ref = runner.simulate(sc, "fuzzy", artifact=artifact, engine="reference")
    with monkeypatch.context() as m:
        m.setattr(native, "run", functools.partial(native.run, mute_torque_from=since))
        fast = runner.simulate(sc, "fuzzy", artifact=artifact, engine="fast")
    assert made and isinstance(fast[0], engine.FastRun)
    assert _same(ref, fast) == []
    counts = fast[0].result.counts
    assert counts["ticks"] == sc.n_ticks and counts["misses"] == sc.n_ticks - since
    assert counts["watchdog_trips"] == 1 and len(fast[0].torque_frames()) == since
    assert np.all(fast[2]["missed"][since + 1:] == 1) and not np.any(fast[2]["missed"][:since])


def test_a_supervision_stop_ends_the_same(artifact):
    """heading_opp's fuzzy run loses its path (TRACKING_LOST at ~3.5 s), then brakes to a
    controlled stop: the same fault, stop and traces on both engines."""
    from firmware_py.codes import FAULT_TRACKING_LOST
    sc = shortened(runner.load_scenario(ROOT / "scenarios/heading_opp.toml"), 4.5)
    ref, fast = _both(sc, "fuzzy", artifact)
    assert _same(ref, fast) == []
    assert ref[0].fw.fault_history[:1] == [FAULT_TRACKING_LOST]
    assert ref[0].fw.stop_result or ref[0].fw.stopping        # the controlled stop ran


def test_compare_matched_effort_search_is_the_same_on_both_engines(artifact):
    """hil compare's in-process classical runs at other scales (its matched-effort search;
    the front runs the same calls): the same scales, efforts and trace on both engines."""
    from hil.report import metrics
    from hil.studies.compare import matched_effort
    sc = shortened(runner.load_scenario(ROOT / "scenarios/short_smoke.toml"), 0.4)
    fz = runner.simulate_trace(sc, artifact=artifact, engine="fast")
    target = metrics.effort(fz["tau_r"], fz["tau_l"], sc.control_period_s)["effort_int_tau2"]
    got = {}
    for eng in ("reference", "fast"):
        s, tr, e, history = matched_effort(sc, target, artifact, engine=eng)
        got[eng] = (s, e, history, {k: np.asarray(tr[k]).tobytes() for k in tr})
    assert got["reference"] == got["fast"]
    assert got["fast"][0] is not None and len(got["fast"][2]) >= 2
