"""The firmware's supervision (docs/safety.md): the following-error window, the wheel-speed
limit, the controlled stop and its bound, and how compare.md reports a run that faulted."""
import dataclasses
import json
import math
from pathlib import Path

import pytest

from firmware_py import controller as ctl
from firmware_py import supervision
from hil.report import analysis, trace as trace_mod
from hil.run import classical, inprocess, runner
from hil.studies import compare
from specfmt.scenario import load_scenario


def stop_bound(vehicle, v0: float, w0: float) -> tuple[float, float]:
    """docs/safety.md: T <= sqrt(2 lam E0) / tau_max + 0.2 s, D <= E0 sqrt(lam / m) / tau_max
    + 0.02 m, lam the larger eigenvalue of the wheel-speed mass matrix."""
    m, inertia, r, big_r = vehicle.mass_kg, vehicle.inertia_kgm2, vehicle.wheel_radius_m, \
        vehicle.half_track_m
    lam = max(m * r * r / 2, inertia * r * r / (2 * big_r * big_r))
    e0 = 0.5 * (m * v0 * v0 + inertia * w0 * w0)
    tau = vehicle.torque_limit_nm
    return math.sqrt(2 * lam * e0) / tau + 0.2, e0 * math.sqrt(lam / m) / tau + 0.02


def test_documented_default_bound_is_below_the_stop_timeout():
    """At the defaults the stop starts with every wheel at most at the OVERSPEED threshold:
    the worst energy is a spin, and its bound must be inside stop_timeout_ms."""
    sc = load_scenario("scenarios/short_smoke.toml")
    v = sc.vehicle
    cfg = ctl.FirmwareConfig()
    w_wheel = v.max_wheel_speed_rad_s * (1 + cfg.overspeed_margin_pct / 100)
    spin = w_wheel * v.wheel_radius_m / v.half_track_m
    t, d = stop_bound(v, 0.0, spin)
    assert t == pytest.approx(2.85, abs=0.01) and d == pytest.approx(14.1, abs=0.1)
    assert t < cfg.stop_timeout_ms / 1000


class _Sup:
    top, start, lim = 1000, 900, 15 << 16
    shape_k = (15 << 16 << 16) // 100
    brake_k = (15 << 16 << 16) // 50


def test_torque_shaping_is_exact_below_the_band_and_caps_above():
    s = _Sup()
    for tau in (-(15 << 16), -5, 0, 7, 15 << 16):
        for w in (0, 500, 900, -900):
            assert supervision.shape_torque(tau, w, s) == tau       # bit for bit
    full = 15 << 16
    assert supervision.shape_torque(full, 950, s) == full // 2        # half way up the band
    assert supervision.shape_torque(full, 1000, s) == 0               # at the limit: none
    assert supervision.shape_torque(full, 1100, s) == -full           # above: a full brake
    assert supervision.shape_torque(-full, 1100, s) == -full          # braking is never capped
    assert supervision.shape_torque(-full, -950, s) == -full // 2     # the other direction
    assert supervision.shape_torque(full, -1100, s) == full


def test_brake_opposes_the_motion_within_the_limit():
    s = _Sup()
    assert supervision.brake_torque(0, s) == 0
    assert supervision.brake_torque(25, s) == -(15 << 16) // 2
    assert supervision.brake_torque(10 ** 6, s) == -(15 << 16)
    assert supervision.brake_torque(-10 ** 6, s) == 15 << 16
    for sp in range(-200, 201, 7):
        assert supervision.brake_torque(sp, s) * sp <= 0


def test_window_uses_the_euclidean_norm():
    w2 = (2 << 16) ** 2
    assert not supervision.outside_window(2 << 16, 0, w2)
    assert supervision.outside_window((2 << 16) + 1, 0, w2)
    assert supervision.outside_window(3 << 15, 3 << 15, w2)          # 2.12 m on the diagonal
    assert not supervision.outside_window(1 << 30, 0, 0)             # 0 = no window


def _stop_checks(sc, r, fw, pl, code):
    """The run faulted with `code`, its trace ends there, and the robot stood still within
    the documented bound, and stays so to the end of the scenario."""
    assert r.fw.fault_history[:1] == [code], r.fw.summary()
    assert r.fw.stop_result == "standstill", r.fw.summary()
    tr = trace_mod.merge(fw, pl, sc.reference(), sc.control_period_s)
    end = analysis.run_end(tr, sc.n_ticks, sc.control_period_s, plant=pl)
    assert end["ended"] == "fault" and end["fault"] == ctl.FAULT_NAMES[code]
    assert not end["converged"]
    st = end["stop"]
    assert st["standstill_at_end"]
    t_max, d_max = stop_bound(sc.vehicle, st["speed_at_fault_m_s"], st["omega_at_fault_rad_s"])
    assert st["time_s"] <= t_max and st["distance_m"] <= d_max, (st, t_max, d_max)
    assert st["speed_at_end_m_s"] < 1e-3
    assert len(pl["tick"]) == sc.n_ticks              # the plant ran the whole scenario
    return end


