"""firmware_c mirrors firmware_py module for module (docs/contracts.md): the C twin of
firmware_py/X.py is firmware_c/src/X.c, which names it in its opening comment; the node's
rooms have their functions under the same names (room_name, or name where static); and the
C files include one another only downwards in firmware_py's layering. Read from the
sources alone: no compiler needed."""
from __future__ import annotations

import ast
import re
from pathlib import Path

import firmware_c

ROOT = Path(__file__).resolve().parent.parent
PY = ROOT / "firmware_py"
SRC = ROOT / "firmware_c" / "src"

# firmware_py's modules whose C side is not src/<name>.c, and where it is
ELSEWHERE = {
    "codes": "firmware_c/include/fw_node.h",           # constants only: the API's enums
    "node": "firmware_c/port/socketcan/fw_node_c.c",   # the process and its bus: a port
    "busio": "firmware_c/port/socketcan/fw_node_c.c",
    "socketcan": "firmware_c/port/socketcan/fw_node_c.c",
}
PY_ONLY = {"__init__", "__main__"}
# src/*.c without a firmware_py module of their name
NOT_TWINS = {"fw_robot", "fx_tables", "fw_hal_host"}   # generated (DBC, tables), the host port

# the node's rooms, checked function for function
ROOMS = ("controller", "config", "intake", "reference", "pose", "tick", "stop", "output",
         "supervision", "laws")
# Python's name -> C's where they differ, with why
RENAMED = {
    "controller.Firmware.__init__": "fw_node_init",
    "controller.Firmware._on_seg_a": "reference_on_seg_a",   # dispatched to the room directly
    "config.FirmwareConfig.problems": "fw_config_ok",
    "config.Calibration.__init__": "calibration_init",
    "config.Calibration.wheel_units": "calibration_wheel_units",
    "reference.velocities_at": "reference_value_at",         # one velocity per call
    "output.tx_counters": "output_next",                     # a counter per id, stepped
    "supervision.Supervisor.__init__": "supervision_init",
}
# Python-side conveniences with no C function: what the binding builds from the C node's
# counters (firmware_c/binding.py), and the rooms' state objects, which C zeroes in
# fw_node_init (their structs are in include/fw_node.h)
NO_C_FUNCTION = {
    "controller.Firmware.summary", "controller.Firmware.overflows", "controller.Firmware.ref_v",
    "intake.Intake.__init__", "reference.Reference.__init__", "pose.Pose.__init__",
    "stop.Stop.__init__",
}
# the rooms' public C functions with no Python function of their name, and what they are
C_ONLY = {
    "intake_slot": "the index of a received id (Python keys its dicts by the id)",
    "fw_config_default": "FirmwareConfig()'s defaults",
    "fw_node_init_expect": "Firmware(..., expect_spec_sha256=...)",
    "fw_node_counters": "the counters Firmware keeps as attributes",
    "fw_table_error_text": "Firmware.table_error",
    "fw_node_auth_counters": "Firmware.auth.counters()",
    "fw_node_auth_next_reserve": "Firmware.auth.next_reserve()",
    "fw_node_auth_reserve": "Firmware.auth.reserve()",
    "fw_aes_cmac": "cmac.aes_cmac, for the binding",
}
CALL_DEF = re.compile(r"^(?:static\s+)?[A-Za-z_][\w \*]*?\b(\w+)\s*\([^;{]*\)\s*\{", re.MULTILINE)


def py_modules() -> list[str]:
    return sorted(p.stem for p in PY.glob("*.py"))


def c_functions(text: str, public: bool = False) -> set[str]:
    """The functions a C file defines (not those it declares or calls); public: without
    the static ones."""
    return {m.group(1) for m in CALL_DEF.finditer(re.sub(r"/\*.*?\*/", "", text, flags=re.DOTALL))
            if not (public and m.group(0).startswith("static"))}


def py_defs(module: str) -> list[str]:
    tree = ast.parse((PY / f"{module}.py").read_text())
    out = []
    for node in tree.body:
        if isinstance(node, ast.FunctionDef):
            out.append(f"{module}.{node.name}")
        elif isinstance(node, ast.ClassDef):
            out += [f"{module}.{node.name}.{f.name}" for f in node.body
                    if isinstance(f, ast.FunctionDef)]
    return out


def test_every_firmware_module_has_its_c_twin_that_names_it():
    bad = []
    for m in py_modules():
        if m in PY_ONLY:
            continue
        twin = ROOT / ELSEWHERE[m] if m in ELSEWHERE else SRC / f"{m}.c"
        if not twin.exists():
            bad.append(f"firmware_py/{m}.py: no {twin.relative_to(ROOT)}")
            continue
        text = twin.read_text()
        # a file of its own names its twin at the top; a shared one where it holds it
        said = text if m in ELSEWHERE else text.split("*/", 1)[0]
        if f"firmware_py/{m}.py" not in re.sub(r"\s*\n\s*\*?\s*", " ", said):
            bad.append(f"{twin.relative_to(ROOT)} does not name firmware_py/{m}.py")
    assert bad == []


