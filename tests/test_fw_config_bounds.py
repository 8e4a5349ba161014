"""FirmwareConfig's ranges are declared once (controller.CONFIG_BOUNDS): fw-node's flags
accept exactly what FirmwareConfig.problems() accepts, at both ends of every range."""
from __future__ import annotations

import contextlib
import dataclasses
import io

import pytest

from firmware_py import controller as ctl
from firmware_py import node

INT_FIELDS = [f.name for f in dataclasses.fields(ctl.FirmwareConfig)
              if f.type in (int, "int") and f.name != "mode"]


def test_every_integer_field_has_bounds():
    assert sorted(ctl.CONFIG_BOUNDS) == sorted(INT_FIELDS)
    assert ctl.FirmwareConfig().problems() == []


def _flag_accepts(field: str, value: int) -> bool:
    flag = "--" + field.replace("_", "-")
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err):
            args = node.build_parser().parse_args([flag, str(value)])
    except SystemExit:
        return False
    assert getattr(args, field) == value
    return True


@pytest.mark.parametrize("field", sorted(ctl.CONFIG_BOUNDS))
def test_flag_and_problems_agree_at_both_ends(field):
    lo, hi, _ = ctl.CONFIG_BOUNDS[field]
    for value, ok in ((lo, True), (hi, True), (lo - 1, False), (hi + 1, False)):
        cfg = dataclasses.replace(ctl.FirmwareConfig(), **{field: value})
        assert (cfg.problems() == []) is ok, (field, value, cfg.problems())
        assert _flag_accepts(field, value) is ok, (field, value)
