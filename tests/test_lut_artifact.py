"""lut-gen build -> .flut -> firmware_py.lut: determinism, accuracy, corruption, CLI errors, .fis."""
from __future__ import annotations

import json
import re
import struct
import subprocess
import sys
import zlib
from pathlib import Path

import numpy as np
import pytest

from firmware_py import lut as fw
from lut_gen.build import random_points, verify
from lut_gen.fis_io import read_fis, to_fis
from lut_gen.mamdani import FIS
from specfmt.fis_spec import load_spec

ROOT = Path(__file__).resolve().parent.parent
SPEC = ROOT / "specs" / "paper_fis.toml"
TOL = 0.02
# a coarse candidate grid keeps the build a few seconds; the code path is the default one
FAST = ["--kind", "surface", "--grid-sub", "2", "--grid-even", "9", "--tol", str(TOL), "--verify-points", "200"]


def run(*args, cwd=ROOT):
    return subprocess.run([sys.executable, "-m", "lut_gen", *map(str, args)], cwd=cwd,
                          capture_output=True, text=True, timeout=120)


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    d = tmp_path_factory.mktemp("lut")
    a, b = d / "a.flut", d / "b.flut"
    r1 = run("build", SPEC, "-o", a, "--report", d / "rep", *FAST)
    assert r1.returncode == 0, r1.stderr
    r2 = run("build", SPEC, "-o", b, *FAST)
    assert r2.returncode == 0, r2.stderr
    return d, a.read_bytes(), b.read_bytes()


def test_same_inputs_same_bytes(built):
    _, a, b = built
    assert a == b


def test_artifact_loads_and_carries_calibration(built):
    _, a, _ = built
    art = fw.load_artifact(a)
    spec = load_spec(SPEC)
    assert art.spec_sha256 == spec.sha256
    assert art.calibration["wheel_radius_m"] == round(0.1 * (1 << 24))
    assert art.calibration_frac_bits["wheel_radius_m"] == 24
    assert art.calibration["control_period_us"] == 1000
    assert art.calibration["kc_x"] == 20 << 16 and art.calibration["kd"] == 30 << 16
    assert len(art.tables["kth"].axes) == 1            # k_theta depends on e_theta only


def test_table_error_within_tol_on_fresh_points(built):
    d, a, _ = built
    art = fw.load_artifact(a)
    fis = FIS.from_spec(load_spec(SPEC))
    rep = json.loads((d / "rep" / "report.json").read_text())
    res = verify(art, fis, points=300, seed=987)
    for name, e in res["max"].items():
        # the compiler meets tol on its validation grid; between grid points the error is
        # up to about twice that (see report.json firmware_check): assert that bound
        assert rep["outputs"][name]["max_err"] <= TOL
        assert e <= 2.5 * TOL, (name, e)
    # the report says where tol holds, and what the random points measured
    met = rep["tol_met"]
    assert met["validation_grid"] is True
    worst = max(rep["firmware_check"]["max"].values())
    assert met["random_points_max"] == worst and met["random_points"] == (worst <= TOL)


def test_build_help_says_where_tol_holds():
    r = run("build", "--help")
    text = " ".join(r.stdout.split())
    assert "met on the validation grid" in text and "random points" in text


def test_gains_signed_inputs_and_clamping(built):
    _, a, _ = built
    art = fw.load_artifact(a)
    q = lambda x: int(round(x * 65536))
    assert art.gains(q(0.02), q(-0.01), q(0.3)) == art.gains(q(-0.02), q(0.01), q(0.3))
    assert art.gains(q(5.0), q(5.0), q(0.3)) == art.gains(q(0.2), q(0.2), q(0.3))
    g0 = art.gains(0, 0, 0)
    assert all(isinstance(g, int) for g in g0)
    # e = 0: the S sets' centroids, which the spec centres on the classical gains
    assert [round(g / 65536, 2) for g in g0] == [20.0, 20.0, 5.0, 30.0]


def test_report_has_theorem_checks_and_uniform_comparison(built):
    d, _, _ = built
    rep = json.loads((d / "rep" / "report.json").read_text())
    th = rep["theorem_III_1"]
    assert th["K_zero_iff_e_zero"]["holds"] is False
    assert th["ky_positive_everywhere"]["holds"] is True
    assert rep["uniform_same_bytes"]["bytes"] == rep["table_bytes"]
    assert max(rep["uniform_same_bytes"]["max"].values()) > max(o["max_err"] for o in rep["outputs"].values())
    assert (d / "rep" / "surfaces.png").stat().st_size > 10000


def _recrc(b: bytearray) -> bytes:
    b[-4:] = struct.pack("<I", zlib.crc32(bytes(b[:-4])))
    return bytes(b)


