"""The sweep engine (hil.studies.sweep): case generation, effort matching, serial and Dask
execution, failure rows, interrupt, report. The closed loop here is a small analytic
stand-in (below, this file only) so these tests are fast and exact; tests/test_sweep_real.py
runs the real firmware against the plant."""
from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest

from hil.commands import sweep as cmd_sweep
from hil.report import trace
from hil.run import classical
from hil.studies import sweep, sweep_cases, sweep_report, sweep_rows
from hil.errors import UserError
from specfmt.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent
SMOKE = str(ROOT / "scenarios" / "short_smoke.toml")


def standin(scenario, gains):
    """Errors decay from the scenario's start offsets at a rate set by the gains, the noise
    adds a triangular e_x; torque = gain * error, clipped at the drive limit. Classical:
    rate and torque scale with the gains (so effort rises with the scale); fuzzy: a gain
    that grows with |e| (a crude gain schedule). mismatch.m > 1.5 "diverges" (raises)."""
    if scenario.mismatch.mass_kg > 1.5:
        raise RuntimeError(f"stand-in diverged at mass factor {scenario.mismatch.mass_kg:.3f}")
    dt = scenario.control_period_s
    n = scenario.n_ticks
    t = np.arange(n) * dt
    st = scenario.start
    noise = np.array([scenario.noise.value(x) for x in t]) if scenario.noise else np.zeros(n)
    if gains is None:
        k = 0.5 * (1.0 + np.abs(st.e_y) + np.abs(st.e_theta))
        gain_scale = k
    else:
        k = gains[3] / 30.0
        gain_scale = k
    decay = np.exp(-3.0 * k * t)
    ex = st.e_x * decay + 0.2 * noise / (1.0 + k)
    ey = st.e_y * decay
    eth = st.e_theta * decay
    lim = scenario.vehicle.torque_limit_nm
    tau_r = np.clip(20.0 * gain_scale * (ex + ey) + 0.3, -lim, lim)
    tau_l = np.clip(20.0 * gain_scale * (ex - ey + eth) + 0.3, -lim, lim)
    tr = {c: np.zeros(n) for c in trace.COLUMNS}
    tr.update(t=t, ex=ex, ey=ey, eth=eth, tau_r=tau_r, tau_l=tau_l,
              kx=np.full(n, 20.0 * gain_scale), ky=np.full(n, 20.0 * gain_scale),
              kth=np.full(n, 5.0 * gain_scale), kd=np.full(n, 30.0 * gain_scale))
    return tr


class Interrupting:
    """A stand-in that presses Ctrl-C on its n-th run."""

    def __init__(self, n):
        self.n = n
        self.calls = 0

    def __call__(self, scenario, gains):
        self.calls += 1
        if self.calls == self.n:
            raise KeyboardInterrupt
        return standin(scenario, gains)


VARY = "start.e_y=-0.3:0.3,start.e_theta=-1:1,noise.amplitude=0:0.05,mismatch.m=0.8:1.2"


PAPER = (20.0, 20.0, 5.0, 30.0)     # the stand-in's scale-1 classical gains


def settings(simulate=standin, scales="0.25:4:5"):
    return sweep.Settings(scenario_path=SMOKE, simulate=simulate,
                          scales=cmd_sweep.parse_scales(scales), classical=PAPER, duration_s=1.0)


def run(tmp_path, name, cases, client=None, simulate=standin, report=False):
    out = tmp_path / name
    sweep.sweep(settings(simulate), cases, out, client=client, progress=False,
                meta={"scenario": "short_smoke"}, report=report)
    return out


# ---------------------------------------------------------------- user input


def test_parse_scales_geometric_and_errors():
    s = cmd_sweep.parse_scales("0.25:4:5")
    assert s == pytest.approx((0.25, 0.5, 1.0, 2.0, 4.0))
    for bad in ("1:2", "a:b:3", "2:1:3", "0:1:3", "1:2:1"):
        with pytest.raises(UserError, match="--classical-scale"):
            cmd_sweep.parse_scales(bad)


