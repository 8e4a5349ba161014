"""`hil tune`: the parameterisation keeps every spec valid, a tiny search is deterministic
for a seed, a stopped search resumes, a failing trial is a row, user errors are one line."""
from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
import pytest

from hil import cli
from hil.studies import tune

ROOT = Path(__file__).resolve().parent.parent
SMOKE = str(ROOT / "scenarios" / "short_smoke.toml")
SPEC = str(ROOT / "specs" / "paper_fis.toml")
TINY = ["--scenario", SMOKE, "--duration", "0.3", "--classical-scale", "0.5:2:3", "--workers", "0",
        "--no-check", "--quiet", "--spec", SPEC, "--batch", "2"]


def _rows(out: Path) -> list[dict]:
    with (out / "trials.csv").open() as f:
        return list(csv.DictReader(f))


def _search(out: Path, budget: int, *extra) -> int:
    return cli.main(["tune", *TINY, "--budget", str(budget), "--out", str(out), *extra])


def _same(a: list[dict], b: list[dict]) -> None:
    """Same trials: every column but the timings."""
    assert len(a) == len(b)
    for ra, rb in zip(a, b):
        assert {k: v for k, v in ra.items() if not k.endswith("_s") and k != "trial"} == \
               {k: v for k, v in rb.items() if not k.endswith("_s") and k != "trial"}


def test_parameters_keep_every_spec_valid_and_zero_is_the_base():
    from specfmt.fis_spec import load_spec
    spec = load_spec(SPEC)
    space = tune.space_of(spec)
    assert {vs.name for vs in space} == {"ex", "ey", "eth", "kx", "ky", "kth", "kd"}
    same = tune.load_text(tune.spec_text(tune.apply_params(spec, space, {})))
    for a, b in zip((*spec.inputs, *spec.outputs), (*same.inputs, *same.outputs)):
        for sa, sb in zip(a.sets, b.sets):
            assert np.allclose(sa.params, sb.params, rtol=0, atol=1e-12)
    rng = np.random.default_rng(3)
    names = [n for vs in space for n in vs.param_names()]
    for i in range(25):
        b = math.log(4) if i % 2 else math.log(100)     # also far beyond the default spread
        params = {n: float(rng.uniform(-b, b)) for n in names}
        new = tune.load_text(tune.spec_text(tune.apply_params(spec, space, params)))
        assert new.warnings == ()                          # covered as the base spec is
        assert new.rules == spec.rules
        for v0, v in zip((*spec.inputs, *spec.outputs), (*new.inputs, *new.outputs)):
            assert (v.lo, v.hi, v.labels) == (v0.lo, v0.hi, v0.labels)
            # the vertex order of the whole variable is the base spec's
            old_all = [p for s in v0.sets for p in s.params]
            new_all = [p for s in v.sets for p in s.params]
            assert np.array_equal(np.argsort(old_all, kind="stable"), np.argsort(new_all, kind="stable"))
        eth = new.inputs[2]
        sp, sm = eth.sets[eth.labels.index("S+")], eth.sets[eth.labels.index("S-")]
        assert np.allclose(sp.params, [-x for x in reversed(sm.params)], atol=1e-12)   # mirror pair
        if i < 2:
            art = tune.build_artifact(new)
            assert art.gains(0, 0, 0)[1] > 0


@pytest.fixture(scope="module")
def loop_search(tmp_path_factory):
    """A tiny 4-trial search in the loop (no Dask): the reference the resumed and the Dask
    searches must equal (their first trials are the same trials)."""
    a = tmp_path_factory.mktemp("tune") / "a"
    assert _search(a, 4) == 0
    return a, _rows(a)


