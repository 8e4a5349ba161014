"""How the vcan suite is run in a guest (tests/conftest.py): `-m vcan` alone imports only the
test files that name vcan, and the paper table is taken from the host
($HIL_TEST_PAPER_TABLE) only when it is the spec's."""
from pathlib import Path
from types import SimpleNamespace

import conftest

SPEC = Path(__file__).resolve().parent.parent / "specs" / "paper_fis.toml"


def _config(markexpr):
    return SimpleNamespace(getoption=lambda name, default=None: markexpr)


def test_the_vcan_suite_skips_only_test_files_that_never_name_vcan(tmp_path):
    marked = tmp_path / "test_a.py"
    marked.write_text("import pytest\npytestmark = pytest.mark.vcan\n")
    param = tmp_path / "test_b.py"
    param.write_text("import pytest\n@pytest.mark.parametrize('x', [pytest.param(1, "
                     "marks=pytest.mark.vcan)])\ndef test_x(x): pass\n")
    plain = tmp_path / "test_c.py"
    plain.write_text("import numpy\ndef test_y(): pass\n")
    helper = tmp_path / "helpers.py"
    helper.write_text("X = 1\n")
    # a module of tests/ whose parameters carry the mark, imported by a file that never
    # names it (through another helper)
    (tmp_path / "buses.py").write_text("import pytest\nBUSES = [pytest.param('v', "
                                       "marks=pytest.mark.vcan)]\n")
    (tmp_path / "runs.py").write_text("from buses import BUSES\n")
    indirect = tmp_path / "test_d.py"
    indirect.write_text("import pytest\nfrom runs import BUSES\n\n"
                        "@pytest.mark.parametrize('bus', BUSES)\ndef test_z(bus): pass\n")
    other = tmp_path / "test_e.py"
    other.write_text("import helpers\nimport numpy\nfrom os import path\n")
    vcan = _config("vcan")
    got = [conftest.pytest_ignore_collect(p, vcan)
           for p in (marked, param, plain, helper, tmp_path, indirect, other)]
    assert got == [None, None, True, None, None, None, True]
    # any other selection collects everything as pytest would
    for expr in ("", "not vcan", "vcan and not slow"):
        assert conftest.pytest_ignore_collect(plain, _config(expr)) is None


def test_a_prebuilt_table_is_taken_only_when_it_is_the_specs(tmp_path, monkeypatch, paper_flut):
    dest = tmp_path / "taken.flut"
    monkeypatch.delenv(conftest.PREBUILT_TABLE, raising=False)
    assert not conftest._prebuilt_table(SPEC, dest) and not dest.exists()
    monkeypatch.setenv(conftest.PREBUILT_TABLE, str(paper_flut))
    assert conftest._prebuilt_table(SPEC, dest)
    assert dest.read_bytes() == paper_flut.read_bytes()
    other = tmp_path / "other_spec.toml"
    other.write_bytes(SPEC.read_bytes() + b"\n# another spec's bytes\n")
    dest.unlink()
    assert not conftest._prebuilt_table(other, dest) and not dest.exists()
    junk = tmp_path / "junk.flut"
    junk.write_bytes(b"not a table")
    monkeypatch.setenv(conftest.PREBUILT_TABLE, str(junk))
    assert not conftest._prebuilt_table(SPEC, dest) and not dest.exists()
    monkeypatch.setenv(conftest.PREBUILT_TABLE, str(tmp_path / "missing.flut"))
    assert not conftest._prebuilt_table(SPEC, dest)
