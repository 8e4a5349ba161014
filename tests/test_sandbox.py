"""The CAN sandbox: backend choice by real probes (faked backends that panic, hang or work,
through the same boot code), the verdict cache, and for each backend that boots here: the
exit status, output, working directory and environment coming back, and no guest left."""
import os
import signal
import subprocess
import sys
import time

import pytest

from hil import sandbox
from hil.errors import UserError
from hil.sandbox import backends, choose, guest
from hil.sandbox.cli import check

HIL = [sys.executable, "-m", "hil"]
CI = os.environ.get("CI", "").lower() in ("1", "true", "yes")


@pytest.fixture(autouse=True)
def _own_cache(tmp_path, monkeypatch):
    """Every test gets its own verdict cache (never the user's)."""
    monkeypatch.setenv("HIL_SANDBOX_CACHE", str(tmp_path / "probes.json"))


class Fake(backends.Backend):
    """A backend whose 'guest' is a host process: `panic` prints UML's panic and dies
    without a status, `hang` never answers, `work` runs the wrapper script as a guest would."""

    def __init__(self, name, behaviour, calls):
        self.name, self.behaviour, self.calls = name, behaviour, calls
        self.may_hang = name == "qemu-kvm"        # as backends.Qemu(kvm=True)

    def missing(self):
        return "not installed: apt-get install fake" if self.behaviour == "missing" else None

    def identity(self):
        return "fake-build-1"

    def setup(self, channels):
        return ""

    def argv(self, workdir, script, **_):
        self.calls.append(self.name)
        if self.behaviour == "panic":
            return ["sh", "-c", "echo 'userspace - ptrace set fp regs failed, errno = 14'; "
                                "echo 'Kernel panic - not syncing: Attempted to kill init!'; "
                                "kill -ABRT $$"]
        if self.behaviour == "hang":
            return ["sleep", "60"]
        return ["sh", str(script)]

    console_reason = backends.Uml.console_reason


@pytest.fixture
def fakes(monkeypatch):
    """Install fake backends: fakes({"uml": "panic", ...}) -> list of argv calls."""
    calls = []

    def install(behaviours):
        monkeypatch.setattr(backends, "make", lambda name: Fake(name, behaviours[name], calls))
        return calls
    monkeypatch.setitem(choose.PROBE_TIMEOUT_S, "qemu-kvm", 1.5)
    return install


def test_a_uml_panic_and_a_kvm_hang_lead_to_tcg(fakes):
    calls = fakes({"host": "missing", "uml": "panic", "qemu-kvm": "hang", "qemu-tcg": "work"})
    t0 = time.monotonic()
    b, tried = choose.select(backends.ALL, ["vcan0"])
    assert time.monotonic() - t0 < 20          # the hang was cut by its timeout
    assert b.name == "qemu-tcg"
    why = {v.backend: v for v in tried}
    assert why["host"].why.startswith("not installed") and not why["host"].booted
    assert why["uml"].why == "userspace - ptrace set fp regs failed, errno = 14"
    assert "no answer within 1.5 s" in why["qemu-kvm"].why
    assert why["qemu-tcg"].ok and calls == ["uml", "qemu-kvm", "qemu-tcg"]
    line = sandbox.announce(b, tried)
    assert line.startswith("hil sandbox: backend qemu-tcg (") and "uml: userspace - ptrace" in line


def test_the_verdicts_are_cached_per_machine_and_build(fakes, monkeypatch):
    calls = fakes({"host": "missing", "uml": "panic", "qemu-kvm": "hang", "qemu-tcg": "work"})
    choose.select(backends.ALL, ["vcan0"])
    calls.clear()
    b, tried = choose.select(backends.ALL, ["vcan0"])
    assert b.name == "qemu-tcg" and calls == []          # nothing booted the second time
    assert all(v.cached for v in tried if v.booted)
    assert "(cached)" in choose.explain(tried)
    # another kernel or CPU: probed again
    monkeypatch.setattr(backends, "machine_key", lambda: "7.0|Other CPU|")
    choose.select(backends.ALL, ["vcan0"])
    assert calls == ["uml", "qemu-kvm", "qemu-tcg"]
    # --reprobe ignores the cache
    calls.clear()
    choose.select(backends.ALL, ["vcan0"], use_cache=False)
    assert calls == ["uml", "qemu-kvm", "qemu-tcg"]


