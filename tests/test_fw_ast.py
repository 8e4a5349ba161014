"""firmware_py is integer-only: no float literals, no `/`, no float(), no math/numpy, no
imports of the other packages, no float-valued clock calls (walks every .py file)."""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parent.parent / "firmware_py"
BANNED_MODULES = {"math", "cmath", "numpy", "decimal", "fractions", "statistics",
                  "lut_gen", "plant_sim", "hil", "specfmt"}
BANNED_CALLS = {"float", "complex"}
# clock and sleep calls that take or return float seconds
BANNED_ATTR_CALLS = {("time", "time"), ("time", "monotonic"), ("time", "perf_counter"),
                     ("time", "sleep"), ("time", "process_time")}


def violations(source: str, name: str = "<src>") -> list[str]:
    tree = ast.parse(source, name)
    found = []

    def where(node):
        return f"{name}:{getattr(node, 'lineno', '?')}"

    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, (float, complex)):
            found.append(f"{where(node)}: float literal {node.value!r}")
        elif isinstance(node, ast.BinOp) and isinstance(node.op, ast.Div):
            found.append(f"{where(node)}: '/' (use // or a shift)")
        elif isinstance(node, ast.AugAssign) and isinstance(node.op, ast.Div):
            found.append(f"{where(node)}: '/=' (use //= or a shift)")
        elif isinstance(node, ast.Call):
            f = node.func
            if isinstance(f, ast.Name) and f.id in BANNED_CALLS:
                found.append(f"{where(node)}: {f.id}()")
            if (isinstance(f, ast.Attribute) and isinstance(f.value, ast.Name)
                    and (f.value.id, f.attr) in BANNED_ATTR_CALLS):
                found.append(f"{where(node)}: {f.value.id}.{f.attr}() uses float seconds")
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.split(".")[0] in BANNED_MODULES:
                    found.append(f"{where(node)}: import {alias.name}")
        elif isinstance(node, ast.ImportFrom):
            mod = (node.module or "").split(".")[0]
            if node.level == 0 and mod in BANNED_MODULES:
                found.append(f"{where(node)}: from {node.module} import ...")
    return found


def package_files():
    return sorted(PKG.rglob("*.py"))


def test_package_has_the_modules():
    names = {p.name for p in package_files()}
    assert {"__init__.py", "fx.py", "wire.py", "laws.py", "controller.py", "supervision.py",
            "node.py", "__main__.py", "lut.py", "lut_table.py", "fuzzy_rules.py", "codes.py",
            "config.py", "intake.py", "reference.py", "pose.py", "tick.py", "stop.py",
            "output.py"} <= names


@pytest.mark.parametrize("path", package_files(), ids=lambda p: p.name)
def test_integer_only(path):
    assert violations(path.read_text(encoding="utf-8"), str(path)) == []


@pytest.mark.parametrize("src", [
    "x = 0.5", "x = 1e3", "y = a / b", "y /= 2", "z = float(s)", "import math",
    "from numpy import zeros", "import numpy as np", "from plant_sim.vehicle import x", "import specfmt",
    "import hil.bus.channel", "from lut_gen import cli", "import time\ntime.sleep(1)",
    "t = time.monotonic()", "x = 2j",
])
def test_checker_catches(src):
    assert violations(src), src


@pytest.mark.parametrize("src", ["x = a // b", "x = a >> 3", "import time\nt = time.monotonic_ns()",
                                 "from . import fx", "x = int('12')"])
def test_checker_allows(src):
    assert violations(src) == []
