"""Trace merging (true error vs the analytic reference), CSV round trip, metrics.json pieces."""
import math

import numpy as np
import pytest

from hil.report import analysis, trace
from specfmt.reference import Reference, Segment

DT = 1e-3


def _node_traces(n, offset_y=0.0):
    """A plant that follows a straight 0.5 m/s reference exactly but `offset_y` to its left,
    and a firmware trace that says the same in Q16."""
    t = np.arange(n) * DT
    x = 0.5 * t
    plant = {c: np.zeros(n) for c in trace.PLANT_COLUMNS}
    plant.update(tick=np.arange(n), t=t, x=x, y=np.full(n, offset_y), v=np.full(n, 0.5))
    q = lambda a: np.round(np.asarray(a) * 65536)
    fw = {c: np.zeros(n) for c in trace.FW_COLUMNS}
    fw.update(tick=np.arange(n), state=np.ones(n), x=q(x), y=q(np.full(n, offset_y)),
              ky=q(np.full(n, 20.0)), kx=q(np.full(n, 20.0)), kth=q(np.full(n, 5.0)),
              tau_r=q(np.full(n, 1.5)), tau_l=q(np.full(n, -1.5)))
    return fw, plant


def test_merge_computes_body_frame_error_against_the_reference():
    ref = Reference([Segment(2.0, 0.5, 0.0)])
    fw, plant = _node_traces(500, offset_y=0.01)
    # the plant trace starts 3 ticks later than the firmware's: only common ticks survive
    for k in plant:
        plant[k] = plant[k][3:]
    tr = trace.merge(fw, plant, ref, DT)
    assert tr["tick"][0] == 3 and len(tr["t"]) == 497
    # robot 1 cm to the left of the reference, heading along it: e_y = -1 cm, e_x = 0
    assert tr["ex"] == pytest.approx(np.zeros(497), abs=1e-9)
    assert tr["ey"] == pytest.approx(np.full(497, -0.01), abs=1e-9)
    assert tr["tau_r"] == pytest.approx(np.full(497, 1.5))
    assert tr["V0"] == pytest.approx(np.full(497, 0.5 * 1e-4))


def test_a_fault_traced_under_the_last_ticks_number_is_the_merged_traces_fault():
    """A WHEEL_ENC that faults before its control step (ENCODER_JUMP: a counter that
    wrapped while the firmware was 16 frames behind) traces the fault under the number of
    the last tick run: that tick's second row is the fault's, and the run ended in it."""
    ref = Reference([Segment(2.0, 0.5, 0.0)])
    fw, plant = _node_traces(100)
    fw = {k: np.append(v, v[-1]) for k, v in fw.items()}
    fw["state"][-1], fw["fault"][-1] = 2, 8
    tr = trace.merge(fw, plant, ref, DT)
    assert len(tr["tick"]) == 100 and tr["fault"][-1] == 8 and not tr["fault"][:-1].any()
    end = analysis.run_end(tr, 200, DT)
    assert (end["ended"], end["fault"], end["at_tick"]) == ("fault", "ENCODER_JUMP", 99)


def test_body_error_rotates_into_the_robot_frame():
    # robot at the origin heading +90 deg, reference 1 m ahead of it (world +y)
    ex, ey, eth = trace.body_error(np.array([0.0]), np.array([0.0]), np.array([math.pi / 2]),
                                   np.array([0.0]), np.array([1.0]), np.array([-math.pi + 0.1]))
    assert ex[0] == pytest.approx(1.0) and ey[0] == pytest.approx(0.0, abs=1e-12)
    assert eth[0] == pytest.approx(-3 * math.pi / 2 + 0.1 + 2 * math.pi)


def test_csv_round_trip_is_exact_and_deterministic(tmp_path):
    ref = Reference([Segment(1.0, 0.5, 0.0)])
    fw, plant = _node_traces(50, offset_y=0.003)
    tr = trace.merge(fw, plant, ref, DT)
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    trace.write_csv(tr, a)
    trace.write_csv(trace.merge(fw, plant, ref, DT), b)
    assert a.read_bytes() == b.read_bytes()
    back = trace.read_csv(a)
    for c in trace.COLUMNS:
        np.testing.assert_array_equal(back[c], tr[c])


def test_a_row_cut_off_by_a_dying_node_is_left_out_and_other_bad_rows_are_errors(tmp_path):
    f = tmp_path / "node.csv"
    f.write_text("tick,t\r\n0,0.0\r\n1,0.001\r\n2,0.0")       # killed while writing row 2
    back = trace.read_csv(f)
    np.testing.assert_array_equal(back["tick"], [0, 1])
    f.write_text("tick,t\n0,0.0\n1\n2,0.002\n")                 # a short row in the middle
    with pytest.raises(ValueError):
        trace.read_csv(f)
    f.write_text("tick,t\n")                                       # died before its first tick
    assert trace.read_csv(f)["tick"].size == 0


def test_run_metrics_effort_and_estimator():
    ref = Reference([Segment(2.0, 0.5, 0.0)])
    fw, plant = _node_traces(1000, offset_y=0.0)
    fw["x"] = fw["x"] + 65536 * 0.002      # the firmware believes it is 2 mm further
    tr = trace.merge(fw, plant, ref, DT)
    m = analysis.run_metrics(tr, DT, torque_limit=1.5)
    assert m["effort"]["effort_int_tau2"] == pytest.approx(2 * 1.5 ** 2 * 1.0)
    assert m["effort"]["saturation_time_s"] == pytest.approx(1.0)
    assert m["estimator"]["pose_error_max_m"] == pytest.approx(0.002, abs=1e-5)  # + Q16 rounding
    labels = [r[0] for r in analysis.headline(m)]
    assert "peak |e_x|" in labels and "control effort int tau^2 dt" in labels