def test_the_last_backend_boots_once_its_run_being_the_probe(fakes):
    """Where nothing is left to fall back to, a backend without a verdict is not booted
    twice (a TCG boot costs up to a minute): the command's own boot is the probe, and its
    outcome becomes the cached verdict. One that may hang unheard (KVM) is still probed."""
    calls = fakes({"host": "missing", "uml": "panic", "qemu-kvm": "hang", "qemu-tcg": "work"})
    b, tried = choose.select(("qemu-tcg",), ["vcan0"], probe_last=False)
    assert b.name == "qemu-tcg" and tried[-1].unprobed and calls == []
    assert sandbox.run_in_sandbox(["sh", "-c", "exit 3"], chosen=b, unprobed=True,
                                  log=lambda m: None) == 3
    assert calls == ["qemu-tcg"]
    b, tried = choose.select(("qemu-tcg",), ["vcan0"], probe_last=False)
    assert tried[-1].cached and tried[-1].ok and calls == ["qemu-tcg"]
    # a panic on that first boot is the verdict: the next run is told, without a boot
    b, tried = choose.select(("uml",), ["vcan0"], probe_last=False)
    assert sandbox.run_in_sandbox(["true"], chosen=b, unprobed=True,
                                  log=lambda m: None) == guest.NO_STATUS
    b, tried = choose.select(("uml",), ["vcan0"], probe_last=False)
    assert b is None and tried[-1].cached and "ptrace set fp regs failed" in tried[-1].why
    calls.clear()
    choose.select(("qemu-kvm",), ["vcan0"], probe_last=False)
    assert calls == ["qemu-kvm"]                 # probed, under its timeout


def test_nothing_works_is_one_error_naming_each_backend(fakes):
    fakes({"host": "missing", "uml": "panic", "qemu-kvm": "hang", "qemu-tcg": "panic"})
    with pytest.raises(UserError) as e:
        sandbox.pick("auto", ["vcan0"])
    msg = str(e.value)
    for name in backends.ALL:
        assert f"{name}: " in msg
    assert "hil sandbox --check" in msg


def test_check_tabulates_every_backend(fakes):
    fakes({"host": "missing", "uml": "panic", "qemu-kvm": "hang", "qemu-tcg": "work"})
    ok, lines = check(backends.ALL, ["vcan0"])
    assert ok
    rows = {ln.split()[0]: ln for ln in lines[1:]}
    assert set(rows) == set(backends.ALL)
    assert "no: userspace - ptrace set fp regs failed" in rows["uml"]
    assert rows["qemu-tcg"].endswith("works")
    assert rows["host"].split()[1] == "-"                 # nothing was booted


