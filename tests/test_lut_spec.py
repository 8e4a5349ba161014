"""Spec loader errors name the file and the field; C header export."""
from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from specfmt.fis_spec import load_spec
from specfmt.specfile import SpecError

ROOT = Path(__file__).resolve().parent.parent
SPEC = ROOT / "specs" / "paper_fis.toml"
TEXT = SPEC.read_text()

CASES = [
    ("empty range", 'range = [0.0, 0.2]', 'range = [0.2, 0.2]', "inputs.ex.range", "empty range"),
    ("duplicate label", 'sets.H = { type = "trapmf", params = [0.025, 0.035, 0.2, 0.2] }',
     'sets.H = { type = "trapmf", params = [0.025, 0.035, 0.2, 0.2] }\nsets.h = { type = "trimf", params = [0.1, 0.15, 0.2] }',
     "inputs.ex.sets.h", "duplicate label"),
    ("two labels one set", 'sets.M = { type = "trimf", params = [20.0, 30.0, 40.0] }',
     'sets.M = { type = "trimf", params = [10.0, 20.0, 30.0] }', "outputs.kx.sets.M", "same shape"),
    ("unknown type", 'sets.OPP = { type = "trapmf"', 'sets.OPP = { type = "gauss"', "inputs.eth.sets.OPP.type", "gauss"),
    ("unsorted params", '[0.0, 0.01, 0.035, 0.07]', '[0.0, 0.035, 0.01, 0.07]', "inputs.ex.sets.M.params", "non-decreasing"),
    ("unsupported method", 'and_method = "min"', 'and_method = "product"', "system.and_method", "not supported"),
    ("bad defuzzifier", 'defuzzifier = "centroid"', 'defuzzifier = "median"', "system.defuzzifier", "median"),
    ("typo field", 'input_samples = 201', 'input_sample = 201', "system.input_sample", "unknown field"),
    # any names: a renamed output is a general system, whose rule columns then do not match
    ("renamed output", '[outputs.kd]', '[outputs.kdd]', "rules.columns", "kdd"),
]


@pytest.mark.parametrize("name,old,new,field,problem", CASES, ids=[c[0] for c in CASES])
def test_bad_spec_names_file_and_field(tmp_path, name, old, new, field, problem):
    assert old in TEXT, name
    p = tmp_path / "bad.toml"
    p.write_text(TEXT.replace(old, new, 1))
    with pytest.raises(SpecError) as ei:
        load_spec(p)
    msg = str(ei.value)
    assert str(p) in msg and field in msg and problem in msg, msg


def test_uncovered_input_is_a_warning(tmp_path):
    p = tmp_path / "gap.toml"
    p.write_text(TEXT.replace('sets.H = { type = "trapmf", params = [0.025, 0.035, 0.2, 0.2] }',
                              'sets.H = { type = "trapmf", params = [0.1, 0.12, 0.2, 0.2] }', 1))
    spec = load_spec(p)
    assert any("inputs.ex.sets: no set covers ex" in w for w in spec.warnings)


def test_export_c_header(tmp_path):
    flut = tmp_path / "t.flut"
    r = subprocess.run([sys.executable, "-m", "lut_gen", "build", str(SPEC), "-o", str(flut), "--kind", "surface",
                        "--max-bytes", "3000",
                        "--grid-sub", "1", "--grid-even", "5", "--verify-points", "20"],
                       cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    h = tmp_path / "paper_lut.h"
    r = subprocess.run([sys.executable, "-m", "lut_gen", "export-c", str(flut), "-o", str(h)],
                       cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    text = h.read_text()
    size = flut.stat().st_size
    assert f"paper_lut_image[{size}]" in text and "paper_lut_ky_values" in text
    assert "#define PAPER_LUT_CAL_CONTROL_PERIOD_US (1000LL)" in text
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc:
        c = tmp_path / "use.c"
        c.write_text('#include "paper_lut.h"\nint main(void){return paper_lut_image[0] == 70 ? 0 : 1;}\n')
        r = subprocess.run([cc, "-std=c99", "-Wall", "-Werror", "-Wno-unused-const-variable", "-o",
                            str(tmp_path / "use"), str(c)], capture_output=True, text=True, timeout=60)
        assert r.returncode == 0, r.stderr
        assert subprocess.run([str(tmp_path / "use")]).returncode == 0


@pytest.mark.parametrize("kind", ["rules", "exact"])
def test_export_c_gains_function_matches_the_python_reader(tmp_path, kind):
    # the C function of the rule-level kinds against firmware_py's gains(), to the LSB, at
    # random points (signed, beyond the ranges too) and at every vertex of every input
    import numpy as np
    from firmware_py.lut import load_artifact
    cc = shutil.which("gcc") or shutil.which("cc")
    if not cc:
        pytest.skip("no C compiler")
    flut = tmp_path / "t.flut"
    r = subprocess.run([sys.executable, "-m", "lut_gen", "build", str(SPEC), "-o", str(flut), "--kind", kind,
                        "--verify-points", "20"], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    h = tmp_path / "paper_lut.h"
    r = subprocess.run([sys.executable, "-m", "lut_gen", "export-c", str(flut), "-o", str(h)],
                       cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert "static inline void paper_lut_gains(" in h.read_text()
    c = tmp_path / "run.c"
    c.write_text('#include <stdio.h>\n#include "paper_lut.h"\nint main(void) {\n'
                 '    long a, b, e; int32_t o[4];\n'
                 '    while (scanf("%ld %ld %ld", &a, &b, &e) == 3) {\n'
                 '        paper_lut_gains((int32_t)a, (int32_t)b, (int32_t)e, o);\n'
                 '        printf("%d %d %d %d\\n", o[0], o[1], o[2], o[3]);\n    }\n    return 0;\n}\n')
    exe = tmp_path / "run"
    r = subprocess.run([cc, "-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-Wno-unused-const-variable",
                        "-o", str(exe), str(c)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    art = load_artifact(flut.read_bytes())
    rng = np.random.default_rng(77)
    n = 12000
    pts = np.stack([rng.integers(-20000, 20000, n), rng.integers(-20000, 20000, n),
                    rng.integers(-205887, 205888, n)], axis=1).tolist()
    spec = load_spec(SPEC)
    verts = [sorted({round(p * 65536) + d for s in v.sets for p in s.params for d in (-1, 0, 1)})
             for v in spec.inputs]
    pts += [[x, verts[1][k % len(verts[1])], verts[2][k % len(verts[2])]] for k, x in enumerate(verts[0])]
    pts += [[verts[0][k % len(verts[0])], y, verts[2][(3 * k) % len(verts[2])]] for k, y in enumerate(verts[1])]
    pts += [[0, 0, 205887], [0, 0, -205887], [655, 1311, 205887]]
    r = subprocess.run([str(exe)], input="\n".join(" ".join(map(str, p)) for p in pts) + "\n",
                       capture_output=True, text=True, timeout=60)
    got = [tuple(map(int, line.split())) for line in r.stdout.splitlines()]
    assert len(got) == len(pts)
    bad = [(p, g) for p, g in zip(pts, got) if g != art.gains(*p)]
    assert bad == []
