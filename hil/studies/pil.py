"""Processor-in-the-loop: firmware_c's node on an emulated Cortex-M (QEMU, semihosting),
fed the inputs recorded from a firmware_py run, its answers compared with firmware_py's
bit for bit, and every input's cost counted in executed instructions.

    record(scenario, mode, table)      firmware_py in the in-process lockstep loop, every
                                       call into it (frame or timer, with its time) and
                                       every frame it answered
    run(recording, core, elf)          the same inputs into the node on QEMU
                                       (port/cortexm/pil_main.c), through the tickcount
                                       plugin (port/qemu_plugin/tickcount.c)

The instruction counts are exact: the plugin adds one per executed guest instruction and
reads the sum at two marker functions around each call; the markers' own cost, measured
with an empty pair, is subtracted. QEMU's TCG is no cycle model: instructions, not cycles
(on a Cortex-M4 most take one cycle, loads two, a taken branch two to four, UDIV up to
twelve; docs/deploy.md).

    python -m hil.studies.pil --scenario scenarios/paper_mixed.toml --mode fuzzy --core m4
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import shutil
import struct
import subprocess
import sys
import tempfile
from pathlib import Path

from firmware_c import cross

from ..errors import UserError

# QEMU machine of each core: QEMU has no Cortex-M0+ model; the micro:bit's nRF51 is a
# Cortex-M0, the same ARMv6-M instruction set (the M0+ differs in pipeline and timing)
MACHINES = {"m4": "mps2-an386", "m0plus": "microbit"}
KIND_FRAME, KIND_TIMER = 0, 1
TICK_ID, STACK_ID = 0xFFFF, 0xFFFE
_IN = struct.Struct("<QIBB8sH")
_OUT = struct.Struct("<IHBx8s")
PLUGIN_SRC = cross.ROOT / "firmware_c" / "port" / "qemu_plugin" / "tickcount.c"


class PilError(UserError):
    """The PIL run could not be made (tools missing, QEMU failed, the image refused): one
    line and exit 2, as every hil user error."""


@dataclasses.dataclass
class Recording:
    """What firmware_py was given and what it answered, call by call."""
    config: object                     # firmware_py.controller.FirmwareConfig
    inputs: list                       # (kind, now_us, id, data)
    outputs: list                      # per input: [(id, data), ...]
    ticked: list                       # per input: did it run a control tick

    def torque_frames(self):
        from firmware_py import wire
        tid = wire.TORQUE_CMD
        return [(i, d) for i, outs in enumerate(self.outputs) for a, d in outs if a == tid]


def record(scenario, mode: str, table, duration_s: float | None = None) -> Recording:
    """firmware_py in the harness's in-process run of `scenario` (as `hil run --interface
    virtual` runs it: hil.run.fw_twin.record_run), its calls and answers; duration_s: the
    scenario cut to that long (its first seconds)."""
    from ..run import fw_twin, runner
    sc = runner.load_scenario(scenario)
    if duration_s is not None:
        sc = fw_twin.shortened(sc, duration_s)
    data = runner.check_table(table).read_bytes()
    rec, _ = fw_twin.record_run(sc, mode, data)
    if rec.fw.table_error:
        raise PilError(f"firmware_py refuses the table: {rec.fw.table_error}")
    inputs, outputs, ticked = [], [], []
    for kind, arb_id, data, now_us, out, row in rec.calls:
        frame = kind == "frame"
        inputs.append((KIND_FRAME if frame else KIND_TIMER, int(now_us),
                       int(arb_id) if frame else 0, bytes(data) if frame else b""))
        outputs.append([(int(a), bytes(d)) for a, d in out])
        ticked.append(row is not None)
    return Recording(rec.fw.config, inputs, outputs, ticked)


def config_words(cfg) -> list[int]:
    """FirmwareConfig as fw_config_t's int32 fields (the same names, in the same order;
    ref_end by its index in REF_END_POLICIES)."""
    from firmware_py.controller import REF_END_POLICIES
    out = []
    for f in dataclasses.fields(cfg):
        v = getattr(cfg, f.name)
        out.append(REF_END_POLICIES.index(v) if f.name == "ref_end" else int(v))
    return out


def write_inputs(rec: Recording, path) -> None:
    words = config_words(rec.config)
    with open(path, "wb") as f:
        f.write(b"PIL1" + struct.pack(f"<I{len(words)}i", len(words), *words))
        for kind, now_us, arb_id, data in rec.inputs:
            f.write(_IN.pack(now_us, arb_id, kind, len(data), bytes(data).ljust(8, b"\0"), 0))


@dataclasses.dataclass
class PilResult:
    core: str
    machine: str
    outputs: list                     # per input: [(id, data), ...]
    ticked: list
    insns: list                       # per input: instructions of the call
    stack_bytes: int                  # deepest stack seen (main's frame included)
    marker_insns: int                 # the markers' own cost, subtracted from insns
    total_insns: int
    profile: dict | None = None       # function -> instructions executed (run(profile=True))

    def tick_insns(self) -> list[int]:
        return [n for n, t in zip(self.insns, self.ticked) if t]


def plugin(build_dir) -> Path:
    """The tickcount plugin, built with the host's gcc when missing or older than its
    source."""
    so = Path(build_dir) / "libtickcount.so"
    if so.exists() and so.stat().st_mtime >= PLUGIN_SRC.stat().st_mtime:
        return so
    gcc = shutil.which("gcc")
    if gcc is None:
        raise PilError("the QEMU plugin needs the host's gcc")
    so.parent.mkdir(parents=True, exist_ok=True)
    subprocess.run([gcc, "-std=c99", "-O2", "-Wall", "-Wextra", "-Wconversion", "-Werror",
                    "-shared", "-fPIC", "-fvisibility=hidden", "-o", str(so), str(PLUGIN_SRC)],
                   check=True, capture_output=True, text=True)
    return so


def qemu() -> str | None:
    return shutil.which("qemu-system-arm")


def run(rec: Recording, core: str, elf, workdir=None, timeout_s: float = 1800.0,
        profile: bool = False) -> PilResult:
    """rec's inputs into the node of `elf` (built by cross.build for `core`) on QEMU.
    profile: also the instructions executed in each function over the whole run."""
    if qemu() is None:
        raise PilError("qemu-system-arm is not installed (Debian: qemu-system-arm; "
                       "bash .ci/sysdeps --pil)")
    elf = Path(elf)
    syms = cross.symbols(elf)
    so = plugin(elf.parent)
    own = workdir is None
    wd = Path(tempfile.mkdtemp(prefix="pil-")) if own else Path(workdir)
    wd.mkdir(parents=True, exist_ok=True)
    try:
        write_inputs(rec, wd / "pil_in.bin")
        counts = wd / "counts.bin"
        argv = [qemu(), "-M", MACHINES[core], "-nographic", "-monitor", "none",
                "-serial", "none", "-semihosting-config", "enable=on,target=native",
                "-kernel", str(elf.resolve()),
                "-plugin", f"{so.resolve()},begin={syms['pil_begin']:#x},"
                           f"end={syms['pil_end']:#x},out={counts}"
                           + (f",profile={wd / 'profile.txt'}" if profile else "")]
        p = subprocess.run(argv, cwd=wd, capture_output=True, text=True, timeout=timeout_s)
        if p.returncode != 0:
            tail = (p.stdout + p.stderr).strip().splitlines()[-3:]
            raise PilError(f"QEMU {MACHINES[core]} exited {p.returncode}: " + " | ".join(tail))
        res = _parse(core, len(rec.inputs), (wd / "pil_out.bin").read_bytes(),
                     counts.read_bytes())
        if profile:
            res.profile = _by_function(elf, (wd / "profile.txt").read_text())
        return res
    finally:
        if own:
            shutil.rmtree(wd, ignore_errors=True)


def _by_function(elf, text) -> dict:
    funcs = sorted(cross.functions(elf))
    starts = [a for a, _, _ in funcs]
    import bisect
    out = {}
    for line in text.splitlines():
        addr, n = (int(x, 0) for x in line.split())
        k = bisect.bisect_right(starts, addr) - 1
        name = funcs[k][2] if k >= 0 and addr < funcs[k][0] + funcs[k][1] else "?"
        out[name] = out.get(name, 0) + n
    return dict(sorted(out.items(), key=lambda kv: -kv[1]))


def _parse(core, n_inputs, out_bytes, count_bytes) -> PilResult:
    outputs = [[] for _ in range(n_inputs)]
    ticked = [False] * n_inputs
    stack = None
    for i in range(0, len(out_bytes), _OUT.size):
        idx, arb_id, ln, data = _OUT.unpack_from(out_bytes, i)
        if arb_id == STACK_ID:
            stack = struct.unpack_from("<I", data)[0]
        elif arb_id == TICK_ID:
            ticked[idx] = True
        else:
            outputs[idx].append((arb_id, data[:ln]))
    counts = struct.unpack(f"<{len(count_bytes) // 8}Q", count_bytes)
    # the empty pair, one pair per input, then the plugin's final total
    if len(counts) != 2 * n_inputs + 3 or stack is None:
        raise PilError(f"the PIL run ended early: {len(counts)} marks for {n_inputs} inputs")
    marker = counts[1] - counts[0]
    insns = [counts[2 + 2 * k + 1] - counts[2 + 2 * k] - marker for k in range(n_inputs)]
    return PilResult(core, MACHINES.get(core, core), outputs, ticked, insns, stack, marker,
                     counts[-1])


def replay_host(rec: Recording, table, workdir=None) -> PilResult:
    """rec's inputs into the node built for the host (port/host/replay.c): the same
    answers as on the MCU, and the wall time of each call in ns (in `insns`)."""
    root = cross.ROOT
    exe = root / "build" / "firmware_c" / "fwc-replay"
    p = subprocess.run(["make", "-s", "-C", str(root), "-f", "firmware_c/fw_node_c.mk",
                        f"OUT={exe.parent}", str(exe)],
                       capture_output=True, text=True)
    if p.returncode != 0:
        raise PilError("building the host replay failed: " + (p.stderr or p.stdout).strip()[-1500:])
    own = workdir is None
    wd = Path(tempfile.mkdtemp(prefix="replay-")) if own else Path(workdir)
    wd.mkdir(parents=True, exist_ok=True)
    try:
        write_inputs(rec, wd / "pil_in.bin")
        p = subprocess.run([str(exe), str(wd / "pil_in.bin"), str(wd / "pil_out.bin"),
                            str(wd / "times.bin"), str(table)], capture_output=True, text=True)
        if p.returncode != 0:
            raise PilError(f"the host replay failed: {p.stderr.strip()}")
        times = (wd / "times.bin").read_bytes()
        # the times laid out as the plugin's marks: an empty pair, then 0 and t per call
        ts = struct.unpack(f"<{len(times) // 8}Q", times)
        marks = struct.pack(f"<{2 * len(ts) + 3}Q", 0, 0, *(x for t in ts for x in (0, t)), 0)
        return _parse("host", len(rec.inputs), (wd / "pil_out.bin").read_bytes(), marks)
    finally:
        if own:
            shutil.rmtree(wd, ignore_errors=True)


def mismatches(rec: Recording, res: PilResult, limit: int = 5) -> list[str]:
    """The first inputs whose answers (frames, or whether a tick ran) differ."""
    from ..run.fw_twin import frames_text as _fmt
    bad = []
    for i, (want, got) in enumerate(zip(rec.outputs, res.outputs)):
        if want != got or rec.ticked[i] != res.ticked[i]:
            kind, now_us, arb_id, _ = rec.inputs[i]
            bad.append(f"input {i} ({f'frame 0x{arb_id:03x}' if kind == KIND_FRAME else 'timer'}"
                       f" at {now_us} us): firmware_py {_fmt(want)} ticked={rec.ticked[i]}, "
                       f"PIL {_fmt(got)} ticked={res.ticked[i]}")
            if len(bad) >= limit:
                break
    return bad


def stats(values) -> dict:
    v = sorted(values)
    if not v:
        return {"n": 0}
    return {"n": len(v), "median": v[len(v) // 2], "max": v[-1], "min": v[0],
            "p99": v[min(len(v) - 1, (99 * len(v)) // 100)]}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m hil.studies.pil",
                                description="Run firmware_c's node on an emulated Cortex-M "
                                            "(QEMU) with the inputs of a firmware_py run, "
                                            "compare the answers bit for bit and count "
                                            "instructions per control tick.")
    p.add_argument("--scenario", default="scenarios/paper_mixed.toml")
    p.add_argument("--mode", choices=("fuzzy", "classical"), default="fuzzy")
    p.add_argument("--table", default="build/paper.flut")
    p.add_argument("--core", choices=tuple(MACHINES), default="m4")
    p.add_argument("--duration-s", type=float, default=None,
                   help="only the scenario's first seconds (default: all of it)")
    p.add_argument("--fixed", action="store_true",
                   help="the fixed build (cortexm.mk FIXED=1): the run's config and the "
                        "parsed table compiled in (docs/deploy.md)")
    a = p.parse_args(argv)
    try:
        rec = record(a.scenario, a.mode, a.table, a.duration_s)
        elf = cross.build(a.core, a.table, fixed=rec.config if a.fixed else None).elf
        res = run(rec, a.core, elf)
    except (UserError, cross.CrossError) as exc:
        print(f"pil: error: {exc}", file=sys.stderr)
        return 2
    bad = mismatches(rec, res)
    st = stats(res.tick_insns())
    print(f"pil: {a.core} on QEMU {res.machine}: {len(rec.inputs)} inputs, {st.get('n', 0)} "
          f"ticks, instructions per tick median {st.get('median')} max {st.get('max')}, "
          f"stack {res.stack_bytes} B; " + ("answers identical to firmware_py" if not bad
                                             else "DIFFERENT from firmware_py"))
    for line in bad:
        print("  " + line)
    return 1 if bad else 0


if __name__ == "__main__":
    os.environ.setdefault("PYTHONHASHSEED", "0")
    sys.exit(main())
