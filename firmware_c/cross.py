"""firmware_c cross-built for a Cortex-M (firmware_c/cortexm.mk) and what the image holds:
flash and RAM (arm-none-eabi-size), the worst stack of the node's entry points (gcc's
-fstack-usage and -fcallgraph-info), and the symbols it pulls in (no floating-point
helper, no heap).

    python -m firmware_c.cross --core m4 --table build/paper.flut     (prints the figures)
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
CORES = ("m4", "m0plus")
CROSS = "arm-none-eabi-"
ENTRY_POINTS = ("fw_node_init", "fw_node_on_frame", "fw_node_on_timer")
# what an integer-only core without a heap must not reach: the soft-float routines of
# libgcc (ARM EABI names and the generic ones) and the allocator
FLOAT_HELPER = re.compile(r"^(__aeabi_[fd]\w*|__aeabi_[iu]?[il]2[fd]|__aeabi_[fd]2\w+|"
                          r"__(add|sub|mul|div|neg|cmp|eq|ne|lt|le|gt|ge|unord)[sdt]f[23]|"
                          r"__(fix|fixuns|float|floatun|extend|trunc)\w*[sdt]f\w*)$")
HEAP = re.compile(r"^_?(malloc|free|calloc|realloc|_sbrk|sbrk|_malloc_r|_free_r|"
                  r"__malloc_lock|_sbrk_r)$")


class CrossError(RuntimeError):
    """The cross build could not be made (toolchain missing, compile error)."""


@dataclasses.dataclass
class Build:
    core: str
    dir: Path
    elf: Path


def toolchain() -> str | None:
    """None when the cross toolchain is there, else what is missing."""
    for tool in ("gcc", "size", "nm"):
        if shutil.which(CROSS + tool) is None:
            return (f"{CROSS}{tool} is not installed (Debian: gcc-arm-none-eabi "
                    "libnewlib-arm-none-eabi; bash .ci/sysdeps)")
    return None


def table_kind(table) -> str:
    """The kind of a .flut table from its header (format version 1: surface; 2: the flags
    field's rules or exact), so that only its reader is linked; all kinds when unknown
    (fw_node_init then says what is wrong with it)."""
    head = Path(table).read_bytes()[:20]
    if len(head) < 20 or head[:4] != b"FLUT":
        return "surface rules exact"
    version, flags = int.from_bytes(head[4:6], "little"), int.from_bytes(head[18:20], "little")
    if version == 1:
        return "surface"
    return {1: "rules", 2: "exact"}.get(flags, "surface rules exact") if version == 2 \
        else "surface rules exact"


OPTS = ("mixed", "-O2", "-Os")


def fixed_args(config) -> list[str]:
    """A firmware_py FirmwareConfig as cortexm.mk's FIXED_CONFIG: field=value for each
    field off its default (fw_config_t's names; ref_end by its index)."""
    from firmware_py.controller import REF_END_POLICIES, FirmwareConfig
    default = FirmwareConfig()
    out = []
    for f in dataclasses.fields(config):
        v, d = getattr(config, f.name), getattr(default, f.name)
        if v != d:
            out.append(f"{f.name}={REF_END_POLICIES.index(v) if f.name == 'ref_end' else int(v)}")
    return out


def hot_fixed(core: str) -> list[str]:
    """The files the fixed build compiles at HOT_OPT (cortexm.mk HOT_FIXED_<core>)."""
    mk = (ROOT / "firmware_c" / "cortexm.mk").read_text()
    line = next(ln for ln in mk.splitlines() if ln.startswith(f"HOT_FIXED_{core} "))
    return line.split(":=", 1)[1].split()


def build(core: str, table, opt: str = "mixed", out_root=None, fixed=None) -> Build:
    """make -f firmware_c/cortexm.mk for `core` with `table` compiled in. opt "mixed": the
    makefile's split (the tick's files at -O2, the rest at -Os); "-O2" or "-Os": every
    file so (each in a folder of its own: the objects do not remember their flags).
    fixed: a FirmwareConfig for the fixed build (FIXED=1: that config, the parsed table
    and its calibration compiled in; its own split of files and LTO), None for the
    ordinary build."""
    missing = toolchain()
    if missing:
        raise CrossError(missing)
    if core not in CORES:
        raise CrossError(f"core must be one of {', '.join(CORES)}")
    if opt not in OPTS:
        raise CrossError(f"opt must be one of {', '.join(OPTS)}")
    table = Path(table).resolve()
    if not table.is_file():
        raise CrossError(f"table {table} not found (lut-gen build specs/paper_fis.toml -o {table})")
    lut_gen = Path(sys.executable).parent / "lut-gen"
    out = Path(out_root or ROOT / "build" / "firmware_c").resolve() / \
        ((core if opt == "mixed" else core + opt) + ("-fixed" if fixed is not None else ""))
    argv = ["make", "-s", "-C", str(ROOT), "-f", "firmware_c/cortexm.mk", f"CORE={core}",
            f"TABLE={table}", f"OUT={out}", f"KINDS={table_kind(table)}",
            f"LUT_GEN={lut_gen if lut_gen.exists() else 'lut-gen'}"]
    if opt != "mixed":
        argv += [f"OPT={opt}", f"HOT_OPT={opt}"]
    if fixed is not None:
        argv += ["FIXED=1", "FIXED_CONFIG=" + " ".join(fixed_args(fixed))]
    p = subprocess.run(argv, capture_output=True, text=True)
    if p.returncode != 0:
        raise CrossError(f"cross build for {core} failed: " + (p.stderr or p.stdout).strip()[-2000:])
    return Build(core, out, out / "pil.elf")


def symbols(elf) -> dict[str, int]:
    """Every defined symbol of the image and its address."""
    p = subprocess.run([CROSS + "nm", str(elf)], capture_output=True, text=True, check=True)
    syms = {}
    for line in p.stdout.splitlines():
        parts = line.split()
        if len(parts) == 3:
            syms[parts[2]] = int(parts[0], 16)
    return syms


def functions(elf) -> list[tuple[int, int, str]]:
    """(address, size, name) of every function of the image (thumb bit off)."""
    p = subprocess.run([CROSS + "nm", "-S", str(elf)], capture_output=True, text=True, check=True)
    out = []
    for line in p.stdout.splitlines():
        parts = line.split()
        if len(parts) == 4 and parts[2] in "Tt":
            out.append((int(parts[0], 16) & ~1, int(parts[1], 16), parts[3]))
    return out


def forbidden(elf) -> dict[str, list[str]]:
    """The floating-point helpers and heap functions the image holds (empty lists: none)."""
    names = symbols(elf)
    return {"float": sorted(n for n in names if FLOAT_HELPER.match(n)),
            "heap": sorted(n for n in names if HEAP.match(n))}


def sections(elf) -> dict[str, int]:
    p = subprocess.run([CROSS + "size", "-A", str(elf)], capture_output=True, text=True, check=True)
    out = {}
    for line in p.stdout.splitlines():
        parts = line.split()
        if len(parts) == 3 and parts[0].startswith(".") and parts[1].isdigit():
            out[parts[0]] = int(parts[1])
    return out


def memory(b: Build) -> dict:
    """Flash (code, constants, the table, .data's initial values) and RAM (.data + .bss;
    the stack reserve of the linker script apart: the stack is measured on its own)."""
    s = sections(b.elf)
    flash = s.get(".text", 0) + s.get(".ARM.exidx", 0) + s.get(".data", 0)
    ram = s.get(".data", 0) + s.get(".bss", 0)
    out = {"flash_bytes": flash, "ram_bytes": ram, "sections": s}
    node = _symbol_size(b.elf, "node")
    if node is not None:
        out["fw_node_t_bytes"] = node
    table = _symbol_size(b.elf, "fw_table_image_image")
    if table is not None:
        out["table_bytes"] = table
    out["pil_buffers_bytes"] = sum(_symbol_size(b.elf, n) or 0 for n in ("in_buf", "out_buf"))
    out["flash_by_part"] = flash_by_part(b)
    return out


PORT_OBJECTS = {"fw_table.o": "table", "pil_main.o": "pil_program", "semihost.o": "pil_program",
                "startup.o": "startup"}
_MAP_SECTION = re.compile(r"^ (\.(?:text|rodata|data|ARM\.exidx)\S*)(?:\s+0x([0-9a-f]+)\s+0x([0-9a-f]+)\s+(\S+))?\s*$")
_MAP_CONT = re.compile(r"^\s+0x([0-9a-f]+)\s+0x([0-9a-f]+)\s+(\S+)\s*$")


def flash_by_part(b: Build) -> dict:
    """Flash bytes by where they come from (the link map): the core's objects, the table
    (fw_table.o: the export-c image), the startup code, the PIL program (its main and the
    semihosting calls, which a real port replaces), and libc/libgcc (memcpy, the 64-bit
    division and shift routines)."""
    parts = {"core": 0, "table": 0, "startup": 0, "pil_program": 0, "libc_libgcc": 0}
    lines = (b.dir / "pil.map").read_text().splitlines()
    start = next((i for i, ln in enumerate(lines) if ln.startswith("Linker script and memory map")), 0)
    pending = None
    for ln in lines[start:]:
        if pending is not None:
            m = _MAP_CONT.match(ln)
            if m:
                _add(parts, int(m.group(2), 16), m.group(3))
            pending = None
            continue
        m = _MAP_SECTION.match(ln)
        if not m:
            continue
        if m.group(2) is None:
            pending = m.group(1)
        else:
            _add(parts, int(m.group(3), 16), m.group(4))
    return parts


def _add(parts, size, origin) -> None:
    if size == 0:
        return
    name = Path(origin.split("(")[0]).name
    if origin.endswith(")") or name.endswith(".a"):
        parts["libc_libgcc"] += size
    else:
        parts[PORT_OBJECTS.get(name, "core")] += size


def _symbol_size(elf, name) -> int | None:
    p = subprocess.run([CROSS + "nm", "-S", str(elf)], capture_output=True, text=True, check=True)
    for line in p.stdout.splitlines():
        parts = line.split()
        if len(parts) == 4 and parts[3] == name:
            return int(parts[1], 16)
    return None


# ---- the worst stack, from gcc's call graph ------------------------------------------

_NODE = re.compile(r'node:\s*\{\s*title:\s*"([^"]+)"\s*label:\s*"([^"]*)"')
_EDGE = re.compile(r'edge:\s*\{\s*sourcename:\s*"([^"]+)"\s*targetname:\s*"([^"]+)"')
_BYTES = re.compile(r"(\d+) bytes \((static|dynamic|dynamic,bounded)\)")


def call_graph(b: Build):
    """(stack bytes per function, callees per function, functions with dynamic frames)
    from the .ci files of every object. Names of static functions are qualified by the
    file in gcc's graph; they are kept so."""
    frame, calls, dynamic = {}, {}, set()
    for ci in sorted((b.dir / "obj").glob("*.ci")):
        text = ci.read_text()
        for title, label in _NODE.findall(text):
            m = _BYTES.search(label)
            if m:
                frame[title] = int(m.group(1))
                if m.group(2) != "static":
                    dynamic.add(title)
        for src, dst in _EDGE.findall(text):
            calls.setdefault(src, set()).add(dst)
    return frame, calls, dynamic


def worst_stack(b: Build, roots=ENTRY_POINTS) -> dict:
    """The deepest path from each root through the call graph: bytes, the path, the
    callees without a frame size (library routines: libgcc's 64-bit division, memcpy) and
    any recursion met."""
    frame, calls, dynamic = call_graph(b)
    out = {}
    for root in roots:
        unknown, recursive = set(), set()

        def depth(f, seen):
            if f in seen:
                recursive.add(f)
                return 0, [f]
            if f not in frame:
                unknown.add(f)
                return 0, [f]
            best, path = 0, []
            for g in sorted(calls.get(f, ())):
                d, p = depth(g, seen | {f})
                if d > best or not path:
                    best, path = d, p
            return frame[f] + best, [f] + path

        if root not in frame:
            continue
        d, path = depth(root, frozenset())
        out[root] = {"bytes": d, "path": path, "no_frame_size": sorted(unknown),
                     "recursive": sorted(recursive), "dynamic": sorted(set(path) & dynamic)}
    return out


def figures(b: Build) -> dict:
    st = worst_stack(b)
    if not st:
        # LTO inlined the entry points into the PIL program's main: the bound from the
        # reset handler holds them all, the PIL program's own frames included
        st = worst_stack(b, roots=("Reset_Handler",))
    return {"core": b.core, **memory(b), "stack": st,
            "stack_worst_bytes": max((v["bytes"] for v in st.values()), default=None),
            "forbidden_symbols": forbidden(b.elf)}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m firmware_c.cross",
                                description="Cross-build firmware_c for a Cortex-M and print "
                                            "flash, RAM, worst stack and forbidden symbols.")
    p.add_argument("--core", choices=CORES, default="m4")
    p.add_argument("--table", default="build/paper.flut")
    p.add_argument("--opt", choices=OPTS, default="mixed",
                   help="mixed (default): the tick's files at -O2, the rest at -Os; or "
                        "every file at -O2 or -Os")
    p.add_argument("--fixed", action="store_true",
                   help="the fixed build (cortexm.mk FIXED=1) with FirmwareConfig's "
                        "defaults compiled in")
    a = p.parse_args(argv)
    try:
        if a.fixed:
            from firmware_py.controller import FirmwareConfig
        b = build(a.core, a.table, a.opt, fixed=FirmwareConfig() if a.fixed else None)
    except CrossError as exc:
        print(f"cross: error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(figures(b), indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
