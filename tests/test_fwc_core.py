"""The C core itself (firmware_c): its integer helpers against Python's own integers (the
floor semantics of >>, // and the 128-bit paths where a product leaves 64 bits), what it
may use of the C library (no heap, no float, only <string.h>), the generated sources
current with what they are generated from, and the binding's clear line without gcc."""
from __future__ import annotations

import ctypes
import random
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from firmware_c import binding
from firmware_py import fx

OK, WHY = binding.available()
needs_lib = pytest.mark.skipif(not OK, reason=f"firmware_c not built: {WHY}")

ROOT = Path(__file__).resolve().parent.parent
SRC = ROOT / "firmware_c" / "src"
CORE = [p for p in sorted(SRC.glob("*.c")) if not p.name.startswith("fw_hal_")]
I64 = ctypes.c_int64


def _fn(name, args, res=I64):
    f = getattr(binding.load(), name)
    f.argtypes, f.restype = args, res
    return f


def _values(rng, n):
    edge = [0, 1, -1, 2**31 - 1, -2**31, 2**31, 2**40 + 3, -(2**47), 2**62 - 1, -(2**62)]
    return edge + [rng.randrange(-2**b, 2**b) for b in (8, 20, 31, 33, 40, 47, 62)
                   for _ in range(n)]


@needs_lib
def test_products_and_quotients_are_pythons():
    rng = random.Random(1)
    mulsr = _fn("fx_mulsr_wide", (I64, I64, ctypes.c_uint))   # fx_mulsr inlines its 32-bit case
    mul2sr = _fn("fx_mul2sr", (I64, I64, I64, I64, ctypes.c_uint))
    muldiv = _fn("fx_muldiv", (I64, I64, I64, I64))
    div_round = _fn("fx_div_round", (I64, I64))
    fits = lambda v: -2**63 <= v < 2**63  # noqa: E731
    vals = _values(rng, 40)
    checked = 0
    for _ in range(4000):
        a, b, c, d = (rng.choice(vals) for _ in range(4))
        n = rng.choice((1, 16, 17, 20, 25, 30, 32, 45, 62))
        want = (a * b + (1 << (n - 1))) >> n
        if fits(want):
            assert mulsr(a, b, n) == want, (a, b, n)
            checked += 1
        want = (a * b + c * d + (1 << (n - 1))) >> n
        if fits(want):
            assert mul2sr(a, b, c, d, n) == want, (a, b, c, d, n)
        den = rng.choice((abs(d) or 7, 1000000, 2000000))   # the reference's: by a multiply
        want = (a * b + c) // den
        if fits(want) and fits(c):
            assert muldiv(a, b, c, den) == want, (a, b, c, den)
        if b and fits(2 * a + b) and fits(2 * b) and fits(-2 * a + b):
            assert div_round(a, b) == fx.div_round(a, b), (a, b)
    assert checked > 1000


@needs_lib
def test_angles_are_pythons():
    sincos = _fn("fx_sincos_q30", (ctypes.c_uint32, ctypes.POINTER(I64), ctypes.POINTER(I64)),
                 None)
    rad = _fn("fx_bam_to_rad_q16", (ctypes.c_uint32,))
    s, c = I64(), I64()
    rng = random.Random(2)
    for bam in [0, 1, 2**31, 2**31 + 1, 2**32 - 1, 2**30] + [rng.randrange(2**32) for _ in range(3000)]:
        sincos(bam, ctypes.byref(s), ctypes.byref(c))
        assert (s.value, c.value) == fx.sincos_q30(bam)
        assert rad(bam) == fx.bam_to_rad_q16(bam)


@needs_lib
def test_every_sine_table_entry_is_pythons():
    """Every interval of the table at both ends and inside: the C core keeps the quarter
    wave as knots and int16 differences, so each of its 1025 entries is checked."""
    _every_interval(_fn("fx_sincos_q30",
                        (ctypes.c_uint32, ctypes.POINTER(I64), ctypes.POINTER(I64)), None))


def _every_interval(sincos):
    s, c = I64(), I64()
    for i in range(4096):
        for low in (0, 1, 1 << 19, (1 << 20) - 1):
            bam = (i << 20) | low
            sincos(bam, ctypes.byref(s), ctypes.byref(c))
            assert (s.value, c.value) == fx.sincos_q30(bam), bam


