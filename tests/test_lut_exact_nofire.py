"""The exact kind's build asks only whether some rule fires at every sampled point
(lut_gen.rules_compile.unfired_output): it must give reachable_clips' answer on every spec,
so the build raises for the same specs, with the same message, and its bytes are unchanged."""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from lut_gen import rules_compile as rc
from lut_gen.mamdani import FIS
from specfmt.fis_spec import load_spec

SPEC = Path(__file__).resolve().parent.parent / "specs" / "paper_fis.toml"


_OLD: dict = {}


def _old_answer(name: str, fis) -> int | None:
    """What compile_kind checked before: the first output with a sampled clip row all 0."""
    if name not in _OLD:
        _OLD[name] = next((j for j, c in enumerate(rc.reachable_clips(fis)) if (c.max(axis=1) <= 0).any()),
                          None)
    return _OLD[name]


def _with_input_sets(spec, i: int, params: dict):
    v = spec.inputs[i]
    sets = tuple(dataclasses.replace(s, params=params.get(s.label, s.params)) for s in v.sets)
    inputs = list(spec.inputs)
    inputs[i] = dataclasses.replace(v, sets=sets)
    return dataclasses.replace(spec, inputs=tuple(inputs))


def _specs():
    from hil.studies import tune
    base = load_spec(str(SPEC))
    yield "paper", base
    space = tune.space_of(base)
    names = [n for vs in space for n in vs.param_names()]
    rng = np.random.default_rng(11)
    for k in range(4):
        b = math.log(4) if k % 2 else math.log(30)
        yield f"moved{k}", tune.apply_params(base, space, {n: float(rng.uniform(-b, b)) for n in names})
    # a gap between |e_x|'s S and M: no rule fires for 0.02 < |e_x| < 0.021
    yield "gap", _with_input_sets(base, 0, {"M": (0.021, 0.03, 0.035, 0.07)})
    # S and M meet where both are below the firing threshold (2^-17) or just above it
    for k, eps in enumerate((1e-9, 3e-6, 2e-5)):
        yield f"edge{k}", _with_input_sets(base, 0, {"S": (0.0, 0.0, 0.01, 0.02),
                                                     "M": (0.02 - eps, 0.03, 0.035, 0.07)})
    # a gap in e_theta across the wrap (OPP narrowed): only the wrapped copies cover pi
    eth = base.inputs[2]
    opp = next(s for s in eth.sets if s.label == "OPP")
    lo, b, c, hi = opp.params if len(opp.params) == 4 else (opp.params[0], opp.params[1], opp.params[1], opp.params[2])
    yield "wrapgap", _with_input_sets(base, 2, {"OPP": (lo + 0.3, b, c, hi - 0.3)})


@pytest.mark.parametrize("name, spec", list(_specs()), ids=[n for n, _ in _specs()])
def test_unfired_output_is_reachable_clips_answer(name, spec):
    fis = FIS.from_spec(spec)
    assert fis.fast
    assert rc.unfired_output(fis) == _old_answer(name, fis)


def test_the_cases_cover_both_answers():
    answers = {name: _old_answer(name, FIS.from_spec(spec)) for name, spec in _specs()}
    assert answers["paper"] is None and answers["gap"] == 0
    assert any(v is not None for k, v in answers.items() if k.startswith("edge"))
    assert any(v is None for k, v in answers.items() if k.startswith("edge"))


def test_build_refuses_an_unfired_spec_with_the_old_message():
    from lut_gen import artifact
    from specfmt.vehicle import DEFAULT_VEHICLE, load_vehicle
    spec = dict(_specs())["gap"]
    cal = artifact.calibration(load_vehicle(DEFAULT_VEHICLE), spec.classical, 1000.0)
    with pytest.raises(ValueError) as exc:
        rc.compile_kind(spec, "exact", cal)
    assert str(exc.value) == rc._no_fire_reason(FIS.from_spec(spec), spec.outputs[0].name)
    assert "no rule fires for kx" in str(exc.value)
