"""The evaluator's smooth T-norms and S-norms (lut_gen.mamdani.NORMS) against exact rational
arithmetic, most of all near 1, where a form with differences cancels: the Hamacher sum
(a + b - 2ab) / (1 - ab) once lost every digit there (both differences go to 0 as ab
rounds to 1), and every path that folds memberships through NORMS took that noise along:
the sampled defuzzification, rules OR-ed, a Sugeno output's grouped weights."""
from __future__ import annotations

import dataclasses
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest

from lut_gen.fis_io import read_fis
from lut_gen.mamdani import FIS, NORMS

ROOT = Path(__file__).resolve().parent.parent
EPS = 2.0 ** -53        # a half unit in the last place of 1

EXACT = {
    "probor": lambda a, b: a + b - a * b,
    "einstein_sum": lambda a, b: (a + b) / (1 + a * b),
    "hamacher_sum": lambda a, b: (a + b - 2 * a * b) / (1 - a * b) if a * b != 1 else Fraction(1),
    "einstein_product": lambda a, b: a * b / (2 - (a + b - a * b)),
    "hamacher_product": lambda a, b: a * b / (a + b - a * b) if a + b - a * b != 0 else Fraction(0),
}


def _values():
    rng = np.random.default_rng(5)
    near = np.concatenate([1.0 - EPS * np.array([1, 2, 3, 5, 8]), 1.0 - np.logspace(-15, -1, 15),
                           rng.uniform(0.99, 1.0, 6), [1.0]])
    far = np.concatenate([rng.uniform(0.0, 1.0, 10), np.logspace(-12, -1, 5), [0.0, 0.5]])
    return near, np.concatenate([near, far])


@pytest.mark.parametrize("name", sorted(EXACT))
def test_smooth_norms_are_exact_to_rounding_near_one(name):
    near, every = _values()
    a, b = (m.ravel() for m in np.meshgrid(every, every))
    got = NORMS[name](a, b)
    want = np.array([float(EXACT[name](Fraction(x), Fraction(y))) for x, y in zip(a, b)])
    err = np.abs(got - want)
    k = int(np.argmax(err / np.maximum(want, EPS)))
    # a few roundings of products and sums of non-negative terms: relative error a few EPS
    assert (err <= 4 * EPS * np.maximum(want, EPS)).all(), (name, a[k], b[k], got[k], want[k])


def test_hamacher_sum_with_a_one_is_one():
    # S(1, b) = 1 for every b (1 is the S-norm's absorbing element); its own form gave
    # 0 or 2 for b one ulp below 1
    b = np.concatenate([1.0 - EPS * np.arange(1, 9), np.linspace(0.0, 1.0, 11)])
    assert (NORMS["hamacher_sum"](np.ones_like(b), b) == 1.0).all()
    assert (NORMS["hamacher_sum"](b, np.ones_like(b)) == 1.0).all()


def _fold_exact(name, values):
    acc = Fraction(0)
    for v in values:
        acc = EXACT[name](acc, Fraction(v))
    return acc


@pytest.mark.parametrize("sampling", ["matlab", "fuzzylite"])
def test_sampled_centroid_of_a_hamacher_sum_with_every_rule_cut_at_one(sampling):
    # mf_zoo's fan on MATLAB's / fuzzylite's sampled universe, Hamacher sum aggregation
    # (a term per rule), every term at 1 or just below: on `high`'s plateau the rules' sets
    # are all at their cut. The centroid of the samples against the same sum in exact
    # arithmetic (the cancelling form gave NaN, or moved it 4e-3 of the range)
    spec = dataclasses.replace(read_fis(ROOT / "tests" / "data" / "fis" / "mf_zoo.fis"),
                               aggregation="hamacher_sum", defuzz_sampling=sampling)
    fis = FIS.from_spec(spec)
    out, ts = fis._out[0], fis._term_set[0]
    o = spec.outputs[0]
    for level in (1.0, 1.0 - 1e-9):
        cut = np.full((1, len(ts)), level)
        got = fis.defuzz(0, cut, "centroid")[0]
        f = [_fold_exact("hamacher_sum", [min(Fraction(level), Fraction(float(out.ms[ts[t]][i])))
                                          for t in range(len(ts))]) for i in range(out.xs.size)]
        want = sum(fi * Fraction(float(x)) for fi, x in zip(f, out.xs)) / sum(f)
        assert abs(got - float(want)) <= 1e-12 * o.span, (level, got, float(want))