def test_every_sine_table_entry_of_the_sparse_layout_is_pythons(tmp_path):
    """The M0+'s fixed build keeps a quarter of the even entries (fx.h FX_SIN_SPARSE): fx.c
    built so for the host, every interval checked as above."""
    if shutil.which("gcc") is None:
        pytest.skip("gcc is not installed")
    lib = tmp_path / "fx_sparse.so"
    subprocess.run(["gcc", "-std=c99", "-Wall", "-Wextra", "-Wconversion", "-Werror", "-O2",
                    "-DFX_SIN_SPARSE", "-fPIC", "-shared", f"-I{SRC}", f"-I{ROOT / 'firmware_c' / 'include'}",
                    "-o", str(lib), str(SRC / "fx.c"), str(SRC / "fx_tables.c")], check=True,
                   capture_output=True)
    sincos = ctypes.CDLL(str(lib)).fx_sincos_q30
    sincos.argtypes, sincos.restype = (ctypes.c_uint32, ctypes.POINTER(I64), ctypes.POINTER(I64)), None
    _every_interval(sincos)


def test_the_core_uses_no_heap_float_or_other_libc():
    allowed = {"stdint.h", "string.h", "stddef.h", "stdbool.h"}   # the last two: no libc, only types
    for p in CORE + sorted(SRC.glob("*.h")) + sorted((ROOT / "firmware_c" / "include").glob("*.h")):
        text = p.read_text()
        code = re.sub(r"/\*.*?\*/", "", text, flags=re.S)
        for inc in re.findall(r'#include\s*<([^>]+)>', code):
            assert inc in allowed, f"{p.name} includes <{inc}>"
        for word in ("float", "double"):
            assert not re.search(rf"\b{word}\b", code), f"{p.name} uses {word}"
        for fn in ("malloc", "calloc", "realloc", "free", "alloca"):
            assert not re.search(rf"\b{fn}\s*\(", code), f"{p.name} calls {fn}"


@pytest.mark.skipif(shutil.which("gcc") is None or shutil.which("nm") is None,
                    reason="gcc or nm not found: cannot inspect the core's objects")
def test_the_core_objects_need_only_string_functions(tmp_path):
    undefined = set()
    for p in CORE:
        obj = tmp_path / (p.stem + ".o")
        subprocess.run(["gcc", *binding.CFLAGS, "-ffreestanding", f"-I{ROOT / 'firmware_c' / 'include'}",
                        f"-I{SRC}", "-c", str(p), "-o", str(obj)], check=True)
        out = subprocess.run(["nm", "-u", str(obj)], check=True, capture_output=True, text=True)
        undefined |= {line.split()[-1] for line in out.stdout.splitlines() if line.strip()}
    own = {"fw_hal_send"}           # the port's
    defined = set()
    for p in CORE:
        defined |= set(re.findall(r"^\w[\w \*]*?\b(\w+)\(", p.read_text(), flags=re.M))
    libc = undefined - own - defined - {n for n in undefined if n.startswith(("fx_", "lut_", "wire_", "laws_",
                                                                              "supervision_", "calibration_",
                                                                              "fuzzy_rules_", "fw_", "FX_",
                                                                              "WIRE_"))}
    assert libc <= {"memcpy", "memset", "memcmp", "memmove", "strlen"}, libc
    assert "fw_hal_send" in undefined


def test_generated_sources_are_current():
    for script in ("gen_tables.py", "gen_frames.py"):
        res = subprocess.run([sys.executable, str(ROOT / "firmware_c" / script), "--check"],
                             capture_output=True, text=True)
        assert res.returncode == 0, res.stderr


_CTYPES = {"uint8_t": ctypes.c_uint8, "int8_t": ctypes.c_int8, "uint16_t": ctypes.c_uint16,
           "int16_t": ctypes.c_int16, "uint32_t": ctypes.c_uint32, "int32_t": ctypes.c_int32}


def _struct_of(name: str):
    """The generated C struct of a message as a ctypes Structure (read from fw_robot.h)."""
    header = (SRC / "fw_robot.h").read_text()
    body = re.search(rf"struct fw_robot_{name.lower()}_t \{{(.*?)\}};", header, re.S).group(1)
    fields = re.findall(r"^\s+(\w+) (\w+);", body, re.M)
    return type(name, (ctypes.Structure,), {"_fields_": [(f, _CTYPES[t]) for t, f in fields]})


