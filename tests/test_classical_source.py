"""The classical gains come from one place, the table: a table built from a spec whose
[classical] differs from the paper's makes hil compare's front and matched-effort runs, and
hil sweep's rows, scale those gains (never a copy of 20, 20, 5, 30 kept in the harness)."""
import dataclasses
import json
import re

import pytest

from hil import cli
from hil.report import analysis, trace as trace_mod
from hil.run import classical, inprocess, runner
from hil.studies import compare, sweep_rows
from specfmt.scenario import load_scenario

OTHER = {"kx": 12.0, "ky": 28.0, "kth": 3.0, "kd": 22.0}
SMOKE = "scenarios/short_smoke.toml"


@pytest.fixture(scope="module")
def other_table(tmp_path_factory):
    from lut_gen.cli import main as lut_main
    d = tmp_path_factory.mktemp("other_classical")
    text = open("specs/paper_fis.toml", encoding="utf-8").read()
    head, sep, tail = text.partition("[classical]")
    assert sep, "the paper spec has a [classical] table"
    body, nxt, rest = tail.partition("\n[")
    for k, v in OTHER.items():
        body, n = re.subn(rf"(?m)^{k}\s*=.*$", f"{k} = {v}", body)
        assert n == 1, k
    spec = d / "other.toml"
    spec.write_text(head + sep + body + nxt + rest, encoding="utf-8")
    out = d / "other.flut"
    assert lut_main(["build", str(spec), "-o", str(out), "--tol", "0.05",
                     "--verify-points", "10"]) == 0
    return out


def test_gains_of_reads_the_tables_calibration(other_table):
    art = runner.load_artifact(other_table)
    assert classical.gains_of(art) == (OTHER["kx"], OTHER["ky"], OTHER["kth"], OTHER["kd"])
    assert classical.gains_of(classical.at_scale(art, 2.0)) == tuple(
        2 * OTHER[k] for k in ("kx", "ky", "kth", "kd"))


def _run(sc, art):
    _, fw, pl = runner.simulate(sc, "classical", artifact=art)
    tr = trace_mod.merge(fw, pl, sc.reference(), sc.control_period_s)
    m = analysis.run_metrics(tr, sc.control_period_s, sc.vehicle.torque_limit_nm)
    m["runner"] = "in-process"
    return {"trace": tr, "metrics": m}


def test_compare_front_and_matched_run_scale_the_tables_gains(other_table, tmp_path):
    sc = load_scenario(SMOKE)
    sc = dataclasses.replace(sc, run=dataclasses.replace(sc.run, duration_s=0.4))
    art = runner.load_artifact(other_table)
    # "fuzzy" = this table's classical at 1.4 x: the matched scale must come out near 1.4
    runs = {"fuzzy": _run(sc, classical.at_scale(art, 1.4)), "classical": _run(sc, art)}
    res = compare.compare(sc, lambda mode: runs[mode], tmp_path, with_oracle=False,
                          artifact=art, progress=False)
    s = json.loads((tmp_path / "metrics.json").read_text())
    base = (OTHER["kx"], OTHER["ky"], OTHER["kth"], OTHER["kd"])
    for p in s["classical_front"]:
        assert p["gains"] == pytest.approx([g * p["scale"] for g in base])
    # a front point's effort is that of a run built from scratch at those gains
    p2 = next(p for p in s["classical_front"] if p["scale"] == 2.0)
    fresh = classical.ScaledClassical(None, tuple(p2["gains"]), vehicle=sc.vehicle)
    assert _run(sc, fresh)["metrics"]["effort"]["effort_int_tau2"] == p2["effort_int_tau2"]
    m = s["matched_effort"]
    assert m["scale"] == pytest.approx(1.4, rel=0.05)
    assert m["gains"] == pytest.approx([g * m["scale"] for g in base])
    fuzzy_effort = res["summary"]["runs"]["fuzzy"]["effort"]["effort_int_tau2"]
    assert abs(m["effort"] / fuzzy_effort - 1) <= classical.MATCH_TOL


def test_sweep_rows_scale_the_tables_gains(other_table, tmp_path):
    rc = cli.main(["sweep", "--scenario", SMOKE, "--table", str(other_table), "--mc", "1",
                   "--serial", "--duration", "0.2", "--controllers", "fuzzy,paper,front",
                   "--classical-scale", "0.5:2:2", "--quiet", "--out", str(tmp_path)])
    assert rc == 0
    rows = [r for r in sweep_rows.read_rows(tmp_path / "runs.csv") if r["role"] != "fuzzy"]
    assert sorted(r["scale"] for r in rows) == [0.5, 1.0, 2.0]
    for r in rows:
        assert (r["kc_x"], r["kc_y"], r["kc_th"], r["kd"]) == pytest.approx(
            (OTHER["kx"] * r["scale"], OTHER["ky"] * r["scale"], OTHER["kth"] * r["scale"],
             OTHER["kd"] * r["scale"]))
    assert "Kc = [12 28 3] * s, Kd = 22 * s" in (tmp_path / "summary.md").read_text()