def test_wrapper_brings_back_status_output_cwd_and_environment(tmp_path, monkeypatch):
    """The script every backend runs, run on the host: what a guest gives back."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("SANDBOX_TEST_VALUE", "it's $HOME")
    out = guest.run(lambda w, s: ["sh", str(s)],
                    ["sh", "-c", "echo out-$SANDBOX_TEST_VALUE; echo err >&2; pwd > seen; exit 7"],
                    "", stream=False, keep=False)
    assert out.rc == 7 and out.why == ""
    assert (tmp_path / "seen").read_text().strip() == str(tmp_path)
    failed = guest.run(lambda w, s: ["sh", str(s)], ["true"],
                       "fail 'cannot create vcan0'", stream=False)
    assert failed.rc == guest.NO_STATUS and failed.why == "sandbox: cannot create vcan0"


def test_a_killed_sandbox_leaves_no_guest_behind(tmp_path):
    """SIGKILL (a test's timeout, the OOM killer) gives `hil sandbox` no chance to end its
    guest, which runs in a session of its own: the guest's group leader ends it then."""
    started = tmp_path / "started"
    code = ("import sys; from hil.sandbox import guest\n"
            "guest.run(lambda w, s: ['sh', str(s)], ['sh', '-c', f'echo $$ > {sys.argv[1]}; "
            "exec sleep 300'], '', stream=False)\n")
    p = subprocess.Popen([sys.executable, "-c", code, str(started)])
    try:
        deadline = time.monotonic() + 60
        while not (started.exists() and started.read_text().strip()):
            assert time.monotonic() < deadline and p.poll() is None, "the guest never started"
            time.sleep(0.05)
        pid = started.read_text().strip()
        assert _alive([pid])
    finally:
        p.kill()
        p.wait()
    deadline = time.monotonic() + 10
    while _alive([pid]) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not _alive([pid]), "the guest's command outlived its killed sandbox"


def test_missing_command_is_a_clean_error():
    r = subprocess.run(HIL + ["sandbox"], capture_output=True, text=True)
    assert r.returncode == 2
    assert "Traceback" not in r.stderr and "no command given" in r.stderr


def test_unknown_backend_is_a_clean_error():
    r = subprocess.run(HIL + ["sandbox", "--backend", "docker", "--", "true"],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "unknown sandbox backend 'docker'" in r.stderr


def test_missing_qemu_names_the_packages(monkeypatch):
    monkeypatch.setattr(backends.shutil, "which", lambda name, **kw: None)
    assert "qemu-system-x86 linux-image-amd64 busybox-static" in backends.Qemu(False).missing()
    monkeypatch.setattr(backends, "uml_binary", lambda: None)
    assert "user-mode-linux" in backends.Uml().missing()


def test_bus_factory_names_the_fix_for_a_missing_channel(monkeypatch):
    from hil.bus import channel as bus
    monkeypatch.setattr(bus, "host_can_socket", lambda: (True, "ok"))
    with pytest.raises(UserError, match=r"ip link add dev vcan9 type vcan"):
        bus.open_bus("vcan9", "socketcan")
    with pytest.raises(UserError, match="unknown CAN interface"):
        bus.open_bus("x", "pcan-nonexistent")


# -- real boots: every guest backend that boots on this machine ------------------------------

def _working_guests():
    """Guest backends that boot here (cached probes: at most one boot each per machine)."""
    cache = os.environ.get("HIL_SANDBOX_CACHE")
    os.environ.pop("HIL_SANDBOX_CACHE", None)       # the machine's own verdicts
    try:
        names = []
        for name in ("uml", "qemu-kvm", "qemu-tcg"):
            b, _ = choose.select((name,), sandbox.DEFAULT_CHANNELS)
            if b is not None:
                names.append(name)
        return names
    finally:
        if cache is not None:
            os.environ["HIL_SANDBOX_CACHE"] = cache


@pytest.fixture(scope="module")
def guests():
    names = _working_guests()
    if not names:
        if CI:
            pytest.fail("CI=true and no sandbox backend boots here", pytrace=False)
        pytest.skip("no sandbox backend boots here (`hil sandbox --check`)")
    return names


def _guest_pids(tmpdir):
    """Processes of the sandbox boots started with TMPDIR=tmpdir: UML, vng, virtme-run and
    QEMU all carry the boot's work dir (TMPDIR/hil-sandbox-*) in their arguments, so other
    boots on the machine (another checkout's tests) are not counted."""
    out = subprocess.run(["pgrep", "-f", f"{tmpdir}/hil-sandbox-"], capture_output=True,
                         text=True).stdout
    return set(out.split())


@pytest.fixture
def boot_tmpdir(monkeypatch):
    """A short TMPDIR of this test's own for the boots' work dirs."""
    import shutil
    import tempfile
    d = tempfile.mkdtemp(prefix="sbx")
    monkeypatch.setenv("TMPDIR", d)
    yield d
    shutil.rmtree(d, ignore_errors=True)


def _running(pid):
    """The start time (clock ticks after boot) of pid when it runs (not gone, not a zombie or
    dead), else None: with the start time, a pid the kernel has given to a new process
    since is not taken for the old one."""
    try:
        fields = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return None if fields[0] in ("Z", "X", "x") else fields[19]


def _alive(pids) -> set:
    """Those of pids still running (not gone, not a zombie)."""
    return {pid for pid in pids if _running(pid) is not None}


def _outliving(procs: dict, seconds: float) -> set:
    """Those of procs ({pid: start time}) still running after up to `seconds`: a process
    SIGKILLed has still to be scheduled to exit and free its memory (seconds for an
    emulated guest's gigabytes on a loaded host); one never killed stays."""
    deadline = time.monotonic() + seconds
    while True:
        left = {pid for pid, start in procs.items() if _running(pid) == start}
        if not left or time.monotonic() > deadline:
            return left
        time.sleep(0.1)


def test_each_guest_brings_back_status_output_cwd_env_and_vcan(guests, tmp_path, monkeypatch,
                                                              boot_tmpdir):
    """QEMU, where UML (or the host) works too, is checked in the smoke test's boot below:
    one emulated boot, not two."""
    monkeypatch.delenv("HIL_SANDBOX_CACHE")
    if "uml" in guests or backends.host_can_socket()[0]:
        guests = [g for g in guests if not g.startswith("qemu")] or guests
    for name in guests:
        before = _guest_pids(boot_tmpdir)
        marker = tmp_path / f"seen-{name}"
        r = subprocess.run(
            HIL + ["sandbox", "--backend", name, "--", "sh", "-c",
                   f"echo out-$HIL_SANDBOX_BACKEND; echo err >&2; pwd > {marker}; "
                   f"{sys.executable} -c 'import multiprocessing as m; m.Queue(); print(\"shm-ok\")'; "
                   "ip link show vcan1 >/dev/null && ip link show vcan3 >/dev/null && exit 7"],
            capture_output=True, text=True, timeout=600, cwd=tmp_path)
        assert r.returncode == 7, (name, r.stderr)
        assert f"out-{name}" in r.stdout and "shm-ok" in r.stdout
        assert "err" in r.stderr and f"backend {name}" in r.stderr
        assert marker.read_text().strip() == str(tmp_path)
        assert not _alive(_guest_pids(boot_tmpdir) - before), f"a {name} process outlived the command"


def test_interrupt_leaves_no_guest(guests, tmp_path, monkeypatch, boot_tmpdir):
    monkeypatch.delenv("HIL_SANDBOX_CACHE")
    name = guests[0]
    before = _guest_pids(boot_tmpdir)
    started = tmp_path / "started"
    p = subprocess.Popen(HIL + ["sandbox", "--backend", name, "--", "sh", "-c",
                                f"touch {started}; sleep 300"],
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=tmp_path)
    try:
        deadline = time.monotonic() + 600          # an emulated guest boots slowly when loaded
        while not started.exists():
            assert time.monotonic() < deadline, "guest never started the command"
            time.sleep(0.2)
        ours = {pid: _running(pid) for pid in _guest_pids(boot_tmpdir) - before}
        ours = {pid: start for pid, start in ours.items() if start is not None}
        assert ours, "no guest process while the command runs"
        p.send_signal(signal.SIGINT)
        p.wait(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert p.returncode == 130
    assert not _outliving(ours, 30), "a guest process outlived the sandbox"


@pytest.mark.timeout(1200)   # the guest's own limit is 900 s: a loaded host boots TCG slowly
def test_qemu_fallback_gets_a_vcan_smoke_run_where_uml_boots(tmp_path, paper_flut):
    """Where the host or UML runs the vcan suite, QEMU still gets one boot with vcan work in
    it, so the fallback cannot rot unseen on machines that never need it: 1000 frames from
    one process to another over vcan0, and a short lockstep `hil` run over vcan0 (fw-node
    and plant-sim as processes, the table built here on the host) whose torque bytes equal
    the in-process run's. The guest only does the CAN work (tests/sandbox_smoke.py); what
    it saw is judged here."""
    import json
    from pathlib import Path

    from hil.report import buslog
    from hil.run import runner
    from hil.bus.vcan_peer import SEND_ID, payload
    from specfmt.scenario import load_scenario
    root = Path(__file__).resolve().parent.parent
    if backends.Qemu(False).missing():
        if CI:
            pytest.fail(f"CI=true and QEMU is not installed: {backends.Qemu(False).missing()}",
                        pytrace=False)
        pytest.skip(backends.Qemu(False).missing())
    cache = os.environ.pop("HIL_SANDBOX_CACHE")
    try:
        first, _ = choose.select(("host", "uml"), sandbox.DEFAULT_CHANNELS)
    finally:
        os.environ["HIL_SANDBOX_CACHE"] = cache
    if first is None:
        pytest.skip("the vcan tests themselves run in QEMU on this machine")
    scenario = root / "tests" / "data" / "sandbox_smoke.toml"
    out = tmp_path / "guest"
    launched = time.time()
    # one vCPU: the guest's work is a lockstep ping-pong (one process busy at a time), which
    # a second vCPU hardly speeds up, and an emulated one is another thread a loaded host
    # must schedule
    # the machine's own verdicts, as _working_guests: where nested KVM hangs, its probe's
    # timeout is waited out once per machine, not once per run
    env = {k: v for k, v in os.environ.items() if k != "HIL_SANDBOX_CACHE"}
    r = subprocess.run(HIL + ["sandbox", "--backend", "qemu", "--cpus", "1", "--timeout", "900",
                              "--",
                              sys.executable, str(root / "tests" / "sandbox_smoke.py"), str(out),
                              str(paper_flut), str(scenario)],
                       cwd=tmp_path, capture_output=True, text=True, timeout=1000,
                       # an emulated CPU on a loaded host imports a node for minutes
                       env=dict(env, SANDBOX_SMOKE_MARKER="it's $HOME",
                                HIL_STARTUP_TIMEOUT_S="600"))
    if r.returncode != 0:
        # the nodes' own output says what they saw: a failure on CI's machine is read in its
        # log, the guest's files are gone with the clone
        tails = "".join(f"\n--- {f.name} (tail) ---\n{f.read_text(errors='replace')[-1500:]}"
                        for f in sorted((out / "run").glob("*.out")))
        pytest.fail(r.stdout[-2000:] + r.stderr[-2000:] + tails, pytrace=False)
    # what test_each_guest_... checks of the other guests (this boot is QEMU's only one)
    facts = json.loads((out / "facts.json").read_text())
    assert facts["cwd"] == str(tmp_path) and facts["marker"] == "it's $HOME" and facts["shm"]
    assert facts["backend"].startswith("qemu-") and f"backend {facts['backend']}" in r.stderr
    assert set(sandbox.DEFAULT_CHANNELS) <= set(facts["links"])
    phases = json.loads((out / "phases.json").read_text())
    print(f"qemu smoke: boot and start {phases['started_at'] - launched:.1f} s, frames "
          f"{phases['frames_s']:.1f} s, lockstep run {phases['lockstep_run_s']:.1f} s")
    # two processes, one vcan0: every frame, once, in order, unaltered
    frames = (out / "frames.txt").read_text().split()
    want = []
    for i in range(1000):
        want += [f"{SEND_ID:03X}", payload(i).hex()]
    assert frames == want, f"{len(frames) // 2} frames came, not the 1000 sent in order"
    # the lockstep run over vcan0 gives the in-process run's torque bytes, tick for tick
    sc = load_scenario(scenario)
    m = json.loads((out / "run" / "metrics.json").read_text())
    assert m["ticks"] == m["plant_ticks"] == sc.n_ticks == 300
    assert m["can_bus"] == "socketcan vcan0" and m["runner"] == "processes"
    over_vcan = buslog.loop_torque_frames(buslog.read_log(out / "run" / "bus.log"))
    inproc, _, _ = runner.simulate(sc, "fuzzy", table=paper_flut, link="virtual")
    assert over_vcan == inproc.torque_frames()


def test_qemu_initramfs_holds_the_init_busybox_and_modules_in_load_order(tmp_path):
    """The QEMU guest's own init (hil/sandbox/qemu.py): an archive cpio reads, with /init
    mounting the host root, the work dir and each writable directory, and every module after
    those it depends on (modules.dep), so that insmod in that order cannot fail."""
    import shutil
    from pathlib import Path

    from hil.sandbox import qemu
    kernel, busybox = backends.guest_kernel(), qemu.static_busybox()
    if not (kernel and busybox and shutil.which("cpio")):
        pytest.skip("no Debian guest kernel, static busybox or cpio here")
    work, rw = tmp_path / "w", tmp_path / "a,b"
    work.mkdir()
    rw.mkdir()
    script = work / "run.sh"
    qemu.write_initramfs(tmp_path / "initrd", work, script, [str(rw), str(rw / "sub")], kernel,
                         busybox)
    x = tmp_path / "x"
    x.mkdir()
    subprocess.run(["cpio", "-id", "--quiet"], input=(tmp_path / "initrd").read_bytes(), cwd=x,
                   check=True)
    assert os.access(x / "init", os.X_OK)
    assert (x / "bin" / "busybox").read_bytes() == Path(busybox).read_bytes()
    init = (x / "init").read_text()
    assert "hilroot /newroot" in init and f"switch_root $R /bin/sh {script}" in init
    import re
    mounts = [m.group(1).strip("'") for m in re.finditer(r"-t 9p -o \S+ hilrw\d+ (\S+)", init)]
    want = ["/newroot" + str(p) for p in (work, rw, rw / "sub")]
    assert sorted(mounts) == sorted(want)
    assert mounts.index(want[1]) < mounts.index(want[2])      # a parent before its child
    release = qemu.kernel_release(kernel)
    mods = qemu.module_files(release)
    assert [Path(m).read_bytes() == (x / "m" / f"{i:02d}.ko").read_bytes()
            for i, m in enumerate(mods)] == [True] * len(mods)
    base = f"/lib/modules/{release}/"
    deps = {ln.split(":")[0]: ln.split(":")[1].split()
            for ln in Path(base + "modules.dep").read_text().splitlines()}
    rel = [m[len(base):] for m in mods]
    for i, m in enumerate(rel):
        assert set(deps[m]) <= set(rel[:i]), m
    assert set(qemu.MODULES) <= set(rel)
    # QEMU's option syntax doubles a comma in a path
    argv = qemu.argv(kernel, tmp_path / "initrd", work, [str(rw)], kvm=False, mem="1G", cpus=1)
    assert any(f"path={str(rw).replace(',', ',,')}," in a for a in argv)


def test_qemu_guest_reads_the_venv_in_a_writable_share_through_the_cached_root(tmp_path):
    """The venv of the harness inside the current directory (as `make` builds it) is bound
    from the cached read-only root share over the uncached writable one: held before that
    share is mounted over it, bound after."""
    from pathlib import Path

    from hil.sandbox import qemu
    env = os.path.realpath(sys.prefix)
    in_venv = env != os.path.realpath(sys.base_prefix)
    assert qemu.read_only_views([os.path.dirname(env)]) == ([env] if in_venv else [])
    assert qemu.read_only_views([str(tmp_path)]) == []
    proj = tmp_path / "proj"
    venv = proj / ".venv"
    init = qemu.init_script([], tmp_path / "w", tmp_path / "w" / "run.sh", [str(proj)],
                            [str(venv)])
    lines = init.splitlines()
    hold = next(i for i, ln in enumerate(lines) if f"bind /newroot{venv} /v0" in ln)
    share = next(i for i, ln in enumerate(lines) if "-t 9p" in ln and f" /newroot{proj}" in ln)
    bind = next(i for i, ln in enumerate(lines) if f"bind /v0 /newroot{venv}" in ln)
    assert hold < share < bind < len(lines) - 1
    assert Path(lines[-1].split()[-1]) == tmp_path / "w" / "run.sh"
