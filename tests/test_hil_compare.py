"""hil compare's report on real in-process runs with a known answer: the "fuzzy" side is the
classical controller with every gain x 1.5, so the matched-effort search must find 1.5 and
the report must say the wins were bought with effort."""
import json
import subprocess
import sys
from pathlib import Path

import pytest

from hil.report import analysis, plots, trace as trace_mod
from hil.run import classical, inprocess, runner
from hil.studies import compare
from specfmt.scenario import load_scenario

BASE = (20.0, 20.0, 5.0, 30.0)


def _base(sc):
    return classical.ScaledClassical(None, BASE, vehicle=sc.vehicle)


def _classical(sc, scale):
    art = classical.at_scale(_base(sc), scale)
    _, fw, pl = runner.simulate(sc, "classical", artifact=art)
    tr = trace_mod.merge(fw, pl, sc.reference(), sc.control_period_s)
    m = analysis.run_metrics(tr, sc.control_period_s, sc.vehicle.torque_limit_nm)
    m["runner"] = "in-process"
    return {"trace": tr, "metrics": m}


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    sc = load_scenario("scenarios/short_smoke.toml")
    out = tmp_path_factory.mktemp("cmp")
    runs = {"fuzzy": _classical(sc, 1.5), "classical": _classical(sc, 1.0)}
    res = compare.compare(sc, lambda mode: runs[mode], out, with_oracle=False, log=None,
                          artifact=_base(sc))
    return sc, out, res


def test_matched_effort_search_recovers_the_known_scale(report):
    _, _, res = report
    m = res["summary"]["matched_effort"]
    assert m["scale"] == pytest.approx(1.5, rel=0.06)
    target = res["summary"]["runs"]["fuzzy"]["effort"]["effort_int_tau2"]
    assert m["effort"] == pytest.approx(target, rel=classical.MATCH_TOL)
    assert len(m["search"]) <= 5          # regula falsi, not a long bisection


def test_report_files_and_honest_labels(report):
    _, out, res = report
    md = (out / "compare.md").read_text()
    assert "| peak \\|e_x\\| |" in md and "effort fuzzy/classical" in md
    # every table row has the header's number of cells (no label splits a cell)
    section = md.split("## Every metric")[1].split("\n## ")[0]
    table = [ln for ln in section.splitlines() if ln.startswith("| ")]
    assert len(table) == 1 + len(res["rows"])
    cells = {len(ln.replace("\\|", "").split("|")) for ln in table}
    assert len(cells) == 1
    eff = res["effort_ratio"]
    assert eff > 1.02                      # higher gains cost torque
    verdicts = [r[6] for r in res["rows"] if r[6]]
    # any win of the high-gain side is labelled with its effort
    assert all(v in ("tie", "**classical better**") or "effort" in v for v in verdicts)
    summary = json.loads((out / "metrics.json").read_text())   # strict JSON (no NaN/inf)
    assert set(summary["runs"]) == {"fuzzy", "classical", "classical_matched"}
    for name in plots.FIGURES:
        assert (out / name).stat().st_size > 5000
    assert "effort ratio fuzzy/classical" in res["table"]
    # the figures it names are the figures it wrote, and `hil compare --help` lists them all
    assert sorted(p.name for p in res["figures"]) == sorted(p.name for p in out.glob("*.png"))
    assert len(res["figures"]) == len(plots.FIGURES) + 1
    helptext = subprocess.run([sys.executable, "-m", "hil", "compare", "--help"],
                              capture_output=True, text=True, check=True).stdout
    for p in res["figures"]:
        assert p.name in helptext
    assert "eight figures" in helptext and len(res["figures"]) == 8


def test_common_band_is_the_wider_one(report):
    _, _, res = report
    s = res["summary"]
    for sig in ("e_x", "e_y", "e_theta"):
        band = s["common_bands"][sig]
        assert s["runs"]["fuzzy"]["tracking"][sig]["band"] == band
        assert s["runs"]["classical"]["tracking"][sig]["band"] == band


def test_verdicts():
    assert compare.verdict("peak |e_x|", 0.8, 1.0) == "fuzzy better"
    assert compare.verdict("peak |e_x|", 0.8, 1.4) == "fuzzy better, with 1.40x the effort"
    assert compare.verdict("delay time e_x", 1.2, 1.4) == "**classical better**"
    assert compare.verdict("RMS e_y whole run", 1.01, 1.0) == "tie"
    assert compare.verdict("control effort int tau^2 dt", 0.5, 0.5) == ""
    assert compare.verdict("settling time e_x", None, 1.0) == ""


def test_oracle_runs_as_a_worker_process(tmp_path):
    tiny = tmp_path / "tiny.toml"
    tiny.write_text('name = "tiny"\n[run]\nduration_s = 0.2\n[reference]\n'
                    '[[reference.segment]]\nduration_s = 0.2\nv_r = 0.5\n')
    sc = load_scenario(str(tiny))
    runs = {"fuzzy": _classical(sc, 1.5), "classical": _classical(sc, 1.0)}
    res = compare.compare(sc, lambda mode: runs[mode], tmp_path / "out", with_matched=False,
                          with_front=False, progress=False)
    s = res["summary"]
    assert set(s["runs"]) == {"fuzzy", "classical", "oracle"}
    assert s["oracle_deviation"]["ticks"] == sc.n_ticks
    assert (tmp_path / "out" / "oracle_trace.npz").exists()
    assert not [p.name for p in (tmp_path / "out").iterdir() if p.stat().st_size == 0]
    assert "Fixed point vs float oracle" in (tmp_path / "out" / "compare.md").read_text()


