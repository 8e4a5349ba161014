"""Building any Mamdani system: the general artifact (format version 3) from the .fis
corpus, eval / verify / inspect / plot / export-c on it, the C evaluator against the Python
reader, and the refusals (a kind that cannot represent a system, the firmware's shape)."""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from firmware_py import lut as fw
from firmware_py.controller import FAULT_BAD_TABLE, Firmware

ROOT = Path(__file__).resolve().parent.parent
CORPUS = ROOT / "tests" / "data" / "fis"
SPEC = ROOT / "specs" / "paper_fis.toml"
TOL = 0.01
FAST = ["--grid-sub", "2", "--grid-even", "9", "--verify-points", "300", "--tol", str(TOL)]


def run(*args):
    return subprocess.run([sys.executable, "-m", "lut_gen", *map(str, args)], cwd=ROOT,
                          capture_output=True, text=True, check=False, timeout=300)


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """Each corpus file imported (no options) and built with the defaults of --for / --kind."""
    d = tmp_path_factory.mktemp("general")
    out = {}
    for name in ("tipper", "hvac_4in", "mf_zoo"):
        toml = d / f"{name}.toml"
        r = run("import-fis", CORPUS / f"{name}.fis", "-o", toml)
        assert r.returncode == 0, r.stderr
        flut = d / f"{name}.flut"
        r = run("build", toml, "-o", flut, "--report", d / name, *FAST)
        assert r.returncode == 0, r.stderr
        assert "general system" in r.stdout and "fw-node refuses it" in r.stdout
        out[name] = (toml, flut, json.loads((d / name / "report.json").read_text()))
    return out


@pytest.mark.parametrize("name", ["tipper", "hvac_4in", "mf_zoo"])
def test_general_build_meets_tol_and_reads_back(built, name):
    toml, flut, rep = built[name]
    assert rep["for"] == "general" and rep["format_version"] == 3
    assert rep["tol_met"]["validation_grid"] is True
    # between grid points the error is larger (as for the paper's surface kind; a coarse
    # test grid here): the figure is reported, and bounded
    assert rep["firmware_check"]["max"] and max(rep["firmware_check"]["max"].values()) <= 5 * TOL
    art = fw.load_any(flut.read_bytes())
    from specfmt.fis_spec import load_spec
    spec = load_spec(toml)
    assert art.inputs == tuple(v.name for v in spec.inputs) and art.outputs == tuple(o.name for o in spec.outputs)
    assert art.spec_sha256 == spec.sha256 and art.calibration == {}
    if name == "hvac_4in":
        assert max(len(t.axes) for t in art.tables.values()) == 4     # four-axis tables
    r = run("verify", flut, "--spec", toml, "--points", "200")
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout)
    assert set(res["max"]) == set(art.outputs) and max(res["max"].values()) <= 5 * TOL


def test_firmware_refuses_a_general_artifact(built):
    _, flut, _ = built["tipper"]
    data = flut.read_bytes()
    with pytest.raises(fw.TableError) as ei:
        fw.load_artifact(data)
    msg = str(ei.value)
    assert "not the controller's" in msg and "service, food" in msg and "ex, ey, eth" in msg
    f = Firmware(data)
    assert f.artifact is None and f.fault == FAULT_BAD_TABLE and "not the controller's" in f.table_error
    r = subprocess.run([sys.executable, "-m", "firmware_py", "--channel", "vcan-none", "--table", str(flut)],
                       cwd=ROOT, capture_output=True, text=True, check=False, timeout=60)
    assert r.returncode == 2 and "not the controller's" in r.stderr and "Traceback" not in r.stderr