def test_tiny_search_is_deterministic_and_resumes(tmp_path, loop_search):
    (a, rows), b = loop_search, tmp_path / "b"
    assert [r["trial"] for r in rows] == ["0", "1", "2", "3"]
    assert all(r["state"] == "complete" for r in rows)
    assert all(float(v) == 0.0 for c, v in rows[0].items() if c.startswith("p."))   # trial 0: the base
    assert len({r["value"] for r in rows}) > 1                                  # trials differ
    # every trial's spec: loads with specfmt and builds
    from specfmt.fis_spec import load_spec
    search_space = tune.space_of(load_spec(SPEC))
    for r in rows:
        params = {c[2:]: float(v) for c, v in r.items() if c.startswith("p.")}
        spec = tune.load_text(tune.spec_text(tune.apply_params(load_spec(SPEC), search_space, params)))
        assert spec.warnings == ()
    tune.build_artifact(tune.load_text((a / "best.toml").read_text()))
    assert (a / "front.png").stat().st_size > 0 and "## Verdict" in (a / "summary.md").read_text()

    # b: stopped after 2, resumed to 4: the same search as never stopped
    assert _search(b, 2) == 0
    _same(_rows(b), rows[:2])
    assert _search(b, 4) == 0
    _same(_rows(b), rows)
    # then a trial left RUNNING by a killed search: no row, its point is run again on resume
    import optuna
    study = optuna.load_study(study_name=tune.STUDY_NAME, storage=tune._storage(b))
    stale = study.ask()
    point = tune._suggest(stale, search_space, 4.0)
    assert _search(b, 5) == 0
    after = _rows(b)
    _same(after[:4], rows)
    assert len(after) == 5 and str(stale.number) not in [r["trial"] for r in after]
    assert {c[2:]: float(v) for c, v in after[4].items() if c.startswith("p.")} == point


def test_failing_trials_are_rows_and_the_search_goes_on(tmp_path, monkeypatch):
    from hil.run import runner
    import lut_gen.rules_compile as rc
    calls = {"build": 0}
    real_compile, real_sim = rc.compile_kind, runner.simulate_trace

    def compile_kind(spec, *a, **k):
        calls["build"] += spec.name.endswith("_tuned")     # trials only, not the classical front's
        if calls["build"] == 2:
            raise ValueError("no rule fires for kx somewhere")
        return real_compile(spec, *a, **k)

    def simulate_trace(sc, gains=None, **k):
        tr = real_sim(sc, gains, **k)
        if gains is None and calls["build"] == 3:          # the firmware faults, the trace goes on
            tr["fault"] = np.where(np.arange(len(tr["t"])) > 100, 7.0, 0.0)
        return tr

    monkeypatch.setattr(rc, "compile_kind", compile_kind)
    monkeypatch.setattr(runner, "simulate_trace", simulate_trace)
    assert _search(tmp_path, 4) == 0
    rows = _rows(tmp_path)
    assert [r["state"] for r in rows] == ["complete", "failed", "failed", "complete"]
    assert "no rule fires" in rows[1]["error"]
    assert "firmware fault" in rows[2]["error"] and rows[2]["value"] == ""
    assert "trial 2: short_smoke#0: firmware fault" in (tmp_path / "summary.md").read_text()
    assert (tmp_path / "best.toml").exists()


@pytest.mark.parametrize("extra, message", [
    (["--budget", "0"], "--budget: need at least 1 trial"),
    (["--budget", "2", "--free", "ex,zz"], "--free: expected names"),
    (["--budget", "2", "--spread", "1"], "--spread: need 1 < F"),
    (["--budget", "2", "--mc", "0"], "--mc: need at least 1 case"),
    (["--budget", "2", "--scenario", "no/such.toml"], "no/such.toml"),
    (["--budget", "2", "--holdout", "no/such.toml"], "--holdout"),
    (["--budget", "2", "--classical-scale", "2:1:3"], "need 0 < LO < HI"),
    (["--budget", "2", "--spec", "no/such_spec.toml"], "no/such_spec.toml"),
])
def test_user_errors_are_one_line(extra, message, capsys, tmp_path):
    rc = cli.main(["tune", *TINY, "--out", str(tmp_path / "o"), *extra])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and message in err and "Traceback" not in err
    assert not (tmp_path / "o" / "trials.csv").exists()


def test_resume_with_other_settings_is_refused(tmp_path, capsys):
    (tmp_path / "tune.json").write_text('{"seed": 99}\n')
    rc = _search(tmp_path, 1)
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and "holds a search with other settings" in err


def test_dask_workers_give_the_loops_trials(tmp_path, loop_search):
    dask = tmp_path / "dask"
    assert cli.main(["tune", *TINY, "--budget", "2", "--out", str(dask), "--workers", "2"]) == 0
    _same(_rows(dask), loop_search[1][:2])


@pytest.mark.timeout(300)
def test_a_search_on_a_scheduler_of_two_workers(tmp_path, loop_search):
    """--scheduler ADDRESS: the trials run on a local cluster of 2 workers, and are the
    loop's."""
    distributed = pytest.importorskip("distributed")
    out = tmp_path / "sched"
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False,
                                  dashboard_address=":0", silence_logs=40) as cluster:
        assert cli.main(["tune", *TINY, "--budget", "2", "--out", str(out),
                         "--scheduler", cluster.scheduler_address]) == 0
        assert cluster.scheduler.status.name == "running"
        ran = sum(w.state.executed_count for w in cluster.workers.values())
    assert ran >= 2
    _same(_rows(out), loop_search[1][:2])