@needs_lib
def test_frame_layouts_are_the_dbcs():
    """The generated pack and unpack functions the node uses, frame by frame against
    cantools: random raw values of every signal, packed by one, read back by the other."""
    import cantools
    db = cantools.database.load_file(str(ROOT / "protocol" / "robot.dbc"))
    lib = binding.load()
    rng = random.Random(3)
    header = (SRC / "fw_robot.h").read_text()
    done = set()
    for m in db.messages:
        for how in ("pack", "unpack"):
            fn_name = f"fw_robot_{m.name.lower()}_{how}"
            if f"int {fn_name}(" not in header:
                continue
            done.add(fn_name)
            cls = _struct_of(m.name)
            fn = getattr(lib, fn_name)
            fn.restype = ctypes.c_int
            for _ in range(300):
                raw = {}
                for sig in m.signals:
                    lo = -(1 << (sig.length - 1)) if sig.is_signed else 0
                    raw[sig.name] = rng.randrange(lo, lo + (1 << sig.length))
                buf = (ctypes.c_uint8 * m.length)()
                st = cls()
                if how == "pack":
                    for sig in m.signals:
                        setattr(st, sig.name.lower(), raw[sig.name])
                    fn.argtypes = (ctypes.c_void_p, ctypes.POINTER(cls), ctypes.c_size_t)
                    assert fn(buf, ctypes.byref(st), m.length) == m.length   # bytes packed
                    got = m.decode(bytes(buf), decode_choices=False, scaling=False)
                    assert got == raw, (m.name, raw, got)
                else:
                    data = m.encode(raw, scaling=False, strict=False)
                    buf[:] = data
                    fn.argtypes = (ctypes.POINTER(cls), ctypes.c_void_p, ctypes.c_size_t)
                    assert fn(ctypes.byref(st), buf, m.length) == 0
                    got = {sig.name: getattr(st, sig.name.lower()) for sig in m.signals}
                    assert got == raw, (m.name, raw, got)
    assert len(done) == 13          # the firmware's 6 frames out and 7 frames in (SEC_*)


def test_binding_says_why_without_gcc(monkeypatch):
    monkeypatch.setenv("CC", "no-such-compiler-here")
    with pytest.raises(binding.Unavailable, match="no-such-compiler-here not found"):
        binding.build(force=True)


@needs_lib
def test_laws_are_pythons():
    """The control laws at random inputs from small to far beyond int32 (where firmware_py's
    overflow word is set and its unbounded ints still give the values the trace row holds):
    the same results and overflow verdicts wherever an int64 can hold the result."""
    from firmware_py import laws
    P = ctypes.POINTER(I64)
    body = _fn("laws_body_error", (I64, I64, ctypes.c_uint32, P, P), ctypes.c_int)
    kin = _fn("laws_kinematic", (I64, I64, ctypes.c_uint32, I64, I64, I64, I64, I64, P, P),
              ctypes.c_int)
    acc = _fn("laws_acceleration", (I64,) * 8 + (P, P), ctypes.c_int)
    tq = _fn("laws_computed_torque", (I64,) * 9 + (P, P), ctypes.c_int)
    a, b = I64(), I64()
    rng = random.Random(5)

    def val(bits):
        return rng.randrange(-2**bits, 2**bits)

    def same(fn, args, want):
        if all(-2**63 <= v < 2**63 for v in want[:2]):    # what an int64 can hold at all
            assert (bool(fn(*args, a, b)), a.value, b.value) == (bool(want[2]), *want[:2]), args

    for _ in range(3000):
        big = rng.choice((16, 24, 31, 34, 40))
        dx, dy, bam = val(big), val(big), rng.randrange(2**32)
        same(body, (dx, dy, bam), laws.body_error(dx, dy, bam))
        args = (val(big), val(big), rng.randrange(2**32), val(big), val(big),
                rng.randrange(2**22), rng.randrange(2**22), rng.randrange(2**22))
        same(kin, args, laws.kinematic(*args))
        args = tuple(val(big) for _ in range(6)) + (rng.randrange(2**22), 65536000)
        same(acc, args, laws.acceleration(*args))
        args = (val(big), val(big), val(min(big, 31)), val(min(big, 31)),
                rng.randrange(1, 2**24), rng.randrange(1, 2**20), val(20),
                rng.randrange(1, 2**24), rng.randrange(1, 2**26))
        same(tq, args, laws.computed_torque(*args))