def test_parse_vary_names_and_errors():
    v = sweep_cases.parse_vary("start.e_y=-0.5:0.5, noise.period=1:3")
    assert v == {"start.e_y": (-0.5, 0.5), "noise.period": (1.0, 3.0)}
    with pytest.raises(UserError, match="unknown field 'start.ey'"):
        sweep_cases.parse_vary("start.ey=0:1")
    with pytest.raises(UserError, match="A <= B"):
        sweep_cases.parse_vary("start.e_y=1:0")
    with pytest.raises(UserError, match="two numbers"):
        sweep_cases.parse_vary("start.e_y=0:x")
    with pytest.raises(UserError, match="twice"):
        sweep_cases.parse_vary("start.e_y=0:1,start.e_y=0:2")


# ---------------------------------------------------------------- cases


def test_cases_reproducible_and_in_range():
    vary = sweep_cases.parse_vary(VARY)
    a = sweep_cases.make_cases(6, 7, vary)
    assert a == sweep_cases.make_cases(6, 7, vary)
    assert a != sweep_cases.make_cases(6, 8, vary)
    # case i does not depend on how many cases there are
    assert sweep_cases.make_cases(3, 7, vary) == a[:3]
    for c in a:
        for name, value in c.values:
            lo, hi = vary[name]
            assert lo <= value <= hi
    assert len({c.pose_seed for c in a}) == len(a)


def test_apply_case_sets_fields():
    sc = load_scenario(SMOKE)
    case = sweep_cases.Case(0, 123, (("noise.period", 0.7), ("start.e_y", 0.2), ("mismatch.m", 1.1)))
    got = sweep_cases.apply_case(sc, case, duration_s=0.5)
    assert got.noise.period_s == 0.7 and got.noise.amplitude == sc.noise.amplitude
    assert got.start.e_y == 0.2 and got.mismatch.mass_kg == 1.1
    assert got.pose_sensor.seed == 123
    assert got.n_ticks == 500
    assert got.plant_vehicle().mass_kg == pytest.approx(1.1 * sc.vehicle.mass_kg)


def test_apply_case_without_noise_table_is_a_user_error():
    sc = load_scenario(ROOT / "scenarios" / "lateral_offset.toml")
    assert sc.noise is None
    with pytest.raises(UserError, match="no \\[disturbance.noise\\]"):
        sweep_cases.apply_case(sc, sweep_cases.Case(0, 1, (("noise.amplitude", 0.1),)))


# ---------------------------------------------------------------- effort matching


def test_match_effort_converges_within_tolerance():
    calls = []

    def effort_at(s):
        calls.append(s)
        return 3.0 + 10.0 * s ** 1.7, s

    target = effort_at(1.37)[0]
    calls.clear()
    s, e, payload, n = classical.match_effort(effort_at, target, 0.25, 4.0, tol=0.01)
    assert abs(e / target - 1) <= 0.01
    assert payload == s and n == len(calls)
    # widening the bracket when the target lies outside it
    s2, e2, _, _ = classical.match_effort(effort_at, effort_at(9.0)[0], 0.25, 4.0, tol=0.001)
    assert s2 == pytest.approx(9.0, rel=0.002)


def test_match_effort_reports_unreachable_effort():
    def capped(s):                       # a torque limit caps the effort at 5
        return min(5.0, s), None

    with pytest.raises(classical.MatchError, match="still below"):
        classical.match_effort(capped, 50.0, 0.25, 4.0)

    def floor(s):                        # feed-forward alone already costs 2
        return 2.0 + s, None

    with pytest.raises(classical.MatchError, match="still above"):
        classical.match_effort(floor, 1.0, 0.25, 4.0)


# ---------------------------------------------------------------- the sweep


