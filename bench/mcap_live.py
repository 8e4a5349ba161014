"""What the Foxglove outputs cost (hil.report.mcap_export, hil.report.live).

1. --live: ticks/s of the in-process lockstep loop (runner.simulate, the run itself; the
   metrics and files after it are the same either way) without --live, with --live and
   no viewer, with a viewer subscribed to every topic at the default live rate (100 Hz)
   and at every tick; the server and the messages in a process of their own, as with
   `hil run --live`. The viewer is a Foxglove WebSocket client in a process of its own
   (as Foxglove is), over loopback, subscribed either to every topic or to those the
   layout's panels show (docs/foxglove-layout.json). Wall ticks/s, and ticks per second of
   the loop thread's own CPU time (the server's threads and the viewer apart: the figure
   a loaded machine disturbs least). And, most directly, the loop thread's CPU time spent
   inside the live hooks themselves (InProcessFeed's listener and flush: collecting the
   rows, sending them to the live process), as a share of that run's loop CPU time: the
   cost --live adds to the loop, measured in the run that pays it, so that the load of
   the machine (which moves the whole run's time by +-10 %) cancels out. Cases
   interleaved in a shuffled order each repetition (seeded), REPS times each; medians,
   quartiles and extremes; the slowdowns are paired (each repetition's run against the
   same repetition's run without --live). Target: <= 5 % of the loop's time.
2. --mcap: the wall and CPU time to write the MCAP of a 30 s run (paper_mixed), from the
   run's memory (what `hil run --mcap` does after the run) and from its folder (`hil
   export RUN_DIR --mcap`). Target: <= 5 s.

    .venv/bin/python bench/mcap_live.py [--reps 3] [--table build/paper.flut]

Writes bench/results/mcap_live.json.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from hil.report import live, mcap_export
from hil.run import runner

VIEWER = r"""
import asyncio, json, sys, websockets
async def main(port, only):
    n = 0
    async with websockets.connect(f"ws://127.0.0.1:{port}", max_size=None,
                                  subprotocols=["foxglove.sdk.v1"]) as ws:
        sub = 0
        try:
            while True:
                m = await ws.recv()
                if isinstance(m, str):
                    d = json.loads(m)
                    if d["op"] == "advertise":
                        subs = []
                        for c in d["channels"]:
                            if only is not None and c["topic"] not in only:
                                continue
                            sub += 1
                            subs.append({"id": sub, "channelId": c["id"]})
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                else:
                    n += 1
        except websockets.ConnectionClosed:
            pass
    print(n)
