"""The attacker on the bus (hil/studies/attack.py, `hil attack`), in process: every attack against
both twins accepts nothing, changes nothing, is seen, and leaves the owner able to arm; the
flood is rate-limited by the lockout; a replay across a restart fails and the owner
resynchronises in one round trip. And the harness's keyed runs: the same tracking as
without a key, and a firmware with a key that an unkeyed harness cannot arm."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from firmware_py import secoc as fw_secoc
from hil.studies.attack import ATTACKS, run_attacks

ROOT = Path(__file__).resolve().parent.parent
SCENARIO = ROOT / "scenarios" / "secured_smoke.toml"
KEY = bytes.fromhex((ROOT / "scenarios" / "secured_smoke.key").read_text().strip())


def _skip_without_c(kind):
    if kind == "c":
        from firmware_c.binding import available
        ok, why = available()
        if not ok:
            pytest.skip(why)


@pytest.mark.parametrize("kind", ["py", "c"])
@pytest.mark.parametrize("name", ATTACKS)
def test_each_attack_is_refused_and_seen(name, kind, paper_flut):
    _skip_without_c(kind)
    res = run_attacks(paper_flut.read_bytes(), KEY, frames=300, firmware=kind,
                      attacks=(name,))
    a = res["attacks"][name]
    assert a["tried"] >= 300 and a["accepted"] == 0 and not a["state_changed"]
    assert a["owner_arms_after"] is True
    det = a["detected"]
    if name == "forged_arm":       # no authenticator at all: held, replaced, never acted on
        assert det["auth_unauthenticated"] == a["tried"] - 1 and det["auth_failed"] == 0
    elif name == "flood":          # the lockout: a few verified, the rest refused unverified
        limit = fw_secoc.FAIL_LIMIT
        assert det["auth_lockouts"] >= 1
        assert det["auth_failed"] <= limit * det["auth_lockouts"]
        assert det["auth_failed"] + det["auth_refused"] == a["tried"]
    else:                          # patient attacks: every authenticator verified, failed
        assert det["auth_failed"] == det["auth_unauthenticated"] > 0
        assert det["auth_refused"] == 0
    if name == "restart_replay":
        assert a["resync_round_trips"] == 1


def test_both_twins_count_the_attacks_alike(paper_flut):
    _skip_without_c("c")
    table = paper_flut.read_bytes()
    py = run_attacks(table, KEY, frames=200, firmware="py")
    c = run_attacks(table, KEY, frames=200, firmware="c")
    assert py["attacks"] == c["attacks"]


def test_hil_attack_writes_its_figures(tmp_path, paper_flut):
    out = tmp_path / "att"
    p = subprocess.run([sys.executable, "-m", "hil", "attack", "--scenario", str(SCENARIO),
                        "--table", str(paper_flut), "--frames", "100", "--attack", "flood",
                        "--attack", "forged_arm", "--out", str(out)],
                       capture_output=True, text=True, cwd=ROOT)
    assert p.returncode == 0, p.stderr
    res = json.loads((out / "attacks.json").read_text())
    assert set(res["attacks"]) == {"flood", "forged_arm"} and res["accepted"] == 0
    assert "0 accepted" in p.stdout and KEY.hex() not in p.stdout + p.stderr


def test_hil_attack_needs_a_key(tmp_path, paper_flut):
    p = subprocess.run([sys.executable, "-m", "hil", "attack", "--scenario",
                        str(ROOT / "scenarios" / "short_smoke.toml"), "--table", str(paper_flut),
                        "--out", str(tmp_path)], capture_output=True, text=True, cwd=ROOT)
    assert p.returncode == 2 and "no key_file" in p.stderr and "Traceback" not in p.stderr


def test_a_keyed_run_tracks_as_the_unkeyed_one(paper_flut):
    from hil.bus import wire
    from hil.run import inprocess, runner
    from hil.bus.secoc import SEC_AUTH
    from specfmt.scenario import load_scenario
    sc = load_scenario(SCENARIO)
    plain = load_scenario(ROOT / "scenarios" / "short_smoke.toml")
    art = runner.load_artifact(paper_flut)
    r1, fw1, _ = runner.simulate(sc, "fuzzy", artifact=art, link="direct")
    r0, fw0, _ = runner.simulate(plain, "fuzzy", artifact=art, link="direct")
    assert r1.fw.auth is not None and r1.fw.auth.accepted > 0 and r1.fw.auth.failed == 0
    assert r0.fw.auth is None
    assert r1.torque_frames() == r0.torque_frames()
    auth_id = wire.frame_id(SEC_AUTH)
    assert sum(m.arbitration_id == auth_id for m in r1.messages) == r1.fw.auth.accepted
    assert not any(m.arbitration_id == auth_id for m in r0.messages)
    # the same firmware without the harness's key: nothing arms it
    from firmware_py.controller import Firmware
    fw = Firmware(None, runner.firmware_config(sc, "fuzzy"), artifact=art)
    fw.set_key(bytes(16))
    with pytest.raises(RuntimeError, match="did not (arm|finish)"):
        inprocess.lockstep_run(sc, fw, "fuzzy", key=KEY, max_steps=3000).run()
    assert fw.state == 0 and fw.ticks == 0 and fw.auth.accepted == 0 and fw.auth.failed > 0


# `hil attack` whose second attack blocks until a signal comes (the first has ended and is
# announced): the SIGINT then always lands mid-run, however slow the machine.
BLOCKED = r"""
import sys, time
from hil import cli
from hil.studies import attack
real = attack.attack
def attack_(name, *a, **kw):
    if name == "random_mac":
        print("blocked", flush=True)
        time.sleep(120)
    return real(name, *a, **kw)
attack.attack = attack_
sys.exit(cli.main(sys.argv[1:]))
"""


@pytest.mark.parametrize("sig,status", [("SIGINT", 130), ("SIGTERM", 143)])
def test_ctrl_c_keeps_the_attacks_that_ended(paper_flut, tmp_path, sig, status):
    # Ctrl-C, and SIGTERM alike (a service manager, `timeout`, a CI job cancelled)
    import signal
    argv = [sys.executable, "-c", BLOCKED, "attack", "--scenario", str(SCENARIO), "--table",
            str(paper_flut), "--frames", "50", "--out", str(tmp_path), "--attack", "replay",
            "--attack", "random_mac", "--attack", "flood"]
    p = subprocess.Popen(argv, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True)
    try:
        assert p.stdout.readline().strip() == "blocked"
        p.send_signal(getattr(signal, sig))
        out, err = p.communicate(timeout=60)
    finally:
        p.kill()
        p.wait()
    res = json.loads((tmp_path / "attacks.json").read_text())
    assert p.returncode == status and "Traceback" not in err, err
    assert list(res["attacks"]) == ["replay"] and res["tried"] == res["attacks"]["replay"]["tried"]
    assert res["interrupted"] == {"signal": sig, "during": "random_mac", "not_run": ["flood"]}
    assert f"interrupted during random_mac ({sig})" in err and "replay" in out