def test_sweep_rows_and_report(tmp_path):
    cases = sweep_cases.make_cases(3, 1, sweep_cases.parse_vary("start.e_y=-0.3:0.3,start.e_theta=-1:1"))
    out = run(tmp_path, "a", cases, report=True)
    rows = sweep_rows.read_rows(out / "runs.csv")
    # per case: fuzzy, paper, 5 front scales, matched
    assert len(rows) == 3 * 8
    assert [r["role"] for r in rows[:8]] == ["fuzzy", "paper"] + ["front"] * 5 + ["matched"]
    assert not any(r["error"] for r in rows)
    fz = {r["case"]: r for r in rows if r["role"] == "fuzzy"}
    for r in rows:
        if r["role"] == "matched":
            ratio = r[sweep_rows.EFFORT] / fz[r["case"]][sweep_rows.EFFORT]
            assert abs(ratio - 1) <= 0.01
            assert r["match.effort_ratio"] == pytest.approx(ratio)
            assert r["kd"] == pytest.approx(30 * r["scale"])
        if r["role"] == "paper":
            assert (r["kc_x"], r["kc_y"], r["kc_th"], r["kd"]) == (20, 20, 5, 30)
            # judged by the fuzzy run's settling band
            assert r["tracking.e_y.band"] == fz[r["case"]]["tracking.e_y.band"]
    text = (out / "summary.md").read_text()
    assert "matched effort" in text and "cases: 3, runs: 24, failed runs: 0" in text
    assert (out / "pareto.png").stat().st_size > 1000
    assert (out / "roa.png").stat().st_size > 1000


def test_same_seed_same_bytes(tmp_path):
    vary = sweep_cases.parse_vary(VARY)
    a = run(tmp_path, "a", sweep_cases.make_cases(3, 5, vary))
    b = run(tmp_path, "b", sweep_cases.make_cases(3, 5, vary))
    c = run(tmp_path, "c", sweep_cases.make_cases(3, 6, vary))
    assert (a / "runs.csv").read_bytes() == (b / "runs.csv").read_bytes()
    summary = [sweep_report.summary_lines(sweep_rows.read_rows(d / "runs.csv"), {}, True) for d in (a, b)]
    assert summary[0] == summary[1]
    assert (a / "runs.csv").read_bytes() != (c / "runs.csv").read_bytes()


def test_failing_case_is_a_row_and_the_sweep_goes_on(tmp_path):
    cases = [sweep_cases.Case(0, 11, (("mismatch.m", 1.0),)),
             sweep_cases.Case(1, 12, (("mismatch.m", 2.0),)),    # the stand-in raises here
             sweep_cases.Case(2, 13, (("mismatch.m", 0.9),))]
    out = run(tmp_path, "f", cases, report=True)
    rows = sweep_rows.read_rows(out / "runs.csv")
    bad = [r for r in rows if r["case"] == 1]
    good = [r for r in rows if r["case"] != 1]
    assert len(bad) == 8 and all(r["error"] for r in bad)
    assert "stand-in diverged at mass factor 2.000" in bad[0]["error"]
    assert next(r for r in bad if r["role"] == "matched")["error"] == \
        "fuzzy run failed: nothing to match"
    assert len(good) == 16 and not any(r["error"] for r in good)
    assert "failed runs: 8" in (out / "summary.md").read_text()


def test_interrupt_leaves_readable_rows_and_summary(tmp_path):
    cases = sweep_cases.make_cases(3, 2, sweep_cases.parse_vary("start.e_y=-0.3:0.3"))
    full = sweep_rows.read_rows(run(tmp_path, "full", cases) / "runs.csv")
    out = tmp_path / "i"
    with pytest.raises(KeyboardInterrupt):
        sweep.sweep(settings(Interrupting(12)), cases, out, progress=False)
    rows = sweep_rows.read_rows(out / "runs.csv")
    # what finished before Ctrl-C is on disk, exactly as the uninterrupted sweep has it
    assert 1 <= len(rows) < len(full)
    assert rows == full[:len(rows)]
    assert "Interrupted" in (out / "summary.md").read_text()