def test_best_spec_is_checked_against_real_matched_runs(tmp_path):
    argv = [a for a in TINY if a != "--no-check"]
    assert cli.main(["tune", *argv, "--budget", "1", "--out", str(tmp_path)]) == 0
    text = (tmp_path / "summary.md").read_text()
    assert "## Check: the best spec against real effort-matched classical runs" in text
    assert "## Check: classical with the best spec's K(0) proportions, matched effort" in text
    # trial 0 is the base spec, whose K(0) is the paper's [classical]: both checks agree
    rows = [ln for ln in text.splitlines() if ln.startswith("| short_smoke#0 |") and "**" in ln]
    assert len(rows) == 2 and rows[0].split("|")[-2] == rows[1].split("|")[-2]


def test_cmaes_search_is_cma_deterministic_and_resumes_across_a_generation(tmp_path):
    """--sampler cmaes: optuna's CMA-ES asks the trials (its generation on every trial after
    the first batch, which optuna draws at random while no trial is complete), a search is
    the same for a seed, and stopped at a batch boundary and resumed it is the same search,
    past the end of the first generation (population 14 for 37 parameters)."""
    import optuna
    cma = ["--sampler", "cmaes", "--batch", "7"]
    a, b = tmp_path / "a", tmp_path / "b"
    argv = [x for x in TINY if x not in ("--batch", "2")]
    assert cli.main(["tune", *argv, *cma, "--budget", "23", "--out", str(a)]) == 0
    rows = _rows(a)
    assert len(rows) == 23 and all(r["state"] == "complete" for r in rows)
    study = optuna.load_study(study_name=tune.STUDY_NAME, storage=tune._storage(a))
    gens = [next((v for k, v in t.system_attrs.items() if k.endswith("generation")), -1)
            for t in study.get_trials(deepcopy=False)]
    assert gens == [-1] * 7 + [0] * 14 + [1, 1]
    assert "sampler cmaes" in (a / "summary.md").read_text()
    assert cli.main(["tune", *argv, *cma, "--budget", "14", "--out", str(b)]) == 0
    assert cli.main(["tune", *argv, *cma, "--budget", "23", "--out", str(b)]) == 0
    _same(_rows(b), rows)


def test_cmaes_and_tpe_ask_different_points(tmp_path, loop_search):
    assert _search(tmp_path, 4, "--sampler", "cmaes") == 0
    cma, tpe = _rows(tmp_path), loop_search[1]
    assert {k: v for k, v in cma[0].items() if k.startswith("p.")} == \
           {k: v for k, v in tpe[0].items() if k.startswith("p.")}          # trial 0: the base spec
    assert [r["p.ex.g0"] for r in cma[1:]] != [r["p.ex.g0"] for r in tpe[1:]]


def _case(effort, pos, theta):
    return {"effort": effort, "rms_pos": pos, "rms_theta": theta, "fw_fault": ""}


def test_heading_objective_is_the_geometric_mean_of_both_ratios():
    front = [{"scale": s, "effort": e, "rms_pos": p, "rms_theta": t, "error": ""}
             for s, e, p, t in ((0.5, 10.0, 0.04, 0.08), (1.0, 20.0, 0.02, 0.04), (2.0, 40.0, 0.01, 0.02))]
    res = {"cases": [_case(20.0, 0.01, 0.08), _case(20.0, 0.02, 0.02)]}
    pos = tune.score(json_copy(res), [front, front], "pos")
    assert pos["value"] == pytest.approx(math.sqrt(0.5 * 1.0))
    both = tune.score(json_copy(res), [front, front], "pos+heading")
    # case 0: pos 0.5, heading 2 -> 1; case 1: pos 1, heading 0.5 -> sqrt(0.5)
    assert both["value"] == pytest.approx(math.sqrt(1.0 * math.sqrt(0.5)))
    assert both["why"] == "" and both["in_front_range"]
    # no heading error at all (a straight run): no ratio, a failed trial with its reason
    flat = [dict(p, rms_theta=0.0) for p in front]
    none = tune.score(json_copy(res), [flat, flat], "pos+heading")
    assert math.isnan(none["value"]) and "no rms_theta ratio" in none["why"]
    assert tune.score(json_copy(res), [flat, flat], "pos")["value"] == pytest.approx(pos["value"])