def test_eval_by_name_and_json(built):
    toml, flut, _ = built["tipper"]
    r = run("eval", flut, "--input", "service=3", "--input", "food=8", "--spec", toml, "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["inputs"] == {"service": 3.0, "food": 8.0} and set(out["table"]) == {"tip"}
    assert abs(out["table"]["tip"] - out["fis"]["tip"]) <= 5 * TOL * 30
    r = run("eval", flut, "--input", "service=3")
    assert r.returncode == 2 and "missing food" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    r = run("eval", flut, "--input", "service=3", "--input", "food=1", "--input", "tips=2")
    assert r.returncode == 2 and "no input 'tips'" in r.stderr
    r = run("eval", flut, "--input", "service", "--input", "food=1")
    assert r.returncode == 2 and "NAME=VALUE" in r.stderr
    r = run("verify", flut, "--spec", SPEC)          # another system's spec
    assert r.returncode == 2 and "not the system of" in r.stderr and "Traceback" not in r.stderr


def test_eval_shorthands_still_work_on_the_paper_artifact(paper_flut):
    a = run("eval", paper_flut, "--ex", "0.02", "--ey", "-0.01", "--eth", "0.3", "--json")
    b = run("eval", paper_flut, "--input", "ex=0.02", "--input", "ey=-0.01", "--input", "eth=0.3", "--json")
    assert a.returncode == 0 and b.returncode == 0, a.stderr + b.stderr
    assert json.loads(a.stdout) == json.loads(b.stdout)
    assert set(json.loads(a.stdout)["table"]) == {"kx", "ky", "kth", "kd"}


def test_inspect_and_plot(built, tmp_path):
    toml, flut, _ = built["hvac_4in"]
    r = run("inspect", flut, "--json")
    assert r.returncode == 0, r.stderr
    info = json.loads(r.stdout)
    assert info["format_version"] == 3 and info["firmware"] is False
    assert [i["name"] for i in info["inputs"]] == ["temp", "humidity", "people", "hour"]
    assert info["inputs"][0]["range"] == [10.0, 35.0]
    r = run("inspect", flut)
    assert r.returncode == 0 and "not the controller's" in r.stdout
    r = run("plot", toml, "-o", tmp_path)
    assert r.returncode == 0, r.stderr
    pngs = sorted(p.name for p in tmp_path.glob("*.png"))
    assert "surfaces.png" in pngs and "fan_temp_humidity.png" in pngs and "valve_people_hour.png" in pngs


@pytest.mark.parametrize("name", ["tipper", "hvac_4in"])
def test_export_c_is_a_standalone_evaluator(built, tmp_path, name):
    cc = shutil.which("gcc") or shutil.which("cc")
    if not cc:
        pytest.skip("no C compiler")
    _, flut, _ = built[name]
    art = fw.load_any(flut.read_bytes())
    h = tmp_path / "sys.h"
    r = run("export-c", flut, "-o", h)
    assert r.returncode == 0, r.stderr
    n, m = len(art.inputs), len(art.outputs)
    c = tmp_path / "run.c"
    c.write_text('#include <stdio.h>\n#include "sys.h"\nint main(void) {\n'
                 f'    long a[{n}]; int32_t x[{n}], y[{m}];\n'
                 '    for (;;) {\n'
                 f'        for (int i = 0; i < {n}; i++) if (scanf("%ld", &a[i]) != 1) return 0;\n'
                 f'        for (int i = 0; i < {n}; i++) x[i] = (int32_t)a[i];\n'
                 '        sys_eval(x, y);\n'
                 f'        for (int i = 0; i < {m}; i++) printf("%d ", y[i]);\n'
                 '        printf("\\n");\n    }\n}\n')
    exe = tmp_path / "run"
    r = subprocess.run([cc, "-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-Wno-unused-const-variable",
                        "-o", str(exe), str(c)], capture_output=True, text=True, check=False, timeout=60)
    assert r.returncode == 0, r.stderr
    rng = np.random.default_rng(8)
    pts = []
    for lo, hi in art.input_ranges:            # inside, at and beyond the ranges
        span = hi - lo
        pts.append(rng.integers(lo - span // 4, hi + span // 4, 4000))
    pts = np.stack(pts, axis=1).tolist()
    pts += [[lo for lo, _ in art.input_ranges], [hi for _, hi in art.input_ranges]]
    for t in art.tables.values():              # every breakpoint, and one off it
        for k, (a, b) in enumerate(zip(t.axes, t.bps)):
            for v in b:
                p = [lo for lo, _ in art.input_ranges]
                p[a] = v + (k % 2)
                pts.append(p)
    r = subprocess.run([str(exe)], input="\n".join(" ".join(map(str, p)) for p in pts) + "\n",
                       capture_output=True, text=True, check=False, timeout=60)
    got = [tuple(map(int, line.split())) for line in r.stdout.splitlines()]
    assert len(got) == len(pts)
    assert [(p, g) for p, g in zip(pts, got) if g != art.values(*p)] == []


def test_firmware_build_says_what_is_missing(tmp_path):
    # the controller's shape but no classical gains (a MATLAB save of the paper's system)
    no_cl = tmp_path / "no_classical.toml"
    text = SPEC.read_text()
    start = text.index("[classical]")
    no_cl.write_text(text[:start] + text[text.index("[inputs.ex]"):])
    r = run("build", no_cl, "-o", tmp_path / "x.flut")
    assert r.returncode == 2 and "--for firmware" in r.stderr and "no [classical] gains" in r.stderr
    # a general system asked for the firmware
    r = run("import-fis", CORPUS / "tipper.fis", "-o", tmp_path / "t.toml")
    r = run("build", tmp_path / "t.toml", "-o", tmp_path / "x.flut", "--for", "firmware")
    assert r.returncode == 2, r.stderr
    err = r.stderr.strip().splitlines()[-1]
    assert "inputs must be ex, ey, eth (has service, food: missing ex, ey, eth" in err
    assert "outputs must be kx, ky, kth, kd" in err and "--for general" in err
    r = run("build", tmp_path / "t.toml", "-o", tmp_path / "x.flut", "--kind", "rules")
    assert r.returncode == 2 and "a general system builds as --kind surface" in r.stderr


@pytest.mark.parametrize("edit,reason", [
    (('and_method = "min"', 'and_method = "prod"'), "and_method prod"),
    (('aggregation = "max"', 'aggregation = "sum"'), "aggregation sum"),
    (('implication = "min"', 'implication = "prod"'), "implication prod"),
    (('sets.M = { type = "trimf", params = [20.0, 30.0, 40.0] }',
      'sets.M = { type = "gaussmf", params = [5.0, 30.0] }'), "kx.M is gaussmf (not piecewise linear"),
    (('  ["S", "S", "S+",  "S", "S", "S", "S"],  #  1\n',
      '  ["S", "S", "S+",  "S", "S", "S", "S"],  #  1\n  ["not S", "-", "S+",  "S", "S", "S", "S"],\n'),
     "NOT (rule 2)"),
])
@pytest.mark.parametrize("kind", ["rules", "exact"])
def test_rule_kinds_refuse_what_they_cannot_represent(tmp_path, edit, reason, kind):
    text = SPEC.read_text()
    assert edit[0] in text
    sp = tmp_path / "s.toml"
    sp.write_text(text.replace(edit[0], edit[1], 1))
    r = run("build", sp, "-o", tmp_path / "x.flut", "--kind", kind)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    err = r.stderr.strip().splitlines()[-1]
    assert f"the {kind} kind cannot represent this system exactly" in err and reason in err, err
    assert "--kind surface" in err
