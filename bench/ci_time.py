"""How long a user and CI wait: the wall time of each phase of `.ci/run` and of `make demo`,
per sandbox backend measured, with the machine's load average beside each (the machine may
be shared: compare phases within one run, and read the load).

Phases:
  - packages: `bash .ci/sysdeps --all` (both guests' Debian packages; seconds when present);
  - host: the host suite as `make test-host` runs it (in parallel on every core, then the
    tests marked serial);
  - smoke: the QEMU fallback smoke test alone (one TCG boot), also part of the host suite;
  - vcan/BACKEND: `make test-vcan` in one boot of BACKEND (`-n auto`: the guest's CPUs);
    vcan/uml-Nw: in User-Mode Linux with N pytest-xdist workers on the one CPU
    ($HIL_UML_WORKERS, --uml-workers; each worker its own vcan pair), to see whether
    overlapping the tests' waits is worth their contention;
  - demo/BACKEND: `make demo`'s comparison with `--backend BACKEND` ("auto": what `make demo`
    itself chooses, e.g. udp_multicast on the host where the only guest is QEMU/TCG;
    "tcg-only": `--backend auto` as on a machine where only QEMU/TCG boots, told so by a
    probe cache of its own that says User-Mode Linux and KVM do not boot);
  - ci: the whole `CI=true bash .ci/run` in a fresh clone of this checkout's HEAD (its own
    .venv and pip install included, no build/ or out/), as CI runs it.

Each row has its wall time and the CPU seconds of its processes (cpu_s: less dependent on
what else the machine runs). Writes bench/results/ci_time.json after each phase; a run of
some phases keeps the rows of the others from earlier runs (each row says when it was
measured).
    .venv/bin/python bench/ci_time.py [--phases packages,host,smoke,vcan,demo,ci]
                                      [--backends uml,qemu-tcg] [--uml-workers 0,2]
                                      [--demo-backends auto,tcg-only]
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from hil.sandbox import backends, choose  # noqa: E402

PY = sys.executable
SMOKE_TEST = "tests/test_sandbox.py::test_qemu_fallback_gets_a_vcan_smoke_run_where_uml_boots"
PHASES = ("packages", "host", "smoke", "vcan", "demo", "ci")


def _load() -> list[float]:
    return [round(x, 2) for x in os.getloadavg()]


def _children_cpu() -> float:
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def timed(name: str, argv: list[str], *, env=None, log, cwd=ROOT) -> dict:
    """Run argv from the repository root; its wall time, CPU time, status and the load
    around it."""
    log(f"ci_time: {name}: {' '.join(argv)}")
    before, cpu0 = _load(), _children_cpu()
    t0 = time.monotonic()
    with open(log.path, "ab") as out:
        rc = subprocess.call(argv, cwd=cwd, env=env, stdout=out, stderr=subprocess.STDOUT,
                             stdin=subprocess.DEVNULL)
    wall = time.monotonic() - t0
    row = {"phase": name, "wall_s": round(wall, 1), "cpu_s": round(_children_cpu() - cpu0, 1),
           "rc": rc, "load_before": before, "load_after": _load(),
           "when": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "cmd": argv}
    log(f"ci_time: {name}: {wall:.1f} s, exit {rc}, load {before[0]} -> {row['load_after'][0]}")
    return row


def booting(names) -> list[str]:
    """Those of the guest backends named that boot here (cached probes)."""
    out = []
    for name in names:
        b, _ = choose.select((name,), ("vcan0",))
        if b is not None:
            out.append(name)
    return out


def tcg_only_env(env: dict, where: Path) -> dict:
    """env with a probe cache of its own in which only QEMU/TCG boots (UML and KVM
    "do not"): `hil compare --sandbox` then takes the path of a TCG-only machine."""
    cache = where / "tcg-only-probes.json"
    old = os.environ.get("HIL_SANDBOX_CACHE")
    os.environ["HIL_SANDBOX_CACHE"] = str(cache)
    try:
        for name in ("uml", "qemu-kvm", "qemu-tcg"):
            choose.remember(backends.make(name), name == "qemu-tcg",
                            "booted (ci_time: as on a QEMU/TCG-only machine)"
                            if name == "qemu-tcg" else "ci_time: as on a QEMU/TCG-only machine")
    finally:
        if old is None:
            os.environ.pop("HIL_SANDBOX_CACHE")
        else:
            os.environ["HIL_SANDBOX_CACHE"] = old
    return dict(env, HIL_SANDBOX_CACHE=str(cache))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--phases", default=",".join(PHASES),
                   help=f"comma-separated, of {', '.join(PHASES)} (default all)")
    p.add_argument("--backends", default=None,
                   help="guests for the vcan suite (default: uml, qemu-kvm, qemu-tcg, those "
                        "that boot here)")
    p.add_argument("--uml-workers", default="0",
                   help="pytest-xdist worker counts of the vcan suite in User-Mode Linux, "
                        "comma-separated (default 0: one pytest process, as make test-vcan)")
    p.add_argument("--demo-backends", default="auto",
                   help="--backend values of the demo's comparison (default auto, as `make "
                        "demo` runs it; tcg-only: auto as where only QEMU/TCG boots)")
    p.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "ci_time.json")
    args = p.parse_args(argv)
    phases = [x for x in args.phases.split(",") if x]
    unknown = set(phases) - set(PHASES)
    if unknown:
        print(f"ci_time: unknown phase {min(unknown)!r} (use {', '.join(PHASES)})",
              file=sys.stderr)
        return 2
    guests = ([x for x in args.backends.split(",") if x] if args.backends
              else booting(("uml", "qemu-kvm", "qemu-tcg")))
    logpath = Path(tempfile.mkdtemp(prefix="ci_time-")) / "output.log"

    def log(msg):
        print(msg, file=sys.stderr, flush=True)
    log.path = logpath
    log(f"ci_time: the phases' output goes to {logpath}")
    env = dict(os.environ, CI="true")
    rows = Rows(args.out)
    if "packages" in phases:
        rows.append(timed("packages", ["bash", ".ci/sysdeps", "--all"], env=env, log=log))
    if "host" in phases:
        rows.append(timed("host", ["make", "test-host"], env=env, log=log))
    if "smoke" in phases:
        rows.append(timed("smoke", [PY, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                                    SMOKE_TEST], env=env, log=log))
    if "vcan" in phases:
        for name in guests:
            for w in ([int(x) for x in args.uml_workers.split(",")] if name == "uml" else [0]):
                # as `make test` runs it (the paper table built on the host first)
                rows.append(timed(f"vcan/{name}" + (f"-{w}w" if w else ""), [
                    "make", "test-vcan", f"SANDBOX_BACKEND={name}",
                    "PYTEST_ARGS=-p no:cacheprovider"],
                    env=dict(env, HIL_UML_WORKERS=str(w)), log=log))
    if "demo" in phases:
        table = logpath.parent / "paper.flut"
        rows.append(timed("demo/table", [PY, "-m", "lut_gen", "build", "specs/paper_fis.toml",
                                         "-o", str(table)], env=env, log=log))
        for name in [x for x in args.demo_backends.split(",") if x]:
            demo_env = env if name != "tcg-only" else tcg_only_env(env, logpath.parent)
            rows.append(timed(f"demo/{name}", [
                PY, "-m", "hil", "compare", "--sandbox", "--backend",
                "auto" if name == "tcg-only" else name, "--scenario",
                "scenarios/paper_mixed.toml", "--table", str(table), "--no-progress",
                "--out", str(logpath.parent / f"demo-{name}")], env=demo_env, log=log))
    if "ci" in phases:
        clone = logpath.parent / "clone"
        subprocess.run(["git", "clone", "--quiet", str(ROOT), str(clone)], check=True)
        rows.append(timed("ci", ["bash", ".ci/run"], env=env, log=log, cwd=clone))
    log(f"ci_time: wrote {args.out}")
    return 0 if all(r["rc"] == 0 for r in rows) else 1


class Rows(list):
    """The rows of this run, each written to the results file as soon as it is measured
    (a run stopped half way keeps its phases; several runs may share the file), beside
    the rows of phases this run did not measure, kept from earlier runs on this machine."""

    def __init__(self, out: Path):
        super().__init__()
        self.out = out

    def append(self, row: dict) -> None:
        super().append(row)
        machine = {"cpus": os.cpu_count(), "kernel": platform.release(),
                   "cpu": backends.machine_key().split("|")[1]}
        try:
            old = json.loads(self.out.read_text())
        except (OSError, ValueError):
            old = {}
        ran = {r["phase"] for r in self}
        for r in old.get("phases", []):
            r.setdefault("when", old.get("when"))
        kept = [r for r in old.get("phases", []) if r["phase"] not in ran
                and old.get("machine") == machine]
        doc = {"machine": machine,
               "when": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
               "note": "load_before/load_after: 1, 5 and 15 min load averages; the machine "
                       "may be shared, so compare phases of one run, or their cpu_s",
               "phases": kept + list(self)}
        self.out.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.out.with_suffix(".tmp")
        tmp.write_text(json.dumps(doc, indent=1) + "\n")
        tmp.replace(self.out)


if __name__ == "__main__":
    raise SystemExit(main())
