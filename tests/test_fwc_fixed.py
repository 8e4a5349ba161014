"""The fixed build of firmware_c for the MCUs (cortexm.mk FIXED=1): the config, the parsed
table, its calibration and supervision computed at build time by the core's own code and
compiled in. On QEMU's Cortex-M4 and M0 it answers firmware_py's recorded calls bit for
bit, links no table parser, and refuses another config; the build's own check of the
generated data catches a value that differs."""
import subprocess

import pytest

from firmware_c import cross
from hil.studies import pil
from test_fwc_support import require

SCENARIO = "scenarios/paper_mixed.toml"
# the start-up's parser and calibration arithmetic, which the fixed build leaves out
PARSER = ("lut_load_artifact", "fuzzy_rules_load_body", "calibration_init",
          "supervision_init", "fw_config_ok", "fw_config_default")


@pytest.fixture(scope="module")
def recording(paper_flut):
    require(cross.toolchain())
    require(None if pil.qemu() else "qemu-system-arm is not installed (bash .ci/sysdeps)")
    return pil.record(SCENARIO, "fuzzy", paper_flut, duration_s=1.0)


@pytest.fixture(scope="module", params=cross.CORES)
def image(request, recording, paper_flut, tmp_path_factory):
    return cross.build(request.param, paper_flut, out_root=tmp_path_factory.mktemp("fixed"),
                       fixed=recording.config)


def test_fixed_build_answers_equal_firmware_py(image, recording, tmp_path):
    res = pil.run(recording, image.core, image.elf, workdir=tmp_path)
    assert pil.mismatches(recording, res) == []
    assert res.outputs == recording.outputs and res.ticked == recording.ticked
    assert len(res.tick_insns()) > 900


def test_fixed_build_links_no_parser_and_holds_the_tables_bytes(image, paper_flut):
    syms = cross.symbols(image.elf)
    assert cross.forbidden(image.elf) == {"float": [], "heap": []}
    assert [n for n in PARSER if n in syms] == []
    assert "fw_table_image_image" not in syms           # the whole file is not linked
    size = cross._symbol_size(image.elf, "fw_fixed_image")
    p = subprocess.run([cross.CROSS + "objcopy", "-O", "binary", "--only-section=.text",
                        str(image.elf), "/dev/stdout"], capture_output=True, check=True)
    at = syms["fw_fixed_image"]
    data = paper_flut.read_bytes()
    # the bytes the tick reads: the file's tail without its CRC
    assert 0 < size < len(data) and p.stdout[at:at + size] == data[len(data) - 4 - size:-4]


def test_fixed_build_refuses_another_config(image, recording, tmp_path):
    import dataclasses
    other = dataclasses.replace(recording.config, telemetry_every=recording.config.telemetry_every + 1)
    rec = pil.Recording(other, recording.inputs[:10], recording.outputs[:10], recording.ticked[:10])
    with pytest.raises(pil.PilError, match="config is refused"):
        pil.run(rec, image.core, image.elf, workdir=tmp_path)


def test_the_builds_check_of_the_generated_data_fails_on_a_changed_value(paper_flut, tmp_path):
    """fixed-check compares the header with what the start-up computes: one number of the
    calibration changed is caught; the generator refuses a field it does not know."""
    require(cross.toolchain())
    argv = ["make", "-s", "-C", str(cross.ROOT), "-f", "firmware_c/cortexm.mk", "FIXED=1",
            f"OUT={tmp_path}", f"TABLE={paper_flut}", "KINDS=rules", "FIXED_CONFIG=lag_ticks=0"]
    subprocess.run(argv + [f"{tmp_path}/fw_fixed.h"], check=True, capture_output=True)
    header = (tmp_path / "fw_fixed.h").read_text()
    ok = subprocess.run(argv + ["fixed-check", f"FIXED_H={tmp_path}/fw_fixed.h"],
                        capture_output=True, text=True)
    assert ok.returncode == 0, ok.stderr
    assert ".lag_ticks" not in header and "{0, 50, 0, 1," in header   # lag_ticks=0 applied
    bad = header.replace(".tau_limit_q16 = INT64_C(", ".tau_limit_q16 = INT64_C(1", 1)
    assert bad != header
    (tmp_path / "bad.h").write_text(bad)
    p = subprocess.run(argv + ["fixed-check", f"FIXED_H={tmp_path}/bad.h"],
                       capture_output=True, text=True)
    assert p.returncode != 0 and "the generated calibration differs" in p.stderr
    p = subprocess.run([str(tmp_path / "host" / "fixed_gen"), str(paper_flut), "lag=0"],
                       capture_output=True, text=True)
    assert p.returncode == 2 and p.stderr.count("\n") == 1 and "lag=0" in p.stderr