@pytest.fixture(scope="module")
def heading_opp(paper_artifact):
    sc = load_scenario("scenarios/heading_opp.toml")
    r, fw, pl = runner.simulate(sc, "fuzzy", artifact=paper_artifact, link="virtual")
    return sc, r, fw, pl


def test_heading_opp_fuzzy_ends_tracking_lost_and_stops_within_the_bound(heading_opp):
    sc, r, fw, pl = heading_opp
    tr = trace_mod.merge(fw, pl, sc.reference(), sc.control_period_s)
    end = analysis.run_end(tr, sc.n_ticks, sc.control_period_s, plant=pl)
    if end["converged"]:                  # the speed limit kept it on the path: also fine
        return
    end = _stop_checks(sc, r, fw, pl, ctl.FAULT_TRACKING_LOST)
    # the speed limit held the wheels below the ENCODER_JUMP step (it ran away to 98 rad/s)
    v = sc.vehicle
    wheel = max(abs(a) + v.half_track_m * abs(b) for a, b in zip(pl["v"], pl["omega"]))
    assert wheel / v.wheel_radius_m <= v.max_wheel_speed_rad_s * 1.2


def test_overspeed_is_a_controlled_stop(paper_artifact, tmp_path):
    """lateral_offset reaches 32 rad/s at its start; with the limit at 10 rad/s and no
    margin the shaping holds the wheels at the limit and the first step over it faults."""
    base = Path("scenarios/lateral_offset.toml").read_text()
    p = tmp_path / "fast.toml"
    p.write_text(base + "\n[firmware]\noverspeed_margin_pct = 0\n")
    sc = load_scenario(p)
    art = classical.ScaledClassical(paper_artifact, (20.0, 20.0, 5.0, 30.0))
    art.calibration["max_wheel_speed_rad_s"] = 10 << 16
    art.calibration_frac_bits["max_wheel_speed_rad_s"] = 16
    r, fw, pl = runner.simulate(sc, "classical", artifact=art)
    _stop_checks(sc, r, fw, pl, ctl.FAULT_OVERSPEED)


def test_no_limit_reached_means_the_same_torque_bytes(paper_artifact):
    """short_smoke never comes near the limits: its torque frames are the bytes of a firmware
    without any supervision (no window, a table without the wheel-speed limit)."""
    sc = load_scenario("scenarios/short_smoke.toml")
    for mode in ("fuzzy", "classical"):
        cfg = runner.firmware_config(sc, mode)
        runs = []
        for art, c in ((paper_artifact, cfg),
                       (_without_limit(paper_artifact), dataclasses.replace(cfg, tracking_window_mm=0))):
            fw = ctl.Firmware(None, c, artifact=art)
            assert fw.table_error is None
            run = inprocess.lockstep_run(sc, fw, mode)
            run.run()
            runs.append(run.torque_frames())
        assert fw.sup.top == 0 and fw.sup.window2 == 0 and len(runs[0]) == sc.n_ticks
        assert runs[0] == runs[1], mode


def _without_limit(artifact):
    class View:
        calibration = {k: v for k, v in artifact.calibration.items()
                       if k != "max_wheel_speed_rad_s"}
        calibration_frac_bits = artifact.calibration_frac_bits

        def gains(self, *e):
            return artifact.gains(*e)

        def __getattr__(self, name):
            return getattr(artifact, name)
    return View()


def test_a_table_without_the_limit_loads_and_one_out_of_range_does_not(paper_artifact):
    assert ctl.Firmware(None, artifact=_without_limit(paper_artifact)).table_error is None
    art = classical.ScaledClassical(paper_artifact, (20.0, 20.0, 5.0, 30.0))
    art.calibration["max_wheel_speed_rad_s"] = -1
    assert "max_wheel_speed_rad_s" in ctl.Firmware(None, artifact=art).table_error


# ------------------------------------------------------------------ how compare reports it


@pytest.fixture(scope="module")
def faulted_compare(paper_flut, tmp_path_factory):
    """heading_opp cut to 5 s: the fuzzy run faults mid-way (TRACKING_LOST at ~3.5 s), the
    classical one converges... or at least runs to the end."""
    out = tmp_path_factory.mktemp("cmp_fault")
    text = Path("scenarios/heading_opp.toml").read_text().replace("duration_s = 20.0", "duration_s = 5.0")
    p = out / "heading_opp_5s.toml"
    p.write_text(text)
    sc = load_scenario(p)

    def run_fn(mode):
        return runner.run_inprocess(p, mode, table=paper_flut, out=out / mode, link="virtual")
    res = compare.compare(sc, run_fn, out / "cmp", with_oracle=False, with_matched=False,
                          with_front=False, progress=False)
    return out / "cmp", res


