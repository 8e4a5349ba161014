"""`hil compare`: the paper's question on one scenario. Runs the fuzzy and the classical
firmware (and the float oracle), then writes compare.md, metrics.json and the figures.

Both controllers are judged in the same settling band per error signal (the wider of the
two runs' own bands), so neither is measured by its own ripple. Every ratio is printed next
to the effort ratio: a win bought with more torque is labelled as such (DESIGN 8a)."""
from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np

from ..report import analysis, metrics, plots
from ..run import classical
from . import oracle as oracle_mod
from ..report.metrics import clean_json

# Which way is better for each headline row (None: informative only, no verdict).
_LOWER_IS_BETTER = ("peak |", "delay time", "settling time", "RMS", "ripple", "start-up peak")
_TIE = 0.02   # ratios within 2 % of 1 are reported as a tie
ORACLE_POSE_BOUND_M = 1e-3   # the fixed point's pose deviation from the float oracle
# The faults by which the supervision says the loop lost its path. Where the float loop
# itself ends in one, the pose bound is not applied: such a loop amplifies any difference
# (heading_opp's fuzzy run: gains x (1 + 1e-9) move the float robot itself by 0.86 mm before
# its TRACKING_LOST, docs/metrics.md), so no arithmetic can be held to a millimetre there.
# What is checked instead is what such a run tests, the supervision: the fixed point must
# end with the same fault, at the float loop's faulting tick within END_TICK_SHARE of it.
LOST_PATH_FAULTS = ("TRACKING_LOST", "OVERSPEED")
END_TICK_SHARE = 0.01        # heading_opp: TRACKING_LOST at tick 3458, so +-35 ticks
NOT_RANKED = "not ranked"    # the verdict where a run of the pair did not track


def matched_effort(sc, target: float, artifact, *, lo: float = 1.0, hi: float = 2.0,
                   log=None, known=None, n_ticks: int | None = None, engine: str = "reference"):
    """Classical backstepping at the table's own gains times s (hil.run.classical.at_scale),
    s chosen by hil.run.classical.match_effort (the search hil sweep uses, same tolerance)
    so that its effort matches `target` (the fuzzy run's), by in-process lockstep runs of
    the integer firmware. The first bracket is [lo, hi] (widened by the search if need be);
    `known` = (trace, effort) of the scale-1 run if one exists (the classical run itself),
    saving a run. A run the firmware faulted in counts as too much gain. Returns (s, trace,
    effort, history): s None when no scale in reach matched (the closest run's trace and
    effort are returned). n_ticks: the effort is over the first n_ticks only (the fuzzy
    run's length when it ended early, so that both efforts cover the same seconds)."""
    from ..run import runner
    history = []
    seen = {}

    def effort_at(scale):
        if known is not None and scale == 1.0:
            tr, e = known
        else:
            tr = runner.simulate_trace(sc, artifact=classical.at_scale(artifact, scale),
                                       mode="classical", engine=engine)
            e = metrics.effort(tr["tau_r"][:n_ticks], tr["tau_l"][:n_ticks],
                               sc.control_period_s)["effort_int_tau2"]
        history.append((scale, e))
        seen[scale] = (tr, e)
        if log:
            log(f"matched effort: scale {scale:.4g} -> effort {e:.5g} (target {target:.5g})")
        faulted = bool(np.any(np.asarray(tr["fault"])))
        return (math.inf if faulted else e), tr

    try:
        s, e, tr, _ = classical.match_effort(effort_at, target, lo, hi)
        return s, tr, e, history
    except classical.MatchError:
        if not seen:
            effort_at(1.0)
        s = min(seen, key=lambda k: abs(seen[k][1] / target - 1))
        return None, seen[s][0], seen[s][1], history


def common_bands(m_a: dict, m_b: dict) -> dict:
    return {sig: max(m_a["tracking"][sig]["band"], m_b["tracking"][sig]["band"])
            for sig, _ in metrics.ERRORS}


def rejudge(tr: dict, m: dict, dt: float, torque_limit: float, bands: dict, **kw) -> dict:
    """The run's metrics again with the common bands (everything else unchanged)."""
    again = analysis.run_metrics(tr, dt, torque_limit, band_override=bands, **kw)
    out = dict(m)
    out["tracking"] = again["tracking"]
    return out


def _ratio(a, b):
    if a is None or b is None:
        return None
    if b == 0:
        return None if a == 0 else math.inf
    return a / b