@pytest.mark.timeout(120)
def test_dask_and_serial_give_identical_rows(tmp_path):
    distributed = pytest.importorskip("distributed")
    cases = sweep_cases.make_cases(3, 9, sweep_cases.parse_vary(VARY))
    serial = run(tmp_path, "serial", cases)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False,
                                  dashboard_address=":0") as cluster, \
            distributed.Client(cluster) as client:
        dask = run(tmp_path, "dask", cases, client=client)
    assert (serial / "runs.csv").read_bytes() == (dask / "runs.csv").read_bytes()


def test_ratio_stats():
    f = {0: {"m": 1.0}, 1: {"m": 3.0}, 2: {"m": None}, 3: {"m": 0.0}}
    k = {0: {"m": 2.0}, 1: {"m": 1.0}, 2: {"m": 1.0}, 3: {"m": 0.0}}
    s = sweep_report.ratio_stats(f, k, "m")
    assert s["n"] == 3                      # case 2 has no fuzzy value
    assert s["median"] == pytest.approx(1.75)   # ratios 0.5 and 3 (case 3: 0/0 left out)
    assert s["fuzzy_wins"] == pytest.approx(1 / 3)
    assert s["classical_wins"] == pytest.approx(1 / 3)     # case 3 is a tie
    assert math.isclose(s["p5"], 0.5 + 0.05 * 2.5)


def test_case_scenario_file_loads_back_to_the_same_scenario(tmp_path):
    case = sweep_cases.Case(4, 99, (("noise.amplitude", 0.03), ("noise.period", 1.5),
                              ("start.e_y", -0.2), ("mismatch.m", 1.2)))
    path = sweep_cases.write_case_scenario(SMOKE, case, tmp_path / "case.toml", duration_s=1.5)
    got = load_scenario(path)
    want = sweep_cases.apply_case(load_scenario(SMOKE), case, 1.5)
    for field in ("run", "start", "noise", "mismatch", "pose_sensor", "segments", "vehicle"):
        assert getattr(got, field) == getattr(want, field), field


def test_match_effort_treats_faulted_scales_as_too_high():
    # effort rises with the scale; above 5 the "firmware faults" (inf): bisect below it
    def effort_at(s):
        return (math.inf if s > 5 else 10.0 * s), s

    s, e, _, _ = classical.match_effort(effort_at, 45.0, 0.25, 2.0, tol=0.01)
    assert abs(e / 45.0 - 1) <= 0.01 and s < 5


def test_fault_in_trace_is_named_and_not_converged():
    sc = load_scenario(SMOKE)
    tr = standin(sweep_cases.apply_case(sc, sweep_cases.Case(0, 1, ()), 0.5), (20.0, 20.0, 5.0, 30.0))
    ok = sweep_rows.trace_metrics(tr, 0.001, 15.0, n_ticks=500)
    assert ok["fw_fault"] == "" and ok["converged"] == 1
    cut = {k: v[:100].copy() for k, v in tr.items()}
    cut["fault"][-1] = 4                      # the firmware's OVERFLOW fault on its last tick
    bad = sweep_rows.trace_metrics(cut, 0.001, 15.0, n_ticks=500)
    assert bad["fw_fault"] == "OVERFLOW" and bad["converged"] == 0 and bad["ticks"] == 100


def test_controllers_subset_runs_only_those(tmp_path):
    st = sweep.Settings(scenario_path=SMOKE, simulate=standin, scales=(0.5, 2.0),
                        classical=PAPER, duration_s=0.5, roles=("fuzzy", "paper"))
    sweep.sweep(st, sweep_cases.make_cases(2, 1, {}), tmp_path, progress=False, report=False)
    rows = sweep_rows.read_rows(tmp_path / "runs.csv")
    assert [r["role"] for r in rows] == ["fuzzy", "paper"] * 2