asyncio.run(main(int(sys.argv[1]), None if sys.argv[2] == "all" else set(json.loads(sys.argv[2]))))
"""


class TimedFeed(live.InProcessFeed):
    """InProcessFeed with the loop thread's CPU time inside its hooks: flush() (once a
    batch, and from stop()) timed with thread_time; the listener's own calls (one a frame, an append
    and a comparison) counted, their cost per call measured apart (listener_call_cpu_s):
    thread_time costs ~4 us a call on these machines, more than the call it would time."""

    hook_cpu_s = 0.0
    calls = 0

    def on_message_received(self, msg) -> None:
        self.calls += 1
        super().on_message_received(msg)

    def flush(self) -> None:
        t = time.thread_time()
        super().flush()
        self.hook_cpu_s += time.thread_time() - t


def listener_call_cpu_s(n: int = 200_000) -> float:
    """CPU time of one InProcessFeed.on_message_received that does not flush."""
    import can

    class Target:
        batch_ticks = 10 ** 9

    class Run:
        plant_rows = ()
    feed = live.InProcessFeed(Target())
    feed.attach(Run())
    msg = can.Message(arbitration_id=0x110, data=bytes(8))
    t = time.thread_time()
    for _ in range(n):
        feed.on_message_received(msg)
    return (time.thread_time() - t) / n


def _quartiles(xs) -> dict:
    xs = sorted(xs)
    q = statistics.quantiles(xs, n=4, method="inclusive") if len(xs) > 1 else [xs[0]] * 3
    return {"min": xs[0], "q1": q[0], "median": q[1], "q3": q[2], "max": xs[-1]}


def one_run(sc, artifact, case: str) -> dict:
    server = viewer = feed = None
    if case != "no_live":
        rate = 0.0 if case.endswith("every_tick") else live.DEFAULT_RATE_HZ
        server = live.LiveProcess(sc, "/fuzzy", rate, port=0)     # as `hil run --live`
        feed = TimedFeed(server)
        if case.startswith("viewer"):
            only = "all"
            if "layout" in case:        # what Foxglove asks for with docs/foxglove-layout.json
                from hil.report.foxglove_layout import layout, topics_named
                only = json.dumps(sorted(topics_named(json.loads(layout().to_json()))))
            viewer = subprocess.Popen([sys.executable, "-c", VIEWER, str(server.port), only],
                                      stdout=subprocess.PIPE, text=True)
            if not feed.wait_for_viewer(30):
                raise RuntimeError("the viewer did not subscribe")
    try:
        c0, t0, m0 = time.process_time(), time.perf_counter(), time.thread_time()
        r, _, _ = runner.simulate(sc, "fuzzy", artifact=artifact, link="virtual", live=feed)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        loop_cpu = time.thread_time() - m0
    finally:
        if server is not None:
            server.close()
    got = None
    if viewer is not None:
        out, _ = viewer.communicate(timeout=60)
        got = int(out.strip() or 0)
    ticks = len(r.plant_rows)
    hook = 0.0
    if feed is not None:
        hook = feed.hook_cpu_s + feed.calls * listener_call_cpu_s()
    return {"ticks": ticks, "wall_s": wall, "cpu_s": cpu, "loop_thread_cpu_s": loop_cpu,
            "ticks_per_s": ticks / wall, "ticks_per_loop_cpu_s": ticks / loop_cpu,
            "live_hook_cpu_s": hook, "live_hook_share": hook / loop_cpu,
            "viewer_messages": got}


def live_cost(scenario: Path, table: Path, reps: int) -> dict:
    sc = runner.load_scenario(scenario)
    artifact = runner.load_artifact(table)
    cases = ("no_live", "live_no_viewer", "viewer_layout_100hz", "viewer_all_100hz",
             "viewer_all_every_tick")
    import random
    rng = random.Random(1)
    runs = {c: [] for c in cases}
    one_run(sc, artifact, "no_live")            # warm-up (imports, caches)
    one_run(sc, artifact, "viewer_all_100hz")
    for _ in range(reps):
        order = list(cases)
        rng.shuffle(order)
        for c in order:
            runs[c].append(one_run(sc, artifact, c))
    med = {c: statistics.median(r["ticks_per_s"] for r in runs[c]) for c in cases}
    cpu = {c: statistics.median(r["ticks_per_loop_cpu_s"] for r in runs[c]) for c in cases}

    def paired(key):
        return {c: _quartiles([1 - a[key] / b[key] for a, b in zip(runs[c], runs["no_live"])])
                for c in cases if c != "no_live"}
    hook = {c: _quartiles([r["live_hook_share"] for r in runs[c]]) for c in cases
            if c != "no_live"}
    worst = max(h["max"] for h in hook.values())
    return {"scenario": str(scenario.relative_to(ROOT)), "reps": reps,
            "ticks_per_s_median": med,
            "slowdown_vs_no_live": {c: 1 - med[c] / med["no_live"] for c in cases},
            "ticks_per_loop_cpu_s_median": cpu,
            "loop_cpu_slowdown_vs_no_live": {c: 1 - cpu[c] / cpu["no_live"] for c in cases},
            "paired_wall_slowdown": paired("ticks_per_s"),
            "paired_loop_cpu_slowdown": paired("ticks_per_loop_cpu_s"),
            "live_hook_share_of_loop_cpu": hook,
            "target_slowdown_max": 0.05,
            "met": worst <= 0.05,
            "runs": runs}


def mcap_cost(scenario: Path, table: Path) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        t0 = time.perf_counter()
        res = runner.run_inprocess(scenario, "fuzzy", table=table, out=out)
        run_s = time.perf_counter() - t0
        sc = runner.load_scenario(scenario)
        times = {}
        for how in ("from_memory", "from_folder"):
            kw = ({"trace": res["trace"], "messages": res["messages"]}
                  if how == "from_memory" else {})
            c0, t0 = time.process_time(), time.perf_counter()
            path = mcap_export.export_run(out, Path(tmp) / f"{how}.mcap", scenario=sc,
                                          table=table, **kw)
            times[how] = {"wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0,
                          "bytes": path.stat().st_size}
        same = (Path(tmp) / "from_memory.mcap").read_bytes() == (Path(tmp) / "from_folder.mcap").read_bytes()
    return {"scenario": str(scenario.relative_to(ROOT)), "ticks": res["metrics"]["ticks"],
            "frames": sum(res["metrics"]["bus"]["frames"].values()), "run_wall_s": run_s,
            "write": times, "same_bytes": same, "target_s": 5.0,
            "met": times["from_memory"]["wall_s"] <= 5.0}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--reps", type=int, default=8)
    p.add_argument("--table", type=Path, default=ROOT / "build" / "paper.flut")
    p.add_argument("--live-scenario", type=Path, default=ROOT / "scenarios" / "short_smoke.toml")
    p.add_argument("--mcap-scenario", type=Path, default=ROOT / "scenarios" / "paper_mixed.toml")
    p.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "mcap_live.json")
    a = p.parse_args(argv)
    result = {"live": live_cost(a.live_scenario, a.table, a.reps),
              "mcap": mcap_cost(a.mcap_scenario, a.table),
              "load_average_1min": os.getloadavg()[0], "cpus": os.cpu_count()}
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(result, indent=2, sort_keys=True) + "\n")
    lv, mc = result["live"], result["mcap"]
    print("live: ticks/s " + ", ".join(f"{c} {v:.0f}" for c, v in lv["ticks_per_s_median"].items()))
    print("live: slowdown " + ", ".join(f"{c} {v:+.1%}" for c, v in lv["slowdown_vs_no_live"].items()))
    for key, what in (("paired_wall_slowdown", "wall slowdown, paired"),
                      ("paired_loop_cpu_slowdown", "loop CPU slowdown, paired"),
                      ("live_hook_share_of_loop_cpu", "loop CPU inside the live hooks")):
        print(f"live: {what} (median [q1, q3] min..max):")
        for c, q in lv[key].items():
            print(f"  {c:24s} {q['median']:+7.2%} [{q['q1']:+.2%}, {q['q3']:+.2%}] "
                  f"{q['min']:+.2%}..{q['max']:+.2%}")
    print(f"live: target <= 5 % of the loop's time in the hooks: "
          f"{'met' if lv['met'] else 'NOT met'}")
    print(f"mcap of {mc['ticks']} ticks, {mc['frames']} frames: "
          + ", ".join(f"{k} {v['wall_s']:.2f} s wall / {v['cpu_s']:.2f} s CPU"
                      for k, v in mc["write"].items()) + f"; same bytes: {mc['same_bytes']}")
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