def verdict(label: str, ratio, effort_ratio, ranked: bool = True) -> str:
    """The verdict of one figure; ranked False (a run of the pair faulted, was interrupted
    or did not converge) gives NOT_RANKED for every judged figure: a run that did not track
    is not better or worse at tracking figure by figure."""
    if ratio is None or not any(label.startswith(p) for p in _LOWER_IS_BETTER):
        return ""
    if not ranked:
        return NOT_RANKED
    if abs(ratio - 1) <= _TIE:
        return "tie"
    if ratio < 1:
        if effort_ratio is not None and effort_ratio > 1 + _TIE:
            return f"fuzzy better, with {effort_ratio:.2f}x the effort"
        return "fuzzy better"
    return "**classical better**"


def ranked(*ms) -> bool:
    """Whether a pair of runs is judged figure by figure: both converged (analysis.run_end;
    a run without an `end` record counts as converged)."""
    return all(m.get("end", {}).get("converged", True) for m in ms)


def table_rows(mf: dict, mc: dict, mm: dict | None = None):
    """(label, unit, fuzzy, classical, ratio, effort ratio, verdict, matched, ratio to matched,
    verdict against matched) per headline figure."""
    rk, rk_m = ranked(mf, mc), mm is not None and ranked(mf, mm)
    eff = _ratio(mf["effort"]["effort_int_tau2"], mc["effort"]["effort_int_tau2"])
    eff_m = None if mm is None else _ratio(mf["effort"]["effort_int_tau2"], mm["effort"]["effort_int_tau2"])
    hm = analysis.headline(mm) if mm is not None else [(None, None, None)] * len(analysis.headline(mf))
    rows = []
    for (label, vf, unit), (_, vc, _), (_, vm, _) in zip(analysis.headline(mf), analysis.headline(mc), hm):
        r = _ratio(vf, vc)
        rm = _ratio(vf, vm) if mm is not None else None
        rows.append((label, unit, vf, vc, r, eff, verdict(label, r, eff, rk),
                     vm, rm, verdict(label, rm, eff_m, rk_m) if mm is not None else ""))
    return rows, eff


def _num(v) -> str:
    if v is None:
        return "n/a"
    if isinstance(v, float) and math.isinf(v):
        return "inf"
    return f"{v:.4g}"


def _stop_note(m: dict) -> str:
    st = m.get("end", {}).get("stop")
    if not st:
        return ""
    if not st["standstill_at_end"]:
        return f"; the robot is still moving at the end ({st['speed_at_end_m_s']:.3g} m/s)"
    return (f"; controlled stop from {st['speed_at_fault_m_s']:.3g} m/s: standstill after "
            f"{st['time_s']:.3g} s, {st['distance_m']:.3g} m")


def _describe(name, m) -> str:
    runner, bus = m.get("runner", "?"), m.get("can_bus", "in-process")
    return f"{name} ({bus if bus.startswith(runner) else f'{runner}, {bus}'})"


def _latency(m, key):
    """A round trip in the lockstep loop in process is no measurement (simulated time, no
    wire: every frame carries its tick's time): n/a, not 0."""
    if m.get("runner") == "in-process" and m.get("clock") == "lockstep":
        return "n/a (lockstep in process)"
    return _num(m["timing"].get(key))


def _end_of(m: dict) -> str:
    e = m.get("end")
    return e["summary"] if e else "how it ended is not known"


def span_of(runs: dict, keys) -> dict:
    """The ticks each compared run has and the common span the table's figures are over."""
    ticks = {k: len(runs[k]["trace"]["t"]) for k in keys if k in runs}
    n = min(ticks.values())
    k0 = min(ticks, key=ticks.get)
    t = runs[k0]["trace"]["t"]
    return {"ticks": ticks, "common_ticks": n, "differ": len(set(ticks.values())) > 1,
            "common_end_s": float(t[n - 1] - t[0]) if n else 0.0}


def _truncated(tr: dict, n: int) -> dict:
    return {k: (np.asarray(v)[:n] if np.ndim(v) == 1 and len(v) >= n else v) for k, v in tr.items()}


def _first_ticks(tr: dict, n: int) -> dict:
    """A node trace's rows of ticks 0..n-1: merging only these gives the merged trace's
    first n rows (both nodes count ticks from 0), without the analytic reference of the
    ticks after them, which costs more than the fixed-point run itself."""
    tick = np.asarray(tr["tick"])
    keep = tick < n
    return {k: (np.asarray(v)[keep] if np.ndim(v) == 1 and len(v) == tick.size else v)
            for k, v in tr.items()}


