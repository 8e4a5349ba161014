"""Short fuzz runs (the long one is `make fuzz`): no byte sequence crashes a frame handler or
puts its state machine in an illegal state, and no edit of a spec or scenario file gives
anything but a SpecError that names the file."""
import warnings
from pathlib import Path

import pytest

from hil.studies.fuzz import frames, fuzz_firmware, fuzz_loader, fuzz_plant

ROOT = Path(__file__).resolve().parent.parent
N_FRAMES = 20_000


@pytest.fixture(scope="module")
def table(paper_flut):
    return paper_flut.read_bytes()


def test_generator_is_reproducible_and_mixed():
    a = list(frames(5, 3000))
    assert a == list(frames(5, 3000))
    assert a != list(frames(6, 3000))
    lengths = {len(d) for _, d in a}
    assert lengths == set(range(9))                     # every DLC, including the wrong ones
    assert len({i for i, _ in a}) > 50                  # foreign ids as well as the DBC's


def test_firmware_survives_fuzzed_frames(table):
    res = fuzz_firmware(seed=11, n=N_FRAMES, table_bytes=table)
    # the run exercised the paths that matter, not only the drop path
    assert res["armed_frames"] > 0 and res["ticks"] > 0
    assert all(res["drop_reasons"][k] > 0 for k in ("length", "crc", "counter", "content"))


def test_firmware_without_a_table_survives_and_never_arms():
    from firmware_py.controller import STATE_ARMED, Firmware
    fw = Firmware(None)
    for i, (arb, data) in enumerate(frames(3, 5000)):
        fw.on_frame(arb, data, i * 500)
        assert fw.state != STATE_ARMED


def test_plant_survives_fuzzed_frames():
    from specfmt.scenario import load_scenario
    res = fuzz_plant(seed=11, n=N_FRAMES, scenario=load_scenario(ROOT / "scenarios/short_smoke.toml"))
    assert res["frames"] == N_FRAMES


@pytest.mark.parametrize("loader,path", [
    ("specfmt.fis_spec:load_spec", "specs/paper_fis.toml"),
    ("specfmt.scenario:load_scenario", "scenarios/lateral_offset.toml"),
    ("specfmt.vehicle:load_vehicle", "specs/vehicle.toml"),
])
def test_loaders_give_clear_errors_on_mutated_files(loader, path, tmp_path):
    import importlib
    mod, fn = loader.split(":")
    load = getattr(importlib.import_module(mod), fn)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = fuzz_loader(load, ROOT / path, seed=2, n=300, tmp_dir=tmp_path)
    assert res["rejected"] > 50          # the mutations do break files