def test_firmware_cs_own_table_lists_every_module():
    listed = set(re.findall(r"\b(\w+)\.py\b", firmware_c.__doc__))
    missing = sorted(set(py_modules()) - PY_ONLY - listed)
    assert missing == []


def test_every_core_c_file_is_a_twin():
    py = set(py_modules())
    strays = [p.name for p in sorted(SRC.glob("*.c")) if p.stem not in py | NOT_TWINS]
    assert strays == []
    assert all((SRC / f"{n}.c").exists() for n in NOT_TWINS)


def test_the_rooms_functions_have_their_c_twins():
    core = {p.stem: c_functions(p.read_text()) for p in SRC.glob("*.c")}
    every = set().union(*core.values())
    missing = []
    for room in ROOMS:
        here = core[room]
        for d in py_defs(room):
            if d in NO_C_FUNCTION:
                continue
            if d in RENAMED:
                if RENAMED[d] not in every:
                    missing.append(f"{d}: {RENAMED[d]} not in firmware_c/src")
                continue
            name = d.rsplit(".", 1)[1].lstrip("_")
            if not {name, f"{room}_{name}", f"fw_node_{name}"} & here:
                missing.append(f"{d}: no {room}_{name} in firmware_c/src/{room}.c")
    assert missing == []
    # the lists above name only what exists, so they cannot hide a removed function
    known = {d for r in ROOMS for d in py_defs(r)}
    assert set(RENAMED) | NO_C_FUNCTION <= known, sorted((set(RENAMED) | NO_C_FUNCTION) - known)


def test_the_rooms_public_c_functions_have_their_python_twins():
    renamed = set(RENAMED.values())
    strays = []
    for room in ROOMS:
        names = {d.rsplit(".", 1)[1].lstrip("_") for d in py_defs(room)}
        for fn in sorted(c_functions((SRC / f"{room}.c").read_text(), public=True)):
            base = fn.removeprefix(f"{room}_").removeprefix("fw_node_")
            if base not in names and fn not in renamed and fn not in C_ONLY:
                strays.append(f"firmware_c/src/{room}.c: {fn} has no {room}.{base}")
    assert strays == []
    every = set().union(*(c_functions((SRC / f"{r}.c").read_text()) for r in ROOMS))
    assert set(C_ONLY) <= every, sorted(set(C_ONLY) - every)


def test_the_c_functions_finder_sees_definitions_not_calls():
    text = ("/* void fake(int x) { } */\nstatic int64_t helper(const int *a,\n int b)\n{\n"
            "    return other(a, b);\n}\nvoid room_thing(void) { helper(0, 1); }\n"
            "int decl_only(int);\n")
    assert c_functions(text) == {"helper", "room_thing"}
    assert c_functions(text, public=True) == {"room_thing"}


def py_imports() -> dict[str, set[str]]:
    """firmware_py's own import graph (module -> the modules of firmware_py it imports)."""
    mods = set(py_modules())
    graph = {}
    for m in mods:
        got = set()
        for node in ast.walk(ast.parse((PY / f"{m}.py").read_text())):
            if isinstance(node, ast.ImportFrom) and node.level == 1:
                if node.module:
                    got.add(node.module.split(".")[0])
                else:
                    got |= {a.name for a in node.names}
        graph[m] = got & mods
    return graph


def closure(graph: dict[str, set[str]], start: str) -> set[str]:
    seen, todo = set(), [start]
    while todo:
        for t in graph.get(todo.pop(), ()):
            if t not in seen:
                seen.add(t)
                todo.append(t)
    return seen


def c_includes() -> dict[str, set[str]]:
    """The C rooms' include graph (X.c and X.h -> the other rooms' headers they include)."""
    rooms = {p.stem for p in SRC.glob("*.c")} | {p.stem for p in SRC.glob("*.h")}
    graph: dict[str, set[str]] = {}
    for p in list(SRC.glob("*.c")) + list(SRC.glob("*.h")):
        inc = {h[:-2] for h in re.findall(r'#include\s*"([^"]+)"', p.read_text())}
        graph.setdefault(p.stem, set()).update((inc & rooms) - {p.stem})
    return graph


def test_the_c_rooms_include_only_downwards():
    py, c = py_imports(), c_includes()
    inverted = [f"{a}.c includes {b}.h, but firmware_py's {b} imports {a}"
                for a in sorted(c) for b in sorted(c[a]) if a in closure(py, b)]
    assert inverted == []
    cycles = [a for a in sorted(c) if a in closure(c, a)]
    assert cycles == []
    # what the check stands on: the layering it compares with is there
    assert {"stop", "output"} <= closure(py, "tick") and "tick" in closure(py, "controller")
    assert "stop" in c["tick"] and "output" in c["stop"]
