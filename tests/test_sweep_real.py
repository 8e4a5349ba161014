"""hil sweep with the real closed loop: the integer firmware (tables built by lut-gen from
specs/paper_fis.toml) against the plant, in process. Short runs, few cases."""
import functools
import subprocess
import sys

import pytest

from hil import cli
from hil.studies import sweep, sweep_cases, sweep_rows

SMOKE = "scenarios/short_smoke.toml"
VARY = "start.e_y=-0.1:0.1,start.e_theta=-0.3:0.3,noise.amplitude=0:0.04"


@pytest.fixture(scope="module")
def table(tmp_path_factory):
    out = tmp_path_factory.mktemp("flut") / "paper.flut"
    # a coarse tolerance and few verification points: these tests check the sweep, not the
    # tables, and a full build takes ~20 s
    subprocess.run([sys.executable, "-m", "lut_gen", "build", "specs/paper_fis.toml", "-o", str(out),
                    "--tol", "0.05", "--verify-points", "10"], check=True, capture_output=True)
    return out


def _settings(table, engine="reference"):
    from hil.run import classical, runner
    return sweep.Settings(scenario_path=SMOKE,
                          simulate=functools.partial(sweep.simulate_inprocess, table_path=str(table),
                                                     engine=engine),
                          scales=(0.5, 2.0), duration_s=0.5,
                          classical=classical.gains_of(runner.load_artifact(table)))


@pytest.fixture(scope="module")
def serial_run(table, tmp_path_factory):
    out = tmp_path_factory.mktemp("serial")
    cases = sweep_cases.make_cases(2, 4, sweep_cases.parse_vary(VARY))
    sweep.sweep(_settings(table), cases, out, progress=False)
    return out, cases


def test_real_sweep_rows(serial_run):
    out, _ = serial_run
    rows = sweep_rows.read_rows(out / "runs.csv")
    assert [r["role"] for r in rows] == ["fuzzy", "paper", "front", "front", "matched"] * 2
    assert not any(r["error"] for r in rows), [r["error"] for r in rows if r["error"]]
    fz = {r["case"]: r for r in rows if r["role"] == "fuzzy"}
    for r in rows:
        assert r["ticks"] == 500 and r["timing.deadline_misses"] == 0
        assert r["timing.fault_ticks"] == 0
        if r["role"] == "matched":
            assert abs(r[sweep_rows.EFFORT] / fz[r["case"]][sweep_rows.EFFORT] - 1) <= 0.01
    # the classical effort rises along the gain line in every case
    for c in fz:
        front = sorted((r["scale"], r[sweep_rows.EFFORT]) for r in rows
                       if r["case"] == c and r["role"] in ("front", "paper"))
        assert [e for _, e in front] == sorted(e for _, e in front)
    assert "Fuzzy vs classical at matched effort" in (out / "summary.md").read_text()


@pytest.mark.timeout(300)
def test_real_sweep_dask_processes_equal_serial(serial_run, table, tmp_path):
    distributed = pytest.importorskip("distributed")
    out, cases = serial_run
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=":0", silence_logs=40) as cluster, \
            distributed.Client(cluster) as client:
        sweep.sweep(_settings(table), cases, tmp_path, client=client, progress=False)
    assert (tmp_path / "runs.csv").read_bytes() == (out / "runs.csv").read_bytes()


@pytest.mark.timeout(300)
def test_fast_engine_on_two_dask_workers_gives_the_reference_rows(serial_run, table, tmp_path):
    """The sweep on the fast engine, on a local cluster of 2 worker processes: the bytes of
    the reference engine's serial sweep."""
    distributed = pytest.importorskip("distributed")
    from hil.engine import native
    if not native.available()[0]:
        pytest.skip("no gcc: the fast engine cannot be built")
    out, cases = serial_run
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=":0", silence_logs=40) as cluster, \
            distributed.Client(cluster) as client:
        sweep.sweep(_settings(table, "fast"), cases, tmp_path, client=client, progress=False)
    assert (tmp_path / "runs.csv").read_bytes() == (out / "runs.csv").read_bytes()


def test_sweep_bytes_do_not_depend_on_case_order_or_what_ran_before(serial_run, table, tmp_path):
    """The fast engine's sweep with its cases in reverse order, in a process that ran other
    cases (other references, other traces) just before: the serial sweep's bytes. A case is
    one task whose rows the file holds in case order, and nothing a process keeps between
    runs (the engine, the artifact, the reference poses) changes a run."""
    from hil.engine import native
    if not native.available()[0]:
        pytest.skip("no gcc: the fast engine cannot be built")
    out, cases = serial_run
    other = sweep_cases.make_cases(4, 11, sweep_cases.parse_vary(VARY))[2:]
    sweep.sweep(_settings(table, "fast"), other, tmp_path / "other", progress=False, report=False)
    sweep.sweep(_settings(table, "fast"), cases[::-1], tmp_path / "rev", progress=False,
                report=False)
    assert (tmp_path / "rev" / "runs.csv").read_bytes() == (out / "runs.csv").read_bytes()