def test_oracle_worker_runs_the_projects_code_not_the_current_directorys(tmp_path, monkeypatch):
    """A hil/ package in the directory the user runs from must not shadow the project's."""
    from pathlib import Path
    root = Path(__file__).resolve().parent.parent
    shadow = tmp_path / "cwd" / "hil"
    shadow.mkdir(parents=True)
    (shadow / "__init__.py").write_text("")
    (shadow / "oracle.py").write_text("raise SystemExit('shadow hil.studies.oracle imported')\n")
    tiny = tmp_path / "tiny.toml"
    tiny.write_text('name = "tiny"\n[run]\nduration_s = 0.1\n[reference]\n'
                    '[[reference.segment]]\nduration_s = 0.1\nv_r = 0.5\n')
    sc = load_scenario(str(tiny))
    runs = {"fuzzy": _classical(sc, 1.5), "classical": _classical(sc, 1.0)}
    monkeypatch.chdir(tmp_path / "cwd")
    res = compare.compare(sc, lambda mode: runs[mode], tmp_path / "out", with_matched=False,
                          with_front=False, progress=False,
                          fis_spec=str(root / "specs" / "paper_fis.toml"))
    assert res["summary"]["oracle_deviation"]["ticks"] == sc.n_ticks


def test_compare_md_states_its_tie_threshold_and_every_figure(report):
    _, out, res = report
    md = (out / "compare.md").read_text()
    assert f"within {compare._TIE:.0%} of 1 is a tie" in md
    figures_line = next(ln for ln in md.splitlines() if ln.startswith("Figures: "))
    assert sorted(figures_line.removeprefix("Figures: ").split(", ")) == \
        sorted(p.name for p in res["figures"])
    runs_line = next(ln for ln in md.splitlines() if ln.startswith("Runs: "))
    assert "in-process, in-process" not in runs_line
    lockstep = {"runner": "in-process", "clock": "lockstep", "can_bus": "in-process virtual",
                "timing": {"latency_p50_s": 0.0}}
    assert compare._latency(lockstep, "latency_p50_s").startswith("n/a")
    assert compare._describe("fuzzy", lockstep) == "fuzzy (in-process virtual)"


ORACLE_CHECK_TICKS = 1000    # the first second of each; bench/oracle_check.py runs them whole


@pytest.fixture(scope="module")
def paper_fis():
    from lut_gen.mamdani import FIS
    from specfmt.fis_spec import load_spec
    return FIS.from_spec(load_spec("specs/paper_fis.toml"))


@pytest.mark.parametrize("path", sorted(str(p) for p in (Path(__file__).resolve().parent.parent
                                                         / "scenarios").glob("*.toml")),
                         ids=lambda p: Path(p).stem)
def test_the_oracle_checks_hold_over_every_scenarios_first_second(path, paper_flut, paper_fis):
    """The first second only (the FIS runs every tick): bench/oracle_check.py runs them whole,
    where lateral_offset is still 3.4 mm apart (docs/metrics.md)."""
    from hil.studies import oracle
    sc = load_scenario(path)
    res = compare.oracle_check(sc, runner.load_artifact(paper_flut), oracle.fuzzy_gains(paper_fis),
                               n_ticks=ORACLE_CHECK_TICKS)
    assert res["deviation"]["ticks"] == min(ORACLE_CHECK_TICKS, sc.n_ticks)
    pose = res["checks"][0]
    assert pose["passed"], (pose, res["ends"])
    assert all(c["passed"] for c in res["checks"]), res["checks"]
    # the deviation is the fixed point's, not nothing: the two runs do differ
    assert 0 < pose["value_m"] <= compare.ORACLE_POSE_BOUND_M


def test_a_run_of_outliers_ends_both_pose_lost_between_ticks(tmp_path, paper_artifact):
    """POSE_LOST is raised by a POSE_FIX, between control ticks: the firmware traces no row
    for it and reports it in its fault history. The oracle mirrors that (no row, the fault
    in simulate()'s faults), so the check sees both end POSE_LOST at the same tick; before,
    the oracle's trace ran on to the end as if completed, and so did the fixed point's."""
    from hil.studies import oracle
    text = Path("scenarios/short_smoke.toml").read_text()
    path = tmp_path / "outliers.toml"
    path.write_text(text + "\n[faults]\npose_outlier = { probability = 0.8, magnitude_m = 0.3, "
                    "seed = 7 }\n")
    sc = load_scenario(path)
    q = 65536.0

    def table_gains(ex, ey, eth):      # the firmware's table in float: cheap, and enough here
        k = paper_artifact.gains(abs(round(ex * q)), abs(round(ey * q)), round(eth * q))
        return tuple(v / q for v in k)
    flt, faults = oracle.simulate(sc, table_gains, n_ticks=400)
    assert faults == [oracle.FAULT_POSE_LOST] and not flt["fault"].any()
    assert len(flt["t"]) < 400                      # the trace ends at the last control tick
    res = compare.oracle_check(sc, paper_artifact, table_gains, n_ticks=400)
    assert res["ends"]["fuzzy"] == res["ends"]["oracle"], res["ends"]
    assert res["ends"]["oracle"].startswith("FAULT POSE_LOST"), res["ends"]
    assert all(c["passed"] for c in res["checks"]), res["checks"]