def _within(faults_seen: list, tr: dict, n: int) -> list:
    """The faults a run reported, if its trace ends inside the first n ticks (a fault
    after them is not this span's ending)."""
    return list(faults_seen) if len(tr["t"]) < n else []


def checks(deviation: dict | None, runs: dict) -> list[dict]:
    """The pass/fail checks of a comparison: the fixed point against the float oracle."""
    out = []
    if deviation is not None:
        d = deviation["pose_deviation_max_m"]
        ef, eo = runs["fuzzy"]["metrics"].get("end"), runs.get("oracle", {}).get("metrics", {}).get("end")
        c = {"check": "fixed point vs float oracle, pose deviation max",
             "value_m": d, "bound_m": ORACLE_POSE_BOUND_M,
             "passed": bool(d <= ORACLE_POSE_BOUND_M), "over_ticks": deviation["ticks"]}
        lost = bool(eo and eo.get("ended") == "fault" and eo.get("fault") in LOST_PATH_FAULTS)
        if lost:
            c["passed"] = None
            c["not_applied"] = (f"the float loop itself lost its path ({eo['summary']}): "
                                "checked instead that the fixed point ends with the same "
                                f"fault within {end_tick_tolerance(eo['at_tick'])} ticks")
        out.append(c)
        if ef and eo and not ef.get("cut"):     # a run cut from outside ends as it was cut
            same = (ef["ended"], ef["fault"]) == (eo["ended"], eo["fault"])
            c = {"check": "fixed point and float oracle end the same way",
                 "fixed": ef["summary"], "oracle": eo["summary"], "passed": bool(same)}
            if lost:
                tol = end_tick_tolerance(eo["at_tick"])
                c["tick_tolerance"] = tol
                c["passed"] = bool(same and abs(ef["at_tick"] - eo["at_tick"]) <= tol)
            out.append(c)
    return out


def end_tick_tolerance(at_tick: int) -> int:
    """How many ticks from the float loop's faulting tick the fixed point may fault, where
    the float loop lost its path: END_TICK_SHARE of the ticks it ran, at least one."""
    return max(1, math.ceil(END_TICK_SHARE * (at_tick + 1)))


def oracle_check(sc, artifact, gains_fn, *, n_ticks: int | None = None,
                 engine: str = "fast") -> dict:
    """The oracle checks of `hil compare` alone: the fuzzy firmware in process on the table
    `artifact` against the float oracle with `gains_fn` (hil.studies.oracle.fuzzy_gains of the
    table's spec), over the first n_ticks (None: the whole scenario). Returns the deviation,
    the checks, how each run ended and the two merged traces (bench/oracle_check.py, the
    host tests)."""
    from ..report import trace as trace_mod
    from ..run import runner
    dt = sc.control_period_s
    n = sc.n_ticks if n_ticks is None else min(n_ticks, sc.n_ticks)
    r, fw, pl = runner.simulate(sc, "fuzzy", artifact=artifact, engine=engine)
    seen = {"fuzzy": list(r.fw.fault_history)}
    fw, pl = _first_ticks(fw, n), _first_ticks(pl, n)
    fixed = trace_mod.merge(fw, pl, sc.reference(), dt, faults_seen=seen["fuzzy"])
    flt, seen["oracle"] = oracle_mod.simulate(sc, gains_fn, n_ticks=n)
    traces = {"fuzzy": fixed, "oracle": flt}
    ends = {k: analysis.run_end(tr, n, dt, faults_seen=_within(seen[k], tr, n))
            for k, tr in traces.items()}
    deviation = oracle_mod.deviation(fixed, flt)
    runs = {k: {"metrics": {"end": e}} for k, e in ends.items()}
    return {"ticks": n, "deviation": deviation, "checks": checks(deviation, runs),
            "ends": {k: e["summary"] for k, e in ends.items()},
            "traces": {"fixed": fixed, "oracle": flt}}


