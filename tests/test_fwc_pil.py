"""Processor-in-the-loop: firmware_c's node on QEMU's Cortex-M4 (mps2-an386) and Cortex-M0
(microbit, running the M0+ build), fed the calls recorded from firmware_py in a lockstep
run of paper_mixed, answers the same frames bit for bit; the instruction counts are
exact and repeatable. (The first seconds here; bench/firmware_c.py runs the whole 30 s.)"""
import pytest

from firmware_c import cross
from hil.studies import pil
from test_fwc_support import require

SCENARIO = "scenarios/paper_mixed.toml"
DURATION_S = 1.5        # start-up, the segment stream, arming, 1500 ticks


def _tools():
    require(cross.toolchain())
    require(None if pil.qemu() else "qemu-system-arm is not installed (bash .ci/sysdeps)")


@pytest.fixture(scope="module")
def images(paper_flut, tmp_path_factory):
    _tools()
    root = tmp_path_factory.mktemp("pil")
    return {core: cross.build(core, paper_flut, out_root=root).elf for core in cross.CORES}


@pytest.fixture(scope="module", params=("fuzzy", "classical"))
def recording(request, paper_flut):
    return request.param, pil.record(SCENARIO, request.param, paper_flut, duration_s=DURATION_S)


@pytest.mark.parametrize("core", cross.CORES)
def test_pil_answers_equal_firmware_py(images, recording, core, tmp_path):
    _, rec = recording
    res = pil.run(rec, core, images[core], workdir=tmp_path)
    assert pil.mismatches(rec, res) == []
    assert res.outputs == rec.outputs and res.ticked == rec.ticked
    ticks = res.tick_insns()
    assert len(ticks) > 1000 and len(rec.torque_frames()) == len(ticks)
    assert min(ticks) > 100            # a control tick is real work on either core
    assert 0 < res.stack_bytes < 4096


def test_pil_sees_a_changed_answer(images, recording, tmp_path):
    """The comparison can fail: one torque byte of firmware_py's record changed is found
    at exactly that input."""
    _, rec = recording
    i, data = rec.torque_frames()[100]
    res = pil.run(rec, "m4", images["m4"], workdir=tmp_path)
    bad = [list(o) for o in rec.outputs]
    k = next(j for j, (a, d) in enumerate(bad[i]) if d == data)
    bad[i][k] = (bad[i][k][0], bytes([data[0] ^ 1]) + data[1:])
    changed = pil.Recording(rec.config, rec.inputs, bad, rec.ticked)
    found = pil.mismatches(changed, res)
    assert len(found) == 1 and found[0].startswith(f"input {i} ")


def test_instruction_counts_are_exact_and_repeatable(images, recording, tmp_path):
    _, rec = recording
    short = pil.Recording(rec.config, rec.inputs[:400], rec.outputs[:400], rec.ticked[:400])
    a = pil.run(short, "m0plus", images["m0plus"], workdir=tmp_path / "a")
    b = pil.run(short, "m0plus", images["m0plus"], workdir=tmp_path / "b")
    assert a.insns == b.insns and a.total_insns == b.total_insns
    assert a.marker_insns > 0
    # the calls' instructions are a part of the whole run's
    assert sum(a.insns) + (len(a.insns) + 1) * a.marker_insns < a.total_insns