def test_corrupted_artifacts_are_refused(built):
    _, a, _ = built
    rng = np.random.default_rng(5)
    for pos in rng.integers(0, len(a), 20):
        bad = bytearray(a)
        bad[pos] ^= 1 << int(rng.integers(0, 8))
        with pytest.raises(fw.TableError) as ei:
            fw.load_artifact(bytes(bad))
        assert ei.value.code == fw.BAD_TABLE
    for n in (0, 10, 63, len(a) // 2, len(a) - 1):
        with pytest.raises(fw.TableError, match="truncated|short"):
            fw.load_artifact(a[:n])
    wrong = bytearray(a)
    wrong[4:6] = struct.pack("<H", 2)
    with pytest.raises(fw.TableError, match="version 2"):
        fw.load_artifact(_recrc(wrong))
    # a consistent CRC does not make bad content acceptable: unsorted breakpoints
    art = fw.load_artifact(a)
    off = fw.HEADER.size + 3 * fw.INPUT.size + len(art.calibration) * fw.CALIB.size + 4 * fw.TABLE.size
    unsorted = bytearray(a)
    unsorted[off:off + 4] = struct.pack("<i", 1 << 30)
    with pytest.raises(fw.TableError, match="sorted|end breakpoint"):
        fw.load_artifact(_recrc(unsorted))


def test_repeated_breakpoint_holds_a_jump():
    # axis 0..2 with a repeated breakpoint at 1: left limit 10, right limit 20
    t = fw.Table("k", 16, (0,), ((0, 65536, 65536, 131072),), (0, 10 << 16, 20 << 16, 20 << 16))
    assert t.lookup((65535,)) < 10 << 16
    assert t.lookup((65536,)) == 20 << 16
    assert t.lookup((32768,)) == 5 << 16


def test_cli_bad_spec_is_one_clean_line(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(SPEC.read_text().replace('["S", "S", "S+",  "S", "S", "S", "S"],  #  1',
                                            '["S", "S", "S+",  "S", "XL", "S", "S"],  #  1'))
    r = run("build", bad, "-o", tmp_path / "x.flut")
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    assert str(bad) in r.stderr and "rules.table[0]" in r.stderr and "'XL'" in r.stderr
    nan = tmp_path / "nan.toml"
    nan.write_text(SPEC.read_text().replace("range = [10.0, 60.0]", "range = [nan, 60.0]", 1))
    r = run("build", nan, "-o", tmp_path / "x.flut")
    assert r.returncode == 2 and "outputs.kx.range" in r.stderr and "Traceback" not in r.stderr


def test_cli_directory_or_binary_input_is_one_plain_line(tmp_path):
    binary = tmp_path / "b.bin"
    binary.write_bytes(b"\x89PNG\r\n\x1a\n\xff\xfe")
    for verb, f in (("build", tmp_path), ("build", binary), ("import-fis", tmp_path),
                    ("import-fis", binary)):
        r = run(verb, f, "-o", tmp_path / "x.out")
        assert r.returncode == 2, (verb, f, r.stderr)
        err = r.stderr.strip()
        assert err.count(str(f)) == 1 and "Errno" not in err and "codec" not in err, err
        assert "is a directory" in err or "not a text file" in err


def test_cli_missing_rule_is_a_warning(tmp_path):
    sp = tmp_path / "few.toml"
    sp.write_text(SPEC.read_text().replace('  ["H", "H", "S-",  "H", "H", "S", "H"],  # 45\n', ""))
    spec = load_spec(sp)
    assert any("no rule for ex=H, ey=H, eth=S-" in w for w in spec.warnings)


def test_cli_missing_rule_where_no_other_fires_names_the_rule(tmp_path):
    sp = tmp_path / "gap.toml"
    sp.write_text(SPEC.read_text().replace('  ["M", "M", "M+",  "M", "M", "M", "M"],  # 14\n', ""))
    r = run("build", sp, "-o", tmp_path / "x.flut")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    err = r.stderr.strip().splitlines()[-1]
    assert str(sp) in err and "rules.table has no rule for ex=M, ey=M, eth=M+" in err
    assert "fix the sets" not in err


def test_cli_inspect_and_eval(built, tmp_path):
    d, a, _ = built
    f = tmp_path / "a.flut"
    f.write_bytes(a)
    r = run("inspect", f)
    assert r.returncode == 0 and "CRC32" in r.stdout and "kth" in r.stdout
    r = run("eval", f, "--ex", "0.02", "--ey", "-0.01", "--eth", "0.3", "--spec", SPEC, "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    for k in ("kx", "ky", "kth", "kd"):
        assert abs(out["table"][k] - out["fis"][k]) < 2.5 * TOL * 70
    assert "not built from" not in r.stderr
    other = tmp_path / "other.toml"
    other.write_text(SPEC.read_text() + "\n# edited\n")
    r = run("eval", f, "--ex", "0.02", "--ey", "-0.01", "--eth", "0.3", "--spec", other)
    assert r.returncode == 0 and f"{f} was not built from {other}" in r.stderr
    f.write_bytes(a[:-1])
    r = run("inspect", f)
    assert r.returncode == 2 and "invalid table" in r.stderr and "truncated" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and r.stdout == ""
    r = run("inspect", f, "--json")
    assert r.returncode == 2 and json.loads(r.stdout)["valid"] is False
    r = run("eval", f, "--ex", "0", "--ey", "0", "--eth", "0")
    assert r.returncode == 2 and "Traceback" not in r.stderr and "truncated" in r.stderr


def test_fis_round_trip_is_lossless(tmp_path):
    spec = load_spec(SPEC)
    text = to_fis(spec)
    assert "[System]" in text and "Version=2.0" in text and "OPP~wrap" in text
    p = tmp_path / "paper.fis"
    p.write_text(text)
    back = read_fis(p)
    assert back.semantic() == spec.semantic()
    r = run("import-fis", p, "-o", tmp_path / "back.toml")
    assert r.returncode == 0, r.stderr
    assert load_spec(tmp_path / "back.toml").semantic() == spec.semantic()


def test_fis_saved_by_matlab_without_our_comments_imports(tmp_path):
    spec = load_spec(SPEC)
    p = tmp_path / "saved_by_matlab.fis"
    p.write_text("".join(l for l in to_fis(spec).splitlines(True) if not l.startswith("%")))
    out = tmp_path / "back.toml"
    r = run("import-fis", p, "-o", out)
    # the controller's inputs and outputs: imported, and told that a firmware build needs
    # the classical gains
    assert r.returncode == 0 and "--classical" in r.stderr and "Traceback" not in r.stderr
    assert load_spec(out).classical == {}
    r = run("import-fis", p, "-o", out, "--classical", "kx=20,ky=20,kth=5,kd=30")
    assert r.returncode == 0, r.stderr
    assert "--magnitude" in r.stderr            # signed inputs assumed, and said so
    back = load_spec(out)
    assert back.inputs[2].wrap and [s.label for s in back.inputs[2].sets] == \
        [s.label for s in spec.inputs[2].sets]
    r = run("import-fis", p, "-o", out, "--classical", "kx=20,ky=20,kth=5,kd=30",
            "--magnitude", "ex,ey")
    assert r.returncode == 0 and "warning" not in r.stderr, r.stderr

    def system(sp):         # the semantics without the words (description, unit) MATLAB drops
        d = sp.semantic()
        for k in ("inputs", "outputs"):
            d[k] = tuple({f: v for f, v in x.items() if f not in ("description", "unit")}
                         for x in d[k])
        return d
    assert system(load_spec(out)) == system(spec)
    r = run("import-fis", p, "-o", out, "--classical", "kx=20", "--magnitude", "ez")
    assert r.returncode == 2 and "--magnitude: no input 'ez'" in r.stderr
    # numbers rewritten to 4 significant digits (pi as 3.142): the wrap is still recognised
    rounded = tmp_path / "rounded.fis"
    rounded.write_text(re.sub(r"-?\d+\.\d+(e-?\d+)?", lambda m: f"{float(m.group()):.4g}",
                              p.read_text()))
    r = run("import-fis", rounded, "-o", out, "--classical", "kx=20,ky=20,kth=5,kd=30",
            "--magnitude", "ex,ey")
    assert r.returncode == 0, r.stderr
    assert load_spec(out).inputs[2].wrap and len(load_spec(out).inputs[2].sets) == 5


def test_fis_export_means_the_same_system_to_matlab(tmp_path):
    # MATLAB knows no wrap: the wrapped set is exported as two MFs and the rules using it
    # twice. Read it the way MATLAB would (no wrap flag, no folding) and compare outputs.
    spec = load_spec(SPEC)
    text = to_fis(spec).replace("~wrap", "_w")
    text = "\n".join(l for l in text.splitlines() if not l.startswith("% lut_gen: input eth"))
    p = tmp_path / "matlab_view.fis"
    p.write_text(text + "\n")
    plain = read_fis(p)
    assert len(plain.inputs[2].sets) == 6 and not plain.inputs[2].wrap and len(plain.rules) == 54
    fis = FIS.from_spec(spec)
    pts = random_points(fis, 200, 3) / 65536
    a = fis.evaluate(*pts.T)
    b = FIS.from_spec(plain).evaluate(*pts.T)
    assert np.abs(a - b).max() < 1e-9


def test_max_bytes_budget_is_respected_and_beats_uniform(tmp_path):
    out = tmp_path / "small.flut"
    r = run("build", SPEC, "-o", out, "--kind", "surface", "--report", tmp_path, "--max-bytes", "6000",
            "--grid-sub", "2", "--grid-even", "9", "--verify-points", "50")
    assert r.returncode == 0, r.stderr
    rep = json.loads((tmp_path / "report.json").read_text())
    assert rep["table_bytes"] <= 6000
    art = fw.load_artifact(out.read_bytes())
    data = sum(4 * sum(len(b) for b in t.bps) + 2 * len(t.values) for t in art.tables.values())
    assert data <= 6000
    assert max(rep["uniform_same_bytes"]["max"].values()) > max(o["max_err"] for o in rep["outputs"].values())


def test_plot_writes_the_fig5_views(tmp_path):
    r = run("plot", SPEC, "-o", tmp_path)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "fig5_ky_ex_ey.png").stat().st_size > 5000
    assert (tmp_path / "fig5_ky_eth_ey.png").stat().st_size > 5000