def test_match_effort_interpolation_needs_few_runs():
    calls = []

    def effort_at(s):                    # close to what the real loop shows: ~ s^1.2
        calls.append(s)
        return 150.0 * s ** 1.2 + 5.0 * math.sin(3 * s), s

    for target_scale in (0.3, 0.8, 1.17, 2.9):
        calls.clear()
        target = effort_at(target_scale)[0]
        calls.clear()
        s, e, _, n = classical.match_effort(effort_at, target, 0.25, 4.0, tol=0.01)
        assert abs(e / target - 1) <= 0.01
        assert n <= 5, (target_scale, calls)
    # a curve that flattens (the torque limit) still takes only a few runs
    for target_scale in (0.8, 1.28, 2.9):
        def flat(s):
            return 500.0 * (1 - math.exp(-s / 1.5)) + 5.0 * s, s
        s, e, _, n = classical.match_effort(flat, flat(target_scale)[0], 0.25, 4.0, tol=0.01)
        assert abs(e / flat(target_scale)[0] - 1) <= 0.01 and n <= 6


def _figures_saved(monkeypatch):
    """Every matplotlib figure saved from here on (drawn, so text extents are known)."""
    import matplotlib.figure
    saved, real = [], matplotlib.figure.Figure.savefig

    def keep(fig, *a, **kw):
        real(fig, *a, **kw)
        saved.append(fig)
    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", keep)
    return saved


def _renderer(fig):
    """A drawn Agg renderer for a figure pyplot has closed (closing drops its canvas)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    return canvas.get_renderer()


def test_subset_summary_speaks_only_of_what_ran(tmp_path, monkeypatch):
    saved = _figures_saved(monkeypatch)
    st = sweep.Settings(scenario_path=SMOKE, simulate=standin, scales=(0.5, 2.0), classical=PAPER,
                        duration_s=0.5, roles=("fuzzy", "paper"))
    sweep.sweep(st, sweep_cases.make_cases(2, 1, {}), tmp_path, progress=False,
                meta={"scenario": "short_smoke"}, report=True)
    text = (tmp_path / "summary.md").read_text()
    assert "front" not in text and "matched" not in text
    assert "at s = 1 (paper)" in text
    # every table row has as many cells as its header: no '|' of |e_x| splits a cell
    for block in text.split("\n\n"):
        rows = [ln for ln in block.splitlines() if ln.startswith("|")]
        if rows:
            cells = lambda ln: len(re.split(r"(?<!\\)\|", ln))
            assert {cells(ln) for ln in rows} == {cells(rows[0])}, block
    assert "peak \\|e_x\\|" in text
    # roa.png: the "no variation" note stays inside each panel
    roa = next(f for f in saved if f._suptitle and "Convergence" in f._suptitle.get_text())
    r = _renderer(roa)
    notes = [(ax, t) for ax in roa.axes for t in ax.texts if "variation" in t.get_text()]
    assert len(notes) == len(roa.axes) == 2
    for ax, t in notes:
        box, panel = t.get_window_extent(r), ax.get_window_extent(r)
        assert panel.x0 <= box.x0 and box.x1 <= panel.x1


def test_pareto_effort_axis_has_readable_ticks(tmp_path, monkeypatch):
    saved = _figures_saved(monkeypatch)
    rows = []
    for case in range(3):
        for role, scale, eff in (("fuzzy", None, 60.0), ("paper", 1.0, 50.0),
                                 ("front", 0.5, 40.0), ("front", 2.0, 90.0),
                                 ("matched", 1.2, 60.5)):
            rows.append({"case": case, "role": role, "scale": scale, sweep.EFFORT: eff + case,
                         sweep_report.PARETO_METRIC: 0.01 / (eff + case), "error": ""})
    sweep_report.pareto_plot(rows, tmp_path / "pareto.png")
    fig = saved[-1]
    _renderer(fig)
    for ax in fig.axes:
        lo, hi = ax.get_xlim()
        labels = [t.get_text() for t, v in zip(ax.get_xticklabels(), ax.get_xticks())
                  if lo <= v <= hi and t.get_text()]
        assert len(labels) >= 3, labels