def json_copy(x):
    import json
    return json.loads(json.dumps(x))


def test_fresh_cases_and_the_k0_spec(tmp_path):
    import json
    argv = [a for a in TINY if a != "--no-check"]
    assert cli.main(["tune", *argv, "--budget", "2", "--fresh", "2", "--fresh-seed", "5",
                     "--vary", "noise.amplitude=0.02:0.08", "--out", str(tmp_path)]) == 0
    checks = json.loads((tmp_path / "checks.json").read_text())
    fresh = checks["heldout"]["fresh"]
    assert [r["case"] for r in fresh["best"]] == ["short_smoke#fresh5.0", "short_smoke#fresh5.1"]
    assert {k for k in fresh} >= {"best", "best_k0", "base"}
    assert all(not r["error"] and abs(r["effort_ratio"] - 1) <= 0.01 for r in fresh["best"])
    assert "## Fresh cases of the tuning scenarios" in (tmp_path / "summary.md").read_text()
    # every case as a scenario file: loading it gives the case the check ran
    from hil.studies.sweep_cases import apply_case
    from specfmt.scenario import load_scenario
    files = sorted(p.name for p in (tmp_path / "cases").iterdir())
    assert files == ["short_smoke-0.toml", "short_smoke-fresh5.0.toml", "short_smoke-fresh5.1.toml"]
    sc = load_scenario(SMOKE)
    from hil.commands.tune import fresh_refs
    import argparse
    refs, _ = fresh_refs(argparse.Namespace(seed=0, fresh=2, fresh_seed=5, vary="noise.amplitude=0.02:0.08",
                                            scenario=[SMOKE]))
    want = apply_case(sc, refs[1].case, 0.3)
    got = load_scenario(str(tmp_path / "cases" / "short_smoke-fresh5.1.toml"))
    assert (got.noise, got.pose_sensor.seed, got.n_ticks) == (want.noise, want.pose_sensor.seed,
                                                                    want.n_ticks)
    # the fresh cases are not the tuned ones: other draws, other errors
    assert fresh["best"][0]["fuzzy_rms"] != checks["tuned"]["tuned"][0]["fuzzy_rms"]
    # best_k0.toml: best.toml with [classical] = its K(0); the fuzzy tables are the same
    from hil.run.classical import gains_of
    best = tune.build_artifact(tune.load_text((tmp_path / "best.toml").read_text()))
    k0 = tune.build_artifact(tune.load_text((tmp_path / "best_k0.toml").read_text()))
    assert gains_of(k0) == tuple(g / 65536 for g in best.gains(0, 0, 0))
    rng = np.random.default_rng(1)
    for e in rng.uniform(-0.3, 0.3, (20, 3)):
        x, y, t = (int(v * 65536) for v in e)
        assert k0.gains(x, y, t) == best.gains(x, y, t)
    # and the check along K(0) is the check against that table's classical
    assert fresh["best_k0"][0]["base_gains"] == list(gains_of(k0))


@pytest.mark.parametrize("extra, message", [
    (["--fresh", "-1"], "--fresh: need 0..1000"),
    (["--fresh", "1", "--fresh-seed", "0"], "--fresh-seed 0: the tuned cases' seed"),
])
def test_fresh_user_errors(extra, message, capsys, tmp_path):
    rc = cli.main(["tune", *TINY, "--budget", "1", "--out", str(tmp_path / "o"), *extra])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and message in err


def test_resume_keeps_the_sampler_and_reads_old_records(tmp_path, capsys):
    import json
    assert _search(tmp_path, 1) == 0
    rec = json.loads((tmp_path / "tune.json").read_text())
    assert (rec["sampler"], rec["objective"]) == ("tpe", "pos")
    assert _search(tmp_path, 1, "--sampler", "cmaes") == 2
    assert "other settings (sampler)" in capsys.readouterr().err
    # a record written before the sampler and objective were settings: it meant tpe, pos
    del rec["sampler"], rec["objective"]
    (tmp_path / "tune.json").write_text(json.dumps(rec))
    assert _search(tmp_path, 2) == 0 and len(_rows(tmp_path)) == 2


def test_cli_choices_are_tunes():
    from hil.commands import tune as cmd_tune
    assert cmd_tune.SAMPLERS == tune.SAMPLERS and cmd_tune.OBJECTIVES == tuple(tune.OBJECTIVES)