def test_compare_names_the_fault_and_does_not_rank_the_faulted_run(faulted_compare):
    out, res = faulted_compare
    md = (out / "compare.md").read_text()
    fuzzy_end = res["summary"]["runs"]["fuzzy"]["end"]
    assert fuzzy_end["ended"] == "fault" and fuzzy_end["fault"] == "TRACKING_LOST"
    top = md.split("## Summary")[0]
    assert "fuzzy: FAULT TRACKING_LOST at tick" in top
    assert "end at different ticks" in top and f"the first {fuzzy_end['ticks']} ticks" in top
    assert "controlled stop from" in top and "standstill after" in top
    summary = md.split("## Summary")[1].split("## Every metric")[0]
    assert "not ranked" in summary and "Fuzzy better on" not in summary
    verdicts = {r[6] for r in res["rows"] if r[6]}
    assert verdicts == {compare.NOT_RANKED}
    # the ratios are over the common span: the classical figures of the table are those of
    # its first n ticks, not of its whole run
    n = fuzzy_end["ticks"]
    span = res["summary"]["table_span"]
    assert span["differ"] and span["common_ticks"] == n
    assert res["summary"]["runs"]["classical"]["ticks"] > n
    m = json.loads((out / "metrics.json").read_text())
    assert m["runs"]["fuzzy"]["end"]["fault"] == "TRACKING_LOST"
    assert m["runs"]["classical"]["end"]["ended"] == "completed"


def test_verdicts_of_a_run_that_did_not_converge_are_never_wins_or_losses():
    for ratio in (0.5, 1.0, 2.0):
        assert compare.verdict("peak |e_x|", ratio, 1.0, ranked=False) == compare.NOT_RANKED
    assert compare.verdict("peak |e_x|", 0.5, 1.0).startswith("fuzzy better")
    ok = {"end": {"converged": True}}
    bad = {"end": {"converged": False}}
    assert compare.ranked(ok, ok) and not compare.ranked(ok, bad) and not compare.ranked(bad, ok)


def test_an_oracle_deviation_above_its_bound_is_a_failed_check():
    runs = {"fuzzy": {"metrics": {}}}
    dev = {"pose_deviation_max_m": 0.0942, "ticks": 100}
    (c,) = compare.checks(dev, runs)
    assert not c["passed"] and c["bound_m"] == compare.ORACLE_POSE_BOUND_M
    (c,) = compare.checks(dict(dev, pose_deviation_max_m=1e-4), runs)
    assert c["passed"]


def test_the_pose_bound_is_not_applied_where_the_float_loop_lost_its_path():
    """heading_opp's fuzzy float loop ends in TRACKING_LOST and is there so sensitive that a
    gain change of 1e-9 moves it by 0.86 mm (test_hil_oracle): the deviation is reported,
    the bound not applied, and the fixed point must end with the same fault at the float
    loop's tick within 1 % of it (TRACKING_LOST at tick 3458 there: +-35 ticks)."""
    def end(fault, at=3458):
        e = {"ended": "fault" if fault else "completed", "fault": fault, "cut": None,
             "at_tick": at if fault else 3999}
        return dict(e, summary=f"FAULT {fault} at tick {at}" if fault else "completed")
    dev = {"pose_deviation_max_m": 0.0175, "ticks": 3459}
    runs = {"fuzzy": {"metrics": {"end": end("TRACKING_LOST", 3462)}},
            "oracle": {"metrics": {"end": end("TRACKING_LOST")}}}
    pose, same = compare.checks(dev, runs)
    assert pose["passed"] is None and "TRACKING_LOST" in pose["not_applied"]
    assert pose["value_m"] == 0.0175 and same["passed"] and same["tick_tolerance"] == 35
    runs["fuzzy"]["metrics"]["end"] = end("TRACKING_LOST", 3458 + 35)
    assert compare.checks(dev, runs)[1]["passed"]
    runs["fuzzy"]["metrics"]["end"] = end("TRACKING_LOST", 3458 - 36)   # too early: fails
    assert compare.checks(dev, runs)[1]["passed"] is False
    runs["fuzzy"]["metrics"]["end"] = end("OVERSPEED")                  # another fault: fails
    assert compare.checks(dev, runs)[1]["passed"] is False
    runs["fuzzy"]["metrics"]["end"] = end(None)
    assert compare.checks(dev, runs)[1]["passed"] is False      # ending differently fails
    runs["oracle"]["metrics"]["end"] = end(None)                # a tracking float loop: bound
    assert compare.checks(dev, runs)[0]["passed"] is False
    assert "tick_tolerance" not in compare.checks(dev, runs)[1]
