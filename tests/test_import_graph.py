"""The project's import graph, from the source (AST of every module, imports inside functions
included): no module reaches itself through imports, and each package imports only the
packages docs/contracts.md allows it."""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("specfmt", "lut_gen", "firmware_py", "firmware_c", "plant_sim", "hil")
# package -> the project packages it may import (docs/contracts.md, "Who imports whom")
ALLOWED = {
    "specfmt": set(),
    "firmware_py": set(),
    "firmware_c": {"firmware_py"},
    "lut_gen": {"specfmt", "firmware_py"},
    "plant_sim": {"specfmt"},
    "hil": {"specfmt", "lut_gen", "firmware_py", "firmware_c", "plant_sim"},
}


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def modules() -> dict[str, Path]:
    return {_module_name(p): p for pkg in PACKAGES for p in sorted((ROOT / pkg).rglob("*.py"))}


def imports_of(name: str, path: Path, known) -> set[str]:
    """Project modules `name` imports (a `from X import a` counts as X.a when that is a
    module, else as X)."""
    tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
    pkg = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = pkg[:len(pkg) - (node.level - 1)]
                base = ".".join(up + ([base] if base else []))
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in known else base
                       for a in node.names]
        else:
            continue
        for t in targets:
            # `import a.b.c` of a project module; a name inside a module counts as the module
            while t and t not in known:
                t = t.rpartition(".")[0]
            if t and t != name:
                out.add(t)
    return out


def graph() -> dict[str, set[str]]:
    mods = modules()
    return {m: imports_of(m, p, mods) for m, p in mods.items()}


def find_cycle(g: dict[str, set[str]]) -> list[str] | None:
    """One import cycle as [a, b, ..., a], or None (depth-first search, three colours)."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(v):
        state[v] = 1
        stack.append(v)
        for w in sorted(g[v]):
            if state.get(w) == 1:
                return stack[stack.index(w):] + [w]
            if w not in state:
                found = visit(w)
                if found:
                    return found
        stack.pop()
        state[v] = 2
        return None

    for v in sorted(g):
        if v not in state:
            found = visit(v)
            if found:
                return found
    return None


def test_no_import_cycles():
    cycle = find_cycle(graph())
    assert cycle is None, " -> ".join(cycle)


@pytest.mark.parametrize("pkg", PACKAGES)
def test_package_imports_only_what_the_contract_allows(pkg):
    bad = sorted(f"{m} imports {t}" for m, ts in graph().items() if m.split(".")[0] == pkg
                 for t in ts if t.split(".")[0] != pkg and t.split(".")[0] not in ALLOWED[pkg])
    assert bad == []


def test_the_checker_sees_cycles_and_lazy_imports(tmp_path):
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None
    src = tmp_path / "m.py"
    src.write_text("def f():\n    from hil.compare import clean_json\n"
                   "from . import wire\nimport plant_sim.model\nimport numpy\n")
    known = {"hil.compare", "hil.wire", "hil", "plant_sim.model", "plant_sim"}
    assert imports_of("hil.m", src, known) == {"hil.compare", "hil.wire", "plant_sim.model"}


TEST_ONLY = {"skfuzzy", "networkx", "scipy"}     # pyproject's test extra, not the runtime


def test_no_package_imports_a_test_only_dependency():
    bad = []
    for name, path in modules().items():
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            mods = ([a.name for a in node.names] if isinstance(node, ast.Import)
                    else [node.module or ""] if isinstance(node, ast.ImportFrom) and not node.level
                    else [])
            bad += [f"{name}: {m}" for m in mods if m.split(".")[0] in TEST_ONLY]
    assert bad == []


# firmware_py's rooms (docs/contracts.md), layered as the C twin's modules are: each may
# import only the rooms below it; none imports the node (controller) or the process (node)
FIRMWARE_ROOMS = {
    "codes": set(), "fx": set(), "wire": set(),
    "config": {"codes", "fx"},
    "laws": {"fx"}, "supervision": {"fx"},
    "intake": {"wire"},
    "reference": {"fx"},
    "pose": {"fx"},
    "output": {"fx", "wire"},
    "cmac": set(), "secoc": {"cmac", "wire"},
    "stop": {"codes", "output", "pose", "supervision"},
    "tick": {"codes", "fx", "laws", "output", "stop", "supervision"},
    "lut_table": {"codes"}, "fuzzy_rules": {"lut_table"}, "lut": {"fuzzy_rules", "lut_table"},
    "controller": {"codes", "config", "fx", "intake", "lut", "output", "pose", "reference",
                   "secoc", "stop", "supervision", "tick", "wire"},
}


def test_firmware_rooms_import_only_the_rooms_below():
    g = graph()
    bad = []
    for room, allowed in FIRMWARE_ROOMS.items():
        got = {t.removeprefix("firmware_py.") for t in g[f"firmware_py.{room}"]
               if t.startswith("firmware_py.")}
        bad += [f"firmware_py.{room} imports firmware_py.{t}" for t in sorted(got - allowed)]
    assert bad == []
    rooms = {f"firmware_py.{r}" for r in FIRMWARE_ROOMS}
    assert rooms <= set(g), sorted(rooms - set(g))


# hil's rooms (docs/contracts.md): each may import, of hil, its own modules, the top-level
# ones every room shares (errors, scenarios) and the rooms named here
HIL_TOP = {"hil", "hil.__main__", "hil.cli", "hil.errors", "hil.scenarios"}
HIL_ROOMS = {
    "bus": {"sandbox"},             # channel asks sandbox.backends whether the host has CAN
    "report": {"bus"},
    "run": {"bus", "report", "engine"},
    "engine": {"bus", "report", "run"},
    "sandbox": {"report"},          # guest forwards the live view (report.live_forward)
    "studies": {"bus", "report", "run", "sandbox"},
    "commands": {"bus", "report", "run", "studies", "engine", "sandbox"},
}


def _hil_room(mod: str) -> str | None:
    parts = mod.split(".")
    return parts[1] if len(parts) > 1 and parts[1] in HIL_ROOMS else None


def test_hil_modules_live_in_rooms():
    loose = sorted(m for m in graph() if m.startswith("hil") and m not in HIL_TOP
                   and _hil_room(m) is None)
    assert loose == []


def test_hil_rooms_import_only_the_rooms_they_may():
    bad = []
    for m, ts in graph().items():
        room = _hil_room(m)
        if room is None:
            continue
        for t in ts:
            if t.split(".")[0] != "hil" or t in HIL_TOP - {"hil.cli", "hil.__main__"}:
                continue
            other = _hil_room(t)
            if other != room and other not in HIL_ROOMS[room]:
                bad.append(f"{m} imports {t}")
    assert sorted(bad) == []
