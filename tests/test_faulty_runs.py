"""Runs over a faulty bus are judged by the run's ticks, not by the rows their traces hold,
and a scenario's bus faults reach every command that runs it (hil run, compare, sweep,
tune), checked where the scenario is read."""
import numpy as np
import pytest

from hil.bus import faults
from hil.report import analysis, trace
from hil.run import runner
from hil.studies import sweep
from specfmt.scenario import load_scenario
from specfmt.specfile import SpecError

SMOKE = "scenarios/short_smoke.toml"


@pytest.fixture(scope="module")
def clean_effort(paper_artifact, tmp_path_factory):
    res = runner.run_inprocess(SMOKE, "fuzzy", artifact=paper_artifact,
                               out=tmp_path_factory.mktemp("clean"))
    return res["metrics"]["effort"]["effort_int_tau2"]


@pytest.mark.parametrize("fault", ["drop=0.05", "corrupt=0.05", "reorder=0.05"])
def test_a_faulty_run_completes_with_every_metric_over_all_ticks(fault, paper_artifact,
                                                                 clean_effort, tmp_path):
    """Lost sensor frames leave ticks without a firmware row; the run still ran every tick:
    completed, converged, and the effort over all ticks (close to the clean run's, not
    short by the missing rows)."""
    spec = faults.parse_bus_faults(faults.parse_fault_args([fault]))
    res = runner.run_inprocess(SMOKE, "fuzzy", artifact=paper_artifact, out=tmp_path, faults=spec)
    m, n = res["metrics"], load_scenario(SMOKE).n_ticks
    assert m["firmware_ticks"] < n            # the fault did cost firmware rows
    assert m["ticks"] == n and len(res["trace"]["tick"]) == n
    assert m["end"]["ended"] == "completed" and m["end"]["converged"], m["end"]["summary"]
    assert abs(m["effort"]["effort_int_tau2"] / clean_effort - 1) < 0.02
    assert trace.read_csv(tmp_path / "trace.csv")["tick"].size == n


def _fw(ticks, fault_at=None):
    t = np.asarray(ticks, dtype=float)
    return {"tick": t, "fault": np.where(t == fault_at, 3.0, 0.0),
            **{c: t * 65536.0 for c in ("x", "y", "th", "ex", "ey", "eth", "kx", "ky", "kth",
                                        "kd", "vc", "wc", "tau_r", "tau_l")},
            "state": np.ones_like(t)}


def _plant(n):
    t = np.arange(n, dtype=float)
    return {"tick": t, "t": (t + 1) * 1e-3, **{c: np.zeros(n) for c in (
        "x", "y", "theta", "v", "omega", "tau_r", "tau_l", "slip_vx", "disp_x", "missed")}}


class _Ref:
    def at(self, t):
        from types import SimpleNamespace
        return SimpleNamespace(x=0.0, y=0.0, theta=0.0)


def test_merge_holds_the_firmware_row_over_ticks_it_did_not_trace():
    # ticks 2, 3 and the last two untraced; tick 5 traced twice (a duplicated frame)
    tr = trace.merge(_fw([0, 1, 4, 5, 5, 6, 7]), _plant(10), _Ref(), 1e-3)
    assert list(tr["tick"]) == list(range(10))
    assert list(tr["tau_r"]) == [0, 1, 1, 1, 4, 5, 6, 7, 7, 7]
    assert analysis.ticks_run(tr) == 10


def test_merge_ends_at_a_firmware_fault_and_at_a_cut():
    tr = trace.merge(_fw([0, 1, 2, 3], fault_at=3), _plant(10), _Ref(), 1e-3)
    assert list(tr["tick"]) == [0, 1, 2, 3]
    tr = trace.merge(_fw([0, 1, 3]), _plant(10), _Ref(), 1e-3, through_plant_end=False)
    assert list(tr["tick"]) == [0, 1, 2, 3]
    end = analysis.run_end(tr, 10, 1e-3, cut={"reason": "interrupted", "why": "SIGINT"})
    assert end["ended"] == "interrupted" and end["ticks"] == 4


def _faulty_copy(tmp_path, body="drop = 0.05\nseed = 3\n"):
    p = tmp_path / "faulty.toml"
    p.write_text(open(SMOKE).read() + "\n[faults]\n" + body)
    return p


def test_scenario_bus_faults_reach_the_sweep_and_tune_runs(tmp_path, paper_flut):
    """hil sweep and hil tune run cases through runner.simulate_trace: the scenario's drop
    must make the plant miss torques there too. (Seed 3 loses the firmware's first ARMED
    status: the in-process loop must let time pass until the firmware repeats it.)"""
    sc = load_scenario(_faulty_copy(tmp_path))
    assert sc.bus_fault_spec.drop == 0.05 and sc.bus_fault_spec.seed == 3
    faulty = sweep.simulate_inprocess(sc, None, str(paper_flut))
    clean = sweep.simulate_inprocess(load_scenario(SMOKE), None, str(paper_flut))
    assert np.sum(clean["missed"]) == 0 and np.sum(faulty["missed"]) > 0


def test_scenario_bus_faults_reach_the_compare_runs(tmp_path, paper_artifact):
    """hil compare --interface virtual runs each mode by runner.run_inprocess on the
    scenario's path, with no --fault: the scenario's [faults] act."""
    res = runner.run_inprocess(_faulty_copy(tmp_path), "classical", artifact=paper_artifact,
                               out=tmp_path / "classical")
    counters = res["metrics"]["bus_faults"]
    assert sum(c["dropped"] for c in counters.values()) > 0


@pytest.mark.parametrize("body, field, says", [
    ("drop = 2\n", "faults.drop", "probability must be in [0, 1]"),
    ("silence = \"3\"\n", "faults.silence", "expected A:B"),
    ("ids = [\"0x900\"]\n", "faults.ids", "not an 11-bit id"),
    ("delay_ms = -1\n", "faults.delay_ms", "must be in [0, 10000]"),
])
def test_a_bad_bus_fault_is_refused_where_the_scenario_is_read(tmp_path, body, field, says):
    with pytest.raises(SpecError) as exc:
        load_scenario(_faulty_copy(tmp_path, body))
    assert f"faulty.toml: {field}: " in str(exc.value) and says in str(exc.value)


@pytest.mark.parametrize("bitrate", [None, 1_000_000])
def test_a_bus_silence_is_the_documented_stale_fault_recorded_in_end(bitrate, paper_artifact,
                                                                     tmp_path):
    """docs/safety.md: no WHEEL_ENC for stale_ticks periods is FAULT STALE_ENCODER. In the
    lockstep loop (not ENCODER_JUMP from the counts piled up over a silence the guard did
    not see) and on the bus timing model (its timer raises it between ticks: no trace row,
    still the run's `end`)."""
    spec = faults.parse_bus_faults({"silence": "0.5:0.2"})
    res = runner.run_inprocess(SMOKE, "fuzzy", artifact=paper_artifact, out=tmp_path,
                               faults=spec, bitrate=bitrate)
    m = res["metrics"]
    assert m["end"]["ended"] == "fault" and m["end"]["fault"] == "STALE_ENCODER", m["end"]
    assert 0.5 <= m["end"]["at_s"] <= 0.7 and not m["end"]["converged"]
    assert analysis.ticks_run(res["trace"]) == m["end"]["at_tick"] + 1
    line = runner.summary_line(m, tmp_path)
    assert "faults seen STALE_ENCODER" in line and "FAULT STALE_ENCODER" in line
