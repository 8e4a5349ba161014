"""Choosing a backend by booting it, and remembering the verdict for this machine.

A probe is a real boot that brings up the vcan channels and runs `true`, under a timeout
(nested KVM can hang with QEMU spinning and the guest printing nothing; UML can panic at
the guest's first process). The verdict is cached per machine (kernel release, CPU model
and the flags that matter) and per backend build (binary and kernel image), in
$XDG_CACHE_HOME/hil-sandbox/probes.json, so the next run does not boot a backend that
already failed here, nor re-probe one that worked.
"""
from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass
from pathlib import Path

from . import backends, guest

# Seconds a probe may take before the backend counts as hung. TCG boots in ~20 s on an idle
# 2-core machine and ~50 s on a loaded one.
PROBE_TIMEOUT_S = {"host": 15.0, "uml": 60.0, "qemu-kvm": 30.0, "qemu-tcg": 300.0}


@dataclass
class Verdict:
    backend: str
    ok: bool
    why: str              # why not (first line), or what worked
    boot_s: float | None  # wall time of the probe boot
    cached: bool = False
    booted: bool = False  # a real boot was tried (False: something is not installed)
    unprobed: bool = False  # taken without a probe: the caller's own boot decides (store_run)


def cache_path() -> Path:
    if os.environ.get("HIL_SANDBOX_CACHE"):
        return Path(os.environ["HIL_SANDBOX_CACHE"])
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "hil-sandbox" / "probes.json"


def _key(b: backends.Backend) -> str:
    return f"{backends.machine_key()}|{b.name}|{b.identity()}"


def _load() -> dict:
    try:
        return json.loads(cache_path().read_text())
    except (OSError, ValueError):
        return {}


def _store(b: backends.Backend, v: Verdict) -> None:
    data = _load()
    data[_key(b)] = {"ok": v.ok, "why": v.why, "boot_s": v.boot_s,
                     "when": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    p = cache_path()
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
        tmp = p.with_suffix(".tmp")
        tmp.write_text(json.dumps(data, indent=1, sort_keys=True) + "\n")
        tmp.replace(p)
    except OSError:
        pass      # a read-only home: every run probes again, nothing else changes


def remember(b: backends.Backend, ok: bool, why: str) -> None:
    """Record a verdict without a boot: what a machine where b does (not) boot would have
    cached (bench/ci_time.py measures a QEMU/TCG-only machine's `make demo` this way)."""
    _store(b, Verdict(b.name, ok, why, None, booted=True))


def forget(b: backends.Backend) -> None:
    data = _load()
    if data.pop(_key(b), None) is not None:
        try:
            cache_path().write_text(json.dumps(data, indent=1, sort_keys=True) + "\n")
        except OSError:
            pass


def probe(b: backends.Backend, channels, *, timeout: float | None = None, mem: str | None = None,
          cpus: int = 1) -> Verdict:
    """Boot b once with `true`: does it come up with the channels and report a status?"""
    missing = b.missing()
    if missing:
        return Verdict(b.name, False, missing, None)
    t = timeout if timeout is not None else PROBE_TIMEOUT_S[b.name]
    out = boot(b, ["true"], channels, timeout=t, mem=mem, cpus=cpus, stream=False)
    if out.rc == 0:
        return Verdict(b.name, True, f"booted in {out.seconds:.1f} s", out.seconds, booted=True)
    return Verdict(b.name, False, out.why or f"exit {out.rc}", out.seconds, booted=True)


def boot(b: backends.Backend, cmd, channels, *, timeout=None, mem=None, cpus=1, stream=True,
         keep=False, rwdirs=()) -> guest.Outcome:
    cwd = os.getcwd()
    dirs = [d for d in (cwd, *rwdirs) if d and d != "/"]
    env = dict(os.environ, HIL_SANDBOX="1", HIL_SANDBOX_BACKEND=b.name)
    return guest.run(
        lambda workdir, script: b.argv(workdir, script, mem=mem or b.default_mem, cpus=cpus,
                                       rwdirs=dirs),
        cmd, b.setup(channels), finish=b.finish(), timeout=timeout, keep=keep, stream=stream,
        env=env, console_reason=b.console_reason, live_forward=b.is_guest)


def select(names, channels, *, use_cache: bool = True, timeout: float | None = None,
           cpus: int = 1, log=None, probe_last: bool = True
           ) -> tuple[backends.Backend | None, list[Verdict]]:
    """The first backend in `names` that boots here, and the verdict on each one tried.
    probe_last=False: the last guest in `names` that has no verdict yet is taken without a
    probe boot (there is nothing to fall back to, and a TCG boot costs up to a minute): the
    caller's own boot is the probe, and store_run() records what it showed. Not a backend
    that may hang without a word (nested KVM): that one is probed under its timeout."""
    tried = []
    cache = _load() if use_cache else {}
    for i, name in enumerate(names):
        b = backends.make(name)
        missing = b.missing()
        if missing:
            tried.append(Verdict(name, False, missing, None))
            continue
        hit = cache.get(_key(b)) if b.is_guest else None
        if hit is not None:
            v = Verdict(name, hit["ok"], hit["why"], hit.get("boot_s"), cached=True, booted=True)
        elif not probe_last and b.is_guest and not b.may_hang and i == len(names) - 1:
            v = Verdict(name, True, "not probed: this run's boot is the probe", None,
                        unprobed=True)
        else:
            if log and b.is_guest:
                log(f"probing {name} (a boot with a trivial command, at most "
                    f"{timeout or PROBE_TIMEOUT_S[name]:g} s)")
            v = probe(b, channels, timeout=timeout, cpus=cpus)
            if b.is_guest and v.booted:
                _store(b, v)
        tried.append(v)
        if v.ok:
            return b, tried
    return None, tried


def store_run(b: backends.Backend, out: guest.Outcome) -> None:
    """The verdict an unprobed backend's real boot gave: it works when the command reported
    a status; a guest that gave none does not (a timeout says nothing either way)."""
    if out.rc == guest.TIMED_OUT and out.why:
        return
    if out.rc == guest.NO_STATUS and out.why:
        _store(b, Verdict(b.name, False, out.why, out.seconds, booted=True))
    else:
        _store(b, Verdict(b.name, True, f"ran a command in {out.seconds:.1f} s", None,
                          booted=True))


def explain(tried: list[Verdict]) -> str:
    """One line: each backend tried and why it was not taken."""
    return "; ".join(f"{v.backend}: {v.why}{' (cached)' if v.cached else ''}"
                     for v in tried if not v.ok)