def markdown(sc, runs: dict, rows, eff, deviation: dict | None, notes: list[str],
             matched: dict | None = None, bus_note: str | None = None,
             span: dict | None = None, checks_: list | None = None, front: bool = False) -> str:
    mf, mc = runs["fuzzy"]["metrics"], runs["classical"]["metrics"]
    wins = [r[0] for r in rows if r[6].startswith("fuzzy better")]
    losses = [r[0] for r in rows if r[6].startswith("**classical")]
    dt_ms = sc.control_period_s * 1e3
    head = [f"# {sc.name}: fuzzy vs classical backstepping", "",
            sc.description or "", ""]
    head += [("How each run ended (converged: ran to the end without a fault, final errors "
              f"within {analysis.CONVERGE_M:g} m and {analysis.CONVERGE_RAD:g} rad, the sweep's "
              "definition):"), ""]
    head += [f"- {k}: {_end_of(v['metrics'])}" + _stop_note(v["metrics"]) for k, v in runs.items()]
    head.append("")
    for k, v in runs.items():
        cut = (v["metrics"].get("end") or {}).get("cut")
        if cut:
            head += [(f"**The {k} run was cut short** ({cut['why']}): this comparison has "
                      "what it ran, its folder the traces, bus log and metrics up to there."), ""]
    if span is not None and span["differ"]:
        head += ["**The runs end at different ticks** ("
                 + ", ".join(f"{k} {n}" for k, n in span["ticks"].items())
                 + f" ticks of {dt_ms:g} ms): every figure and ratio in the tables below is "
                 f"over the common span, the first {span['common_ticks']} ticks "
                 f"(0 to {span['common_end_s'] + sc.control_period_s:.4g} s).", ""]
    failed = [c for c in (checks_ or []) if c["passed"] is False]
    for c in failed:
        if "bound_m" in c:
            head.append(f"**Failed check**: {c['check']} {c['value_m'] * 1e3:.4g} mm, bound "
                        f"{c['bound_m'] * 1e3:g} mm (over {c['over_ticks']} ticks).")
        else:
            head.append(f"**Failed check**: {c['check']}: fixed point {c['fixed']}; "
                        f"float oracle {c['oracle']}.")
    if failed:
        head.append("")
    n_judged = sum(1 for r in rows if r[6])
    if ranked(mf, mc):
        verdict_line = (f"- Fuzzy better on {len(wins)} of {n_judged} judged figures"
                        + (f"; classical better on: {', '.join(losses)}." if losses
                           else "; classical better on none."))
    else:
        verdict_line = (f"- Fuzzy vs classical is **not ranked** figure by figure: fuzzy "
                        f"{_end_of(mf)}; classical {_end_of(mc)}. A run that did not track "
                        "is not better or worse at tracking.")
    out = head + [
           "Runs: " + "; ".join(_describe(k, v["metrics"]) for k, v in runs.items()) + ". "
           f"{mf['ticks']} ticks of {dt_ms:g} ms (fuzzy). Metric definitions: docs/metrics.md.",
           *(["", f"The fuzzy and classical runs' {bus_note}."] if bus_note else []),
           "", "## Summary", "",
           f"- Control effort (integral of tau^2) fuzzy/classical: **{_num(eff)}**.",
           verdict_line,
           ]
    if eff is not None and eff > 1 + _TIE and wins:
        out.append("- Every fuzzy win here is bought with more torque; a classical controller "
                   "with gains raised to the same effort is the fair baseline.")
    if matched is not None:
        mw = [r[0] for r in rows if r[9].startswith("fuzzy better")]
        ml = [r[0] for r in rows if r[9].startswith("**classical")]
        mm = runs["classical_matched"]["metrics"]
        if not ranked(mf, mm):
            which = (f"gains x {matched['scale']:.3g}" if matched["scale"] is not None else
                     "no scale in the searched range matched, the closest run shown")
            out.append(f"- Classical at matched effort ({which}): "
                       f"**not ranked** figure by figure: fuzzy {_end_of(mf)}; matched "
                       f"classical {_end_of(mm)}.")
        elif matched["scale"] is None:
            out.append(f"- No classical gain scale in the searched range matched the fuzzy effort "
                       f"(closest: effort {matched['effort']:.4g}); the matched column shows that run.")
        else:
            out.append(f"- Classical at matched effort (every gain x {matched['scale']:.3g}, effort "
                       f"{matched['effort']:.4g} vs fuzzy {mf['effort']['effort_int_tau2']:.4g}): "
                       f"fuzzy better on {len(mw)}, classical better on {len(ml)}"
                       + (f" ({', '.join(ml)})." if ml else "."))
    out += [f"- {n}" for n in notes]
    mhead = " classical @ matched effort | fuzzy/matched | verdict vs matched |" if matched else ""
    msep = "---|---|---|" if matched else ""
    out += ["", "## Every metric", "",
            f"Verdicts (lower is better): a fuzzy/classical ratio within {_TIE:.0%} of 1 is a "
            "tie, below that fuzzy is better, above it classical (a fuzzy win with more than "
            f"{_TIE:.0%} more effort says how much more).", "",
            "| metric | unit | fuzzy | classical | fuzzy/classical | effort fuzzy/classical | verdict |" + mhead,
            "|---|---|---|---|---|---|---|" + msep]
    for label, unit, vf, vc, r, e, v, vm, rm, vvm in rows:
        extra = f" {_num(vm)} | {_num(rm)} | {vvm} |" if matched else ""
        cell = label.replace("|", "\\|")    # |e_x| must not split the markdown cell
        out.append(f"| {cell} | {unit} | {_num(vf)} | {_num(vc)} | {_num(r)} | {_num(e)} | {v} |" + extra)
    out += ["", "Settling bands (common to both runs): " + ", ".join(
        f"{sig} {_num(mf['tracking'][sig]['band'])}" for sig, _ in metrics.ERRORS) + ".", ""]
    out += ["## Lyapunov monitor (Theorem III.1)", "",
            "Share of ticks where each hypothesis held, and where dV0/dt <= 0.", "",
            "| condition | fuzzy | classical |", "|---|---|---|"]
    for k in mf["lyapunov"]["fractions"]:
        out.append(f"| {k} | {mf['lyapunov']['fractions'][k]:.4f} | {mc['lyapunov']['fractions'][k]:.4f} |")
    out += ["", "Classical gains are constant, so dk_y/dt > 0 never holds for them; the theorem "
            "is about the fuzzy controller.", ""]
    if deviation is not None:
        d = deviation
        bound = next((c for c in checks_ or () if "bound_m" in c), None)
        target = ("not applied, " + bound["not_applied"] if bound and bound["passed"] is None
                  else "met" if d["pose_deviation_max_m"] <= ORACLE_POSE_BOUND_M else "**missed**")
        out += ["## Fixed point vs float oracle (fuzzy)", "",
                f"- pose deviation: max {d['pose_deviation_max_m'] * 1e3:.4f} mm, "
                f"RMS {d['pose_deviation_rms_m'] * 1e3:.4f} mm (target <= "
                f"{ORACLE_POSE_BOUND_M * 1e3:g} mm: {target})",
                f"- heading deviation max {d['heading_deviation_max_rad']:.3g} rad",
                f"- torque deviation: max {d['torque_deviation_max_nm']:.4g} N m, "
                f"RMS {d['torque_deviation_rms_nm']:.4g} N m",
                "- gain deviation max: " + ", ".join(f"{k} {v:.3g}" for k, v in d["gain_deviation_max"].items()),
                ""]
    if checks_:
        out += ["## Checks", "", "| check | result |", "|---|---|"]
        for c in checks_:
            what = (f"{c['value_m'] * 1e3:.4g} mm (bound {c['bound_m'] * 1e3:g} mm)" if "bound_m" in c
                    else f"fixed point {c['fixed']}; oracle {c['oracle']}"
                    + (f" (the same fault within {c['tick_tolerance']} ticks)"
                       if "tick_tolerance" in c else ""))
            verdict = ("not applied" if c["passed"] is None else "passed" if c["passed"]
                       else "**FAILED**")
            why = f"; {c['not_applied']}" if c["passed"] is None else ""
            out.append(f"| {c['check']} | {verdict}: {what}{why} |")
        out.append("")
    out += ["## Bus and timing", "", "| | fuzzy | classical |", "|---|---|---|"]
    for key, label in (("bus_load", "bus load (worst-case stuffing, 1 Mbit/s)"),
                       ("frames_per_tick", "frames per tick")):
        out.append(f"| {label} | {_num(mf.get('bus', {}).get(key))} | {_num(mc.get('bus', {}).get(key))} |")
    out.append(f"| deadline misses | {_num(mf['timing'].get('deadline_misses'))} | "
               f"{_num(mc['timing'].get('deadline_misses'))} |")
    for key, label in (("latency_p50_s", "round trip p50 [s]"), ("latency_p99_s", "round trip p99 [s]")):
        out.append(f"| {label} | {_latency(mf, key)} | {_latency(mc, key)} |")
    out += ["", "Figures: " + ", ".join((*plots.FIGURES, *(["pareto.png"] if front else []))), ""]
    return "\n".join(out)


