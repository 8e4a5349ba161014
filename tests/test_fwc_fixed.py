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


@pytest.fixture(scope="module")
def images(recording, paper_flut, tmp_path_factory):
    """The fixed image of each core, built once when a test first needs it."""
    root, built = tmp_path_factory.mktemp("fixed"), {}

    def get(core):
        if core not in built:
            built[core] = cross.build(core, paper_flut, out_root=root, fixed=recording.config)
        return built[core]
    return get


@pytest.fixture(params=cross.CORES)
def image(request, images):
    return images(request.param)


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


def test_the_builds_check_of_the_generated_data_fails_on_a_changed_value(images, recording,
                                                                         paper_flut):
    """fixed-check (which every fixed build runs) compares the header with what the
    start-up computes: one number of the calibration changed is caught; the generator
    refuses a field it does not know, in one line."""
    b = images("m4")
    header = (b.dir / "fw_fixed.h").read_text()
    assert "{0, 4000, 0, 1," in header          # the recording's stale_ticks, lag_ticks
    bad = header.replace(".tau_limit_q16 = INT64_C(", ".tau_limit_q16 = INT64_C(1", 1)
    assert bad != header
    (b.dir / "bad.h").write_text(bad)
    p = subprocess.run(["make", "-s", "-C", str(cross.ROOT), "-f", "firmware_c/cortexm.mk",
                        "FIXED=1", f"OUT={b.dir}", f"TABLE={paper_flut}", "KINDS=rules",
                        "FIXED_CONFIG=" + " ".join(cross.fixed_args(recording.config)),
                        "fixed-check", f"FIXED_H={b.dir}/bad.h"], capture_output=True, text=True)
    assert p.returncode != 0 and "the generated calibration differs" in p.stderr
    p = subprocess.run([str(b.dir / "host" / "fixed_gen"), str(paper_flut), "lag=0"],
                       capture_output=True, text=True)
    assert p.returncode == 2 and p.stderr.count("\n") == 1 and "lag=0" in p.stderr