def test_rules_or_ed_by_a_hamacher_sum_fire_exactly():
    # the tipper's first rule is `poor OR rancid`: with the OR a Hamacher sum, a membership
    # of 1 fires it at 1 whatever the other is, and two just below 1 at their exact S-norm
    spec = dataclasses.replace(read_fis(ROOT / "tests" / "data" / "fis" / "tipper.fis"),
                               or_method="hamacher_sum")
    r = next(i for i in range(len(spec.rules)) if spec.connection(i) == "or")
    fis = FIS.from_spec(spec)
    lv = np.array([1.0, 1.0 - EPS, 1.0 - 1e-9, 0.3])
    a, b = (m.ravel() for m in np.meshgrid(lv, lv))
    mu = [np.zeros((a.size, len(v.sets))) for v in spec.inputs]
    n = len(spec.inputs)
    (i0, k0), (i1, k1) = [(i, k) for i, k in enumerate(spec.rules[r][:n]) if k is not None]
    mu[i0][:, k0] = a
    mu[i1][:, k1] = b
    got = fis.firing(mu)[:, r] / spec.weight(r)
    want = np.array([float(EXACT["hamacher_sum"](Fraction(x), Fraction(y))) for x, y in zip(a, b)])
    assert np.abs(got - want).max() <= 4 * EPS, (got, want)
    assert (got[(a == 1.0) | (b == 1.0)] == 1.0).all()


SUGENO = """[System]
Name='grouped'
Type='sugeno'
Version=2.0
NumInputs=1
NumOutputs=1
NumRules=3
AndMethod='min'
OrMethod='max'
ImpMethod='prod'
AggMethod='sum'
DefuzzMethod='wtaver'

[Input1]
Name='x'
Range=[0 1]
NumMFs=2
MF1='a':'trapmf',[0 0 0.5 1]
MF2='b':'trapmf',[0 0.5 1 1]

[Output1]
Name='u'
Range=[0 1]
NumMFs=2
MF1='zero':'constant',[0]
MF2='one':'constant',[1]

[Rules]
1, 1 (1) : 1
2, 1 (1) : 1
2, 2 (1) : 1
"""


def test_sugeno_weights_grouped_by_a_hamacher_sum_are_exact(tmp_path):
    # fuzzylite's grouping (a .fis Sugeno system's AggMethod is MATLAB's sum: set here): the
    # two rules concluding `zero` weigh it by the Hamacher sum of their firings; beside
    # x = 0.5 `a` is 1 and `b` just below it, where the sum is 1
    p = tmp_path / "grouped.fis"
    p.write_text(SUGENO)
    spec = dataclasses.replace(read_fis(p), aggregation="hamacher_sum")
    fis = FIS.from_spec(spec)
    x = np.array([0.5 - 2.0 ** -54, 0.5 - 2.0 ** -50, 0.5 - 1e-9, 0.5, 0.25])
    got = fis.evaluate(x)[:, 0]
    mu = fis.memberships(0, fis.fold(0, x))
    for k in range(x.size):
        a, b = Fraction(float(mu[k, 0])), Fraction(float(mu[k, 1]))
        w_zero, w_one = EXACT["hamacher_sum"](a, b), b
        want = float(w_one / (w_zero + w_one))
        assert abs(got[k] - want) <= 4 * EPS, (x[k], got[k], want)