def print_table(rows, eff, matched=None) -> str:
    w = max(len(r[0]) for r in rows)
    head = f"{'metric':<{w}}  {'fuzzy':>10}  {'classical':>10}  {'ratio':>7}"
    if matched:
        head += f"  {'matched':>10}  {'ratio':>7}"
    lines = [head + "  verdict", "-" * (len(head) + 30)]
    for label, unit, vf, vc, r, e, v, vm, rm, vvm in rows:
        line = f"{label:<{w}}  {_num(vf):>10}  {_num(vc):>10}  {_num(r):>7}"
        if matched:
            line += f"  {_num(vm):>10}  {_num(rm):>7}"
        lines.append(line + f"  {v}" + (f" / vs matched: {vvm}" if matched and vvm else ""))
    lines.append(f"effort ratio fuzzy/classical: {_num(eff)}"
                 + (f"; matched classical: gains x {_num(matched['scale'])}, effort {_num(matched['effort'])}"
                    if matched else ""))
    return "\n".join(lines)


def compare(sc, run_fn, out, *, with_oracle=True, fis_spec="specs/paper_fis.toml", progress=True,
            transient_s: float = analysis.TRANSIENT_S, with_matched=True, with_front=True,
            artifact=None, log=None, bus_note=None, engine: str = "reference") -> dict:
    """run_fn(mode) -> {"trace": ..., "metrics": ...} for "fuzzy" and "classical". The
    matched-effort classical run and the oracle are in-process (hil.run.inprocess,
    hil.studies.oracle).
    `artifact`: the table the runs use; its calibration holds the classical gains the
    matched-effort and front runs scale (needed for either). engine: hil.engine's, for the
    matched-effort and front runs."""
    if (with_matched or with_front) and artifact is None:
        raise ValueError("compare: the matched-effort and front runs need the table artifact "
                         "(its calibration holds the classical gains)")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if log is None and progress:
        log = lambda msg: print(msg, file=sys.stderr, flush=True)  # noqa: E731
    dt, lim = sc.control_period_s, sc.vehicle.torque_limit_nm
    # The oracle needs no bus and evaluates the FIS every tick (the slowest part): it runs
    # as a worker process (python -m hil.studies.oracle) while the two firmware runs go.
    from ..run import procs
    tr_o = None
    with procs.Children(stop_timeout_s=2) as children:
        if with_oracle:
            npz = out / "oracle_trace.npz"
            npz.unlink(missing_ok=True)
            worker = children.start("float oracle", [sys.executable, "-P", "-m",
                                                     "hil.studies.oracle", str(sc.path),
                                                     str(fis_spec), str(npz)],
                                    out / "oracle.out")
            if log:
                log("float oracle started in a worker process")
        runs = {"fuzzy": run_fn("fuzzy"), "classical": run_fn("classical")}
        if with_oracle:
            if log:
                log("waiting for the float oracle")
            if worker.wait() != 0:
                raise RuntimeError(f"the float oracle failed: {children.tail('float oracle')}")
            with np.load(npz) as z:
                tr_o = {k: z[k] for k in z.files}
            faults_o = [int(c) for c in tr_o.pop(oracle_mod.FAULTS_KEY, ())]
    if with_oracle and (out / "oracle.out").stat().st_size == 0:
        (out / "oracle.out").unlink()       # the worker said nothing: no empty file left
    bands = common_bands(runs["fuzzy"]["metrics"], runs["classical"]["metrics"])
    for k in runs:
        runs[k]["metrics"] = rejudge(runs[k]["trace"], runs[k]["metrics"], dt, lim, bands,
                                     transient_s=transient_s)
    deviation = None
    notes = []
    if sc.bus_fault_spec.active:
        notes.append("the scenario's bus faults (" + ", ".join(
            f"{k} {v}" for k, v in sorted(sc.bus_faults.items())) + ") act on every run of "
            "the firmware (fuzzy, classical, matched effort, the front); the float oracle has "
            "no bus")
    if tr_o is not None:
        m_o = analysis.run_metrics(tr_o, dt, lim, band_override=bands, transient_s=transient_s)
        m_o["runner"], m_o["can_bus"] = "float oracle", "no bus"
        m_o["end"] = analysis.run_end(tr_o, sc.n_ticks, dt, faults_seen=faults_o)
        runs["oracle"] = {"trace": tr_o, "metrics": m_o}
        deviation = oracle_mod.deviation(runs["fuzzy"]["trace"], tr_o)
    matched = None
    if with_matched:
        target = runs["fuzzy"]["metrics"]["effort"]["effort_int_tau2"]
        tr_c = runs["classical"]["trace"]   # same calibration: the scale-1 run
        end_f = runs["fuzzy"]["metrics"].get("end")   # a fuzzy run that ended early: its span
        n_f = len(runs["fuzzy"]["trace"]["t"]) if end_f and end_f["ended"] != "completed" else None
        known = (tr_c, metrics.effort(tr_c["tau_r"][:n_f], tr_c["tau_l"][:n_f], dt)["effort_int_tau2"])
        scale, tr_m, e_m, hist = matched_effort(sc, target, artifact, log=log, known=known,
                                                n_ticks=n_f, engine=engine)
        m_m = analysis.run_metrics(tr_m, dt, lim, band_override=bands, transient_s=transient_s)
        m_m["runner"], m_m["can_bus"] = "in-process", "direct FIFO"
        m_m["gain_scale"] = scale
        runs["classical_matched"] = {"trace": tr_m, "metrics": m_m}
        s_run = scale if scale is not None else min(
            hist, key=lambda h: abs(h[1] / target - 1))[0]
        matched = {"scale": scale, "effort": e_m, "search": hist,
                   "gains": list(classical.scaled(classical.gains_of(artifact), s_run))}
    front = None
    if with_front:   # the classical Pareto front, in process (hil.studies.compare_front)
        from .compare_front import compare_front
        front = compare_front(sc, runs, out, artifact=artifact, log=log, engine=engine)
        notes.append("pareto.png: RMS position error vs effort of classical backstepping with "
                     "every gain x s (s = 0.25 ... 4, in-process), with the fuzzy and the "
                     "matched-effort runs")
    for k, v in runs.items():            # every run says how it ended
        if "end" not in v["metrics"]:
            v["metrics"]["end"] = analysis.run_end(v["trace"], sc.n_ticks, dt)
    keys = [k for k in ("fuzzy", "classical", "classical_matched") if k in runs]
    span = span_of(runs, keys)
    table_m = {k: runs[k]["metrics"] for k in keys}
    if span["differ"]:      # the table over the common span: the same seconds for every run
        n = span["common_ticks"]
        for k in keys:
            if span["ticks"][k] != n:
                m = analysis.run_metrics(_truncated(runs[k]["trace"], n), dt, lim,
                                         band_override=bands, transient_s=transient_s)
                m["end"] = runs[k]["metrics"]["end"]
                table_m[k] = m
    rows, eff = table_rows(table_m["fuzzy"], table_m["classical"],
                           table_m["classical_matched"] if matched else None)
    checks_ = checks(deviation, runs)
    md = markdown(sc, runs, rows, eff, deviation, notes, matched, bus_note=bus_note,
                  span=span, checks_=checks_, front=front is not None)
    (out / "compare.md").write_text(md + "\n")
    summary = {
        "scenario": sc.name,
        "runs": {k: v["metrics"] for k, v in runs.items()},
        "ends": {k: v["metrics"]["end"]["summary"] for k, v in runs.items()},
        "table_span": span,
        "checks": checks_,
        "checks_passed": all(c["passed"] is not False for c in checks_),
        "ratios": {r[0]: r[4] for r in rows},
        "effort_ratio": eff,
        "common_bands": bands,
        "oracle_deviation": deviation,
        "matched_effort": matched,
        "ratios_vs_matched": {r[0]: r[8] for r in rows} if matched else None,
        "classical_front": front,
        "bus": bus_note,
    }
    (out / "metrics.json").write_text(json.dumps(clean_json(summary), indent=2, sort_keys=True,
                                                 allow_nan=False) + "\n")
    ref = sc.reference().sample(dt * 10, max(1, sc.n_ticks // 10))
    figures = plots.all_figures({k: v["trace"] for k, v in runs.items()}, out, ref)
    if front is not None:
        figures.append(out / "pareto.png")
    return {"rows": rows, "effort_ratio": eff, "summary": summary, "figures": figures,
            "table": print_table(rows, eff, matched)}