def test_cli_serial_sweep(table, tmp_path, capsys):
    rc = cli.main(["sweep", "--scenario", SMOKE, "--table", str(table), "--mc", "1",
                   "--classical-scale", "0.5:2:2", "--duration", "0.3", "--serial", "--quiet",
                   "--out", str(tmp_path)])
    assert rc == 0
    assert "5 runs (0 failed)" in capsys.readouterr().out
    for name in ("runs.csv", "summary.md", "pareto.png", "roa.png"):
        assert (tmp_path / name).stat().st_size > 0
    from specfmt.scenario import load_scenario
    assert load_scenario(tmp_path / "cases" / "case-0.toml").run.duration_s == 0.3


@pytest.mark.timeout(300)
def test_sigterm_leaves_rows_and_summary(table, tmp_path):
    # SIGTERM (a service manager, `timeout`, a cancelled job) stops the sweep as Ctrl-C does,
    # through the same KeyboardInterrupt: the rows so far and their report are kept, exit 143
    # (Ctrl-C's 130: tests/test_hil_attack.py, tests/test_partial_runs.py)
    import signal
    import time
    out = tmp_path / "sw"
    p = subprocess.Popen([sys.executable, "-m", "hil", "sweep", "--scenario", SMOKE,
                          "--table", str(table), "--mc", "200", "--duration", "0.3", "--serial",
                          "--quiet", "--out", str(out)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        # a few rows on disk, however long a loaded machine takes to get there (the test's
        # timeout bounds it); the sweep of 200 cases is still running then
        runs = out / "runs.csv"
        while not (runs.exists() and len(runs.read_text().splitlines()) >= 4):
            assert p.poll() is None, p.communicate()[1][-2000:]
            time.sleep(0.2)
        p.send_signal(signal.SIGTERM)
        _, err = p.communicate(timeout=100)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 143, err
    assert "terminated (SIGTERM)" in err and "Traceback" not in err
    rows = sweep_rows.read_rows(out / "runs.csv")
    assert 3 <= len(rows) < 200 * 5
    assert "Interrupted" in (out / "summary.md").read_text()


def test_compare_front_plot(table, tmp_path):
    import dataclasses

    from hil.report import analysis, trace as trace_mod
    from hil.run import runner
    from hil.studies.compare_front import compare_front
    from specfmt.scenario import load_scenario
    sc = load_scenario(SMOKE)
    sc = dataclasses.replace(sc, run=dataclasses.replace(sc.run, duration_s=0.5))
    art = runner.load_artifact(table)
    runs = {}
    for mode in ("fuzzy", "classical"):
        _, fw, pl = runner.simulate(sc, mode, artifact=art)
        tr = trace_mod.merge(fw, pl, sc.reference(), sc.control_period_s)
        runs[mode] = {"trace": tr, "metrics": analysis.run_metrics(tr, sc.control_period_s, 15.0)}
    front = compare_front(sc, runs, tmp_path, artifact=art, scales=(0.5, 2.0))
    assert [p["scale"] for p in front] == [0.5, 1.0, 2.0]
    efforts = [p["effort_int_tau2"] for p in front]
    assert efforts == sorted(efforts) and efforts[0] < efforts[2]
    assert (tmp_path / "pareto.png").stat().st_size > 1000


@pytest.mark.timeout(300)
def test_cli_on_an_existing_cluster(table, tmp_path, capsys):
    """--scheduler ADDRESS: a local cluster of 2 workers runs the sweep's tasks (that Dask
    gives the serial loop's rows: test_fast_engine_on_two_dask_workers_...)."""
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False,
                                  dashboard_address=":0") as cluster:
        rc = cli.main(["sweep", "--scenario", SMOKE, "--table", str(table), "--mc", "1",
                       "--classical-scale", "0.5:2:2", "--duration", "0.3", "--quiet",
                       "--scheduler", cluster.scheduler_address, "--out", str(tmp_path)])
        assert rc == 0
        # the command closed its client, not the cluster it was given
        assert cluster.scheduler.status.name == "running"
        ran = sum(w.state.executed_count for w in cluster.workers.values())
    # one task a case (its 5 runs in one process)
    assert ran == 1 and "5 runs (0 failed)" in capsys.readouterr().out


def test_hil_compare_writes_the_classical_front(tmp_path):
    import dataclasses

    from hil.report import analysis, trace as trace_mod
    from hil.run import classical, inprocess, runner
    from hil.studies import compare
    from specfmt.scenario import load_scenario
    sc = load_scenario(SMOKE)
    sc = dataclasses.replace(sc, run=dataclasses.replace(sc.run, duration_s=0.4))
    base = classical.ScaledClassical(None, (20.0, 20.0, 5.0, 30.0), vehicle=sc.vehicle)

    def run_at(scale):      # the "fuzzy" side: classical at 1.5 x (a known answer)
        art = classical.at_scale(base, scale)
        _, fw, pl = runner.simulate(sc, "classical", artifact=art)
        tr = trace_mod.merge(fw, pl, sc.reference(), sc.control_period_s)
        return {"trace": tr, "metrics": analysis.run_metrics(tr, sc.control_period_s, 15.0)}

    runs = {"fuzzy": run_at(1.5), "classical": run_at(1.0)}
    res = compare.compare(sc, lambda mode: runs[mode], tmp_path, with_oracle=False, log=None,
                          artifact=base)
    front = res["summary"]["classical_front"]
    assert [p["scale"] for p in front] == [0.25, 0.5, 1.0, 2.0, 4.0]
    assert (tmp_path / "pareto.png").stat().st_size > 1000
    assert "pareto.png" in (tmp_path / "compare.md").read_text()
