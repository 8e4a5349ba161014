"""A vehicle whose calibration leaves the firmware's fixed-point range (an int32 in the
field's Q format, firmware_py.config.CALIBRATION_Q, and the m d and r / R the firmware
derives from it) is refused when the file is read, in one line, not an OVERFLOW fault at
run time."""
from __future__ import annotations

import re
from pathlib import Path

import pytest

from firmware_py.config import CALIBRATION_Q
from lut_gen.cli import main as lut_main
from specfmt.specfile import SpecError
from specfmt.vehicle import DEFAULT_VEHICLE, load_vehicle

ROOT = Path(__file__).resolve().parent.parent
TEXT = DEFAULT_VEHICLE.read_text()
SECTION = {"wheel_radius_m": "geometry", "half_track_m": "geometry", "com_offset_m": "geometry",
           "mass_kg": "inertia", "inertia_kgm2": "inertia", "torque_limit_nm": "drive",
           "max_wheel_speed_rad_s": "drive", "counts_per_rev": "encoder",
           "counter_bits": "encoder"}


def vehicle(tmp_path, **fields) -> Path:
    text = TEXT
    for name, value in fields.items():
        text, n = re.subn(rf"(?m)^{name} = \S+", f"{name} = {value!r}", text)
        assert n == 1, name
    path = tmp_path / "v.toml"
    path.write_text(text)
    return path


@pytest.mark.parametrize("name", sorted(SECTION))
def test_a_field_past_the_int32_of_its_q_format_is_refused(name, tmp_path):
    past = 2 ** 31 / 2 ** CALIBRATION_Q[name]          # the first value an int32 misses
    value = int(past) if CALIBRATION_Q[name] == 0 else past
    with pytest.raises(SpecError, match=f"{SECTION[name]}.{name}"):
        load_vehicle(vehicle(tmp_path, **{name: value}))


def test_the_derived_constants_are_bounded_too(tmp_path):
    with pytest.raises(SpecError, match="m d"):        # 30000 kg 2 m off the axle
        load_vehicle(vehicle(tmp_path, mass_kg=30000.0, com_offset_m=2.0))
    with pytest.raises(SpecError, match="r / R"):
        load_vehicle(vehicle(tmp_path, wheel_radius_m=1.0, half_track_m=0.001))
    assert load_vehicle(vehicle(tmp_path, mass_kg=30000.0, inertia_kgm2=30000.0,
                                com_offset_m=0.5)).mass_kg == 30000.0


def test_lut_gen_build_refuses_it_in_one_line(tmp_path, capsys):
    rc = lut_main(["build", str(ROOT / "specs" / "paper_fis.toml"), "-o", str(tmp_path / "t.flut"),
                   "--vehicle", str(vehicle(tmp_path, mass_kg=40000.0))])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "inertia.mass_kg" in err[0], err
    assert not (tmp_path / "t.flut").exists()
