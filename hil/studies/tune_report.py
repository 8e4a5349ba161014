"""What `hil tune` writes from its study: DIR/best.toml, trials.csv, front.png, summary.md,
and the checks of the best spec (a real effort-matched classical run per tuned case, and
the held-out scenarios)."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from . import tune


def pareto(points: list[tuple[float, float, int]]) -> list[tuple[float, float, int]]:
    """The non-dominated (effort, error, trial) points, in effort order."""
    out, best = [], math.inf
    for e, r, n in sorted(points):
        if r < best:
            out.append((e, r, n))
            best = r
    return out


def mean_front(fronts: list[list[dict]], scales) -> list[tuple[float, float, float]]:
    """(scale, mean effort, mean rms_pos) over the cases, at the scales good in every case."""
    out = []
    for j, s in enumerate(scales):
        pts = [f[j] for f in fronts]
        if all(not p.get("error") for p in pts):
            out.append((s, float(np.mean([p["effort"] for p in pts])),
                        float(np.mean([p["rms_pos"] for p in pts]))))
    return out


def front_png(rows: list[dict], fronts, scales, best, path: Path, title: str) -> None:
    """Left: the whole classical front with the fuzzy trials; right: the same, zoomed onto
    the trials' effort range (where the verdict is read)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..report import plots
    fig, axes = plt.subplots(1, 2, figsize=(13, 5))
    cl = mean_front(fronts, scales)
    ok = [r for r in rows if r["state"] == tune.STATE_COMPLETE]
    pf = pareto([(r["effort_mean"], r["rms_pos_mean"], r["trial"]) for r in ok])
    base = [r for r in ok if r["trial"] == 0]
    b = [r for r in ok if best is not None and r["trial"] == best.number]
    zoom = None
    for k, ax in enumerate(axes):
        ax.plot([c[1] for c in cl], [c[2] for c in cl], "-o", color="tab:blue",
                label="classical, gains x s")
        for s, e, r in cl:
            ax.annotate(f"s={s:.3g}", (e, r), textcoords="offset points", xytext=(4, 4),
                        fontsize=7, color="tab:blue", clip_on=True)
        ax.scatter([r["effort_mean"] for r in ok], [r["rms_pos_mean"] for r in ok], s=10,
                   color="0.6", label=f"fuzzy trials ({len(ok)})")
        ax.plot([p[0] for p in pf], [p[1] for p in pf], "-", color="tab:red",
                label="tuned fuzzy front")
        if base:
            ax.scatter([base[0]["effort_mean"]], [base[0]["rms_pos_mean"]], marker="s",
                       color="k", zorder=5, label="base spec (trial 0)")
        if b:
            ax.scatter([b[0]["effort_mean"]], [b[0]["rms_pos_mean"]], marker="*", s=120,
                       color="tab:red", zorder=6, label=f"best (trial {best.number})")
        if k == 1 and ok:
            e = [r["effort_mean"] for r in ok]
            lo, hi = min(e) / 1.25, max(e) * 1.25
            ys = [r["rms_pos_mean"] for r in ok] + [c[2] for c in cl if lo <= c[1] <= hi]
            ax.set_xlim(lo, hi)
            zoom = (lo, hi)
            pad = 0.1 * (max(ys) - min(ys) or max(ys))
            ax.set_ylim(min(ys) - pad, max(ys) + pad)
            ax.set_title("zoomed onto the trials' effort range", fontsize=9)
        else:
            ax.set_title(title, fontsize=9)
        plots.readable_log_x(ax, zoom if k == 1 else None)
        if k == 1 and zoom is not None:
            ax.set_xlim(*zoom)
        ax.set_xlabel("control effort  int (tau_r^2 + tau_l^2) dt, mean over the cases  [N^2 m^2 s]")
        ax.set_ylabel("RMS position error over the run, mean over the cases  [m]")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100, metadata={"Software": None})
    plt.close(fig)


def front_verdict(rows, fronts, scales) -> list[dict]:
    """Each tuned-front point against the mean classical front at its mean effort."""
    cl = mean_front(fronts, scales)
    if len(cl) < 2:
        return []
    e = np.log([c[1] for c in cl])
    r = np.log([c[2] for c in cl])
    ok = [x for x in rows if x["state"] == tune.STATE_COMPLETE]
    out = []
    for eff, rms, n in pareto([(x["effort_mean"], x["rms_pos_mean"], x["trial"]) for x in ok]):
        inside = e[0] <= math.log(eff) <= e[-1]
        c = float(np.exp(np.interp(math.log(eff), e, r)))
        out.append({"trial": n, "effort": eff, "rms_pos": rms, "classical": c, "ratio": rms / c,
                    "inside": bool(inside)})
    return out


def matched_check(settings, refs, text: str, scales, log=None, own_k0: bool = False) -> list[dict]:
    """Fuzzy (spec `text`) against a real effort-matched classical run on each case
    (hil.run.classical.match_effort, the integer firmware at every step). The classical gains
    are scaled from the spec's [classical] (the paper's), or with own_k0 from the fuzzy
    system's own gains at e = 0, K(0): a classical controller with the tuned proportions
    between k_x, k_y, k_theta, k_d, so a win is the scheduling's and not the proportions'."""
    from ..run.classical import MatchError, gains_of, match_effort, scaled
    spec = tune.load_text(text)
    art = tune.build_artifact(spec, settings.kind, settings.vehicle)
    base = tuple(g / 65536 for g in art.gains(0, 0, 0)) if own_k0 else gains_of(art)
    out = []
    for ref in refs:
        if log:
            log(f"matched-effort check: {ref.label}")
        row = {"case": ref.label, "base_gains": list(base)}
        try:
            f = tune.run_case(settings, ref, art)
            row.update(fuzzy_rms=f["rms_pos_total"], fuzzy_rms_theta=f["tracking.e_theta.rms_total"],
                       fuzzy_effort=f["effort.effort_int_tau2"], fuzzy_fault=tune.run_failure(f))
            if row["fuzzy_fault"]:
                raise MatchError(f"fuzzy run failed: {row['fuzzy_fault']}")

            def effort_at(s):
                m = tune.run_case(settings, ref, art, scaled(base, s))
                return (math.inf if tune.run_failure(m) else m["effort.effort_int_tau2"]), m

            s, e, m, n = match_effort(effort_at, row["fuzzy_effort"], min(scales), max(scales))
            row.update(scale=s, classical_rms=m["rms_pos_total"],
                       classical_rms_theta=m["tracking.e_theta.rms_total"],
                       classical_effort=e, effort_ratio=e / row["fuzzy_effort"],
                       ratio=row["fuzzy_rms"] / m["rms_pos_total"],
                       ratio_theta=(row["fuzzy_rms_theta"] / m["tracking.e_theta.rms_total"]
                                    if m["tracking.e_theta.rms_total"] > 0 else math.nan),
                       runs=n, error="")
        except Exception as exc:               # noqa: BLE001 - reported as the row's error
            row["error"] = " ".join(f"{type(exc).__name__}: {exc}".split())[:300]
        out.append(row)
    return out


def _fmt(v, spec=".4g") -> str:
    return "" if v is None or v == "" else format(v, spec)


def _check_table(rows: list[dict], title: str) -> list[str]:
    lines = [f"| {title} | fuzzy effort | fuzzy RMS pos [mm] | fuzzy RMS e_theta [mrad] | classical scale "
             "| classical effort / fuzzy | classical RMS pos [mm] | classical RMS e_theta [mrad] "
             "| RMS pos ratio fuzzy/classical | RMS e_theta ratio |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if r.get("error"):
            lines.append(f"| {r['case']} | {_fmt(r.get('fuzzy_effort', ''))} | "
                         f"{_fmt(r.get('fuzzy_rms', '') and r['fuzzy_rms'] * 1e3)} | | | | | | "
                         f"not matched: {r['error']} | |")
        else:
            lines.append(f"| {r['case']} | {r['fuzzy_effort']:.4g} | {r['fuzzy_rms'] * 1e3:.3f} | "
                         f"{r['fuzzy_rms_theta'] * 1e3:.2f} | {r['scale']:.3g} | {r['effort_ratio']:.3f} | "
                         f"{r['classical_rms'] * 1e3:.3f} | {r['classical_rms_theta'] * 1e3:.2f} | "
                         f"**{r['ratio']:.3f}** | **{r['ratio_theta']:.3f}** |")
    g = check_means(rows)
    if g:
        lines.append(f"| geometric mean ({g['n']} cases) | {g['fuzzy_effort']:.4g} | | | | "
                     f"{g['effort_ratio']:.3f} | | | **{g['ratio']:.4f}** | **{g['ratio_theta']:.4f}** |")
    return lines


def check_means(rows: list[dict]) -> dict | None:
    """Geometric means of a check's matched rows (None without one): pos and heading ratio,
    their geometric mean (the pos+heading objective), the effort ratio, the fuzzy effort."""
    ok = [r for r in rows if not r.get("error")]
    if not ok:
        return None

    def g(k):                      # over the rows where it is a number (no heading error: nan)
        v = [r[k] for r in ok if r[k] > 0 and math.isfinite(r[k])]
        return float(np.exp(np.mean(np.log(v)))) if v else math.nan
    return {"n": len(ok), "ratio": g("ratio"), "ratio_theta": g("ratio_theta"),
            "both": math.sqrt(g("ratio") * g("ratio_theta")), "effort_ratio": g("effort_ratio"),
            "fuzzy_effort": g("fuzzy_effort"), "below_1": sum(r["ratio"] < 1 for r in ok),
            "theta_below_1": sum(r["ratio_theta"] < 1 for r in ok)}


def summary_md(search, rows, fronts, best, checks: dict, heldout: dict | None, path: Path) -> None:
    ok = [r for r in rows if r["state"] == tune.STATE_COMPLETE]
    failed = [r for r in rows if r["state"] == tune.STATE_FAILED]
    base = next((r for r in ok if r["trial"] == 0), None)
    rec = search.settings_record()
    L = ["# hil tune: summary", "",
         f"Cases: {', '.join(rec['cases'])} (duration {str(rec['duration_s']) + ' s' if rec['duration_s'] else 'as in the scenario'}); "
         f"table kind {rec['kind']}; seed {rec['seed']}; free variables {', '.join(rec['free'])} "
         f"({sum(len(v.param_names()) for v in search.space)} parameters, gap factors within "
         f"1/{search.spread:g}..{search.spread:g}); rules fixed.",
         f"Trials: {len(rows)} ({len(ok)} complete, {len(failed)} failed); sampler {search.sampler}.", "",
         "Objective (minimised): geometric mean over the cases of "
         + ("RMS position error of the fuzzy run / that of classical at the same effort"
            if search.objective == "pos" else
            "the geometric mean of two ratios, RMS position error and RMS heading error of the "
            "fuzzy run / those of classical at the same effort")
         + " (the classical front of each case, interpolated in log-log). Below 1 = fuzzy beats "
         "classical at matched effort.", ""]
    if best is None:
        L += ["No trial completed: no verdict."]
        path.write_text("\n".join(L) + "\n")
        return
    bres = best.user_attrs["result"]
    L += ["## Verdict", ""]
    if base is not None:
        L.append(f"- Base spec (trial 0): objective {base['value']:.4f}.")
    L.append(f"- Best (trial {best.number}, best.toml): objective {best.value:.4f}"
             + ("" if bres.get("in_front_range") else " (its effort lies outside the classical "
                "front in some case: the ratio there is against the front's end)") + ".")
    g = check_means(checks.get("tuned", []))
    if g:
        L.append(f"- Checked against real effort-matched classical runs on the tuned cases: "
                 f"geometric mean ratio RMS pos {g['ratio']:.4f} ({g['below_1']} of {g['n']} cases "
                 f"below 1), RMS e_theta {g['ratio_theta']:.4f} ({g['theta_below_1']} below 1), "
                 f"effort ratio classical/fuzzy {g['effort_ratio']:.3f}.")
        L.append("  (the search's ratios come from the classical front interpolated at the fuzzy "
                 "run's effort; the check matches effort within 1 %: a ratio within about 1 % of "
                 "1 is a tie either way)")
    g = check_means(checks.get("tuned_k0", []))
    if g:
        k0 = [c for c in checks["tuned_k0"] if not c.get("error")]
        kk = ", ".join(f"{x:.3g}" for x in k0[0]["base_gains"])
        L.append(f"- Against classical with the best spec's own gains at e = 0 (K(0) = [{kk}], "
                 f"k_x, k_y, k_theta, k_d) scaled to the same effort: geometric mean ratio RMS pos "
                 f"{g['ratio']:.4f} ({g['below_1']} of {g['n']} cases below 1), RMS e_theta "
                 f"{g['ratio_theta']:.4f} ({g['theta_below_1']} below 1). Below 1 here "
                 "is a win of the scheduling itself; above 1 means the gain proportions the "
                 "search found, held fixed, do as well or better.")
    fv = front_verdict(rows, fronts, search.scales)
    below = [p for p in fv if p["ratio"] < 1 and p["inside"]]
    if below:
        lo = min(below, key=lambda p: p["ratio"])
        L.append(f"- The tuned fuzzy front (mean over cases) lies below the classical front at "
                 f"{len(below)} of its {len(fv)} points, effort {min(p['effort'] for p in below):.4g}.."
                 f"{max(p['effort'] for p in below):.4g}; most at trial {lo['trial']}: "
                 f"{(1 - lo['ratio']) * 100:.1f} % less error than classical at that effort.")
    else:
        L.append("- The tuned fuzzy front (mean over cases) lies nowhere below the classical front "
                 "within the classical front's effort range"
                 + (f" (closest: ratio {min(p['ratio'] for p in fv):.4f})" if fv else "") + ".")
    L += ["", "## The best trial, per case (interpolated front)", "",
          "| case | fuzzy effort | fuzzy RMS pos [mm] | classical RMS pos at that effort [mm] | pos ratio "
          "| fuzzy RMS e_theta [mrad] | classical RMS e_theta at that effort [mrad] | e_theta ratio "
          "| case's objective |", "|---|---|---|---|---|---|---|---|---|"]
    for ref, c in zip(search.settings.cases, bres["cases"]):
        th = (f"{c['rms_theta'] * 1e3:.2f} | {c['classical_rms_theta'] * 1e3:.2f} | {c['ratio_theta']:.4f}"
              if "ratio_theta" in c else " | | ")
        L.append(f"| {ref.label} | {c['effort']:.4g} | {c['rms_pos'] * 1e3:.3f} | "
                 f"{c['classical_rms_pos'] * 1e3:.3f} | {c.get('ratio_pos', c['ratio']):.4f} | {th} | "
                 f"{c['ratio']:.4f} |")
    if checks.get("tuned"):
        L += ["", "## Check: the best spec against real effort-matched classical runs", "",
              "Each classical run found by hil.run.classical.match_effort (within 1 % of "
              "the fuzzy run's effort), every run the integer firmware against the plant.", ""]
        L += _check_table(checks["tuned"], "case")
    if checks.get("tuned_k0"):
        L += ["", "## Check: classical with the best spec's K(0) proportions, matched effort", ""]
        L += _check_table(checks["tuned_k0"], "case")
    for key, title in (("holdout", "Held-out scenarios (not tuned on)"),
                       ("fresh", "Fresh cases of the tuning scenarios (seeds not tuned on)")):
        h = (heldout or {}).get(key)
        if not h:
            continue
        L += ["", f"## {title}", "",
              f"{h['what']}. Duration: {str(h['duration_s']) + ' s' if h['duration_s'] else 'as in each scenario'}. The best spec "
              "against classical along the paper's gains and along its own K(0), then the base "
              "spec against classical along the paper's gains.", ""]
        for k, t in (("best", "best spec"), ("best_k0", "best spec vs its K(0)"), ("base", "base spec")):
            if h.get(k):
                L += _check_table(h[k], t) + [""]
    L += ["", "## Failed trials", ""]
    if failed:
        for r in failed[:20]:
            L.append(f"- trial {r['trial']}: {r['error']}")
        if len(failed) > 20:
            L.append(f"- ... and {len(failed) - 20} more (trials.csv)")
    else:
        L.append("None.")
    path.write_text("\n".join(L) + "\n")


def case_file_name(label: str) -> str:
    return label.replace("#", "-") + ".toml"


def write_cases(settings, refs, dest: Path) -> None:
    """Each case as a scenario file (DIR/cases/<scenario>-<case>.toml): `hil run` or
    `hil compare --scenario` of it reruns the case over a CAN bus."""
    from .sweep_cases import write_case_scenario
    dest.mkdir(exist_ok=True)
    for ref in refs:
        write_case_scenario(ref.scenario_path, ref.case, dest / case_file_name(ref.label), settings.duration_s)


def k0_spec(spec, settings):
    """spec with [classical] = its own gains at e = 0 (the table's, Q16): built into a table,
    its classical mode (and `hil compare`'s classical and matched-effort runs) is classical
    backstepping along K(0); the fuzzy tables are the same."""
    import dataclasses
    art = tune.build_artifact(spec, settings.kind, settings.vehicle)
    k0 = dict(zip(("kx", "ky", "kth", "kd"), (g / 65536 for g in art.gains(0, 0, 0))))
    return dataclasses.replace(spec, classical={**spec.classical, **k0})


def write_outputs(search, study, checks=None, heldout=None, log=None) -> dict:
    import json
    out = search.out
    rows = tune.trial_rows(study, search)
    tune.write_trials_csv(rows, out / "trials.csv")
    fronts = json.loads((out / "classical.json").read_text())["fronts"]
    best = tune.best_trial(study)
    if best is not None:
        spec = tune.spec_of_trial(search, best)
        (out / "best.toml").write_text(tune.spec_text(spec))
        (out / "best_k0.toml").write_text(tune.spec_text(k0_spec(spec, search.settings)))
    write_cases(search.settings, search.settings.cases, out / "cases")
    fresh = (heldout or {}).get("fresh")
    if fresh:
        write_cases(search.settings, fresh["refs"], out / "cases")
    held = {k: {kk: vv for kk, vv in h.items() if kk != "refs"} for k, h in (heldout or {}).items()}
    (out / "checks.json").write_text(json.dumps({"tuned": checks or {}, "heldout": held},
                                                indent=1, default=float) + "\n")
    front_png(rows, fronts, search.scales, best, out / "front.png",
              f"hil tune: {_count(len(rows), 'trial')} over "
              f"{_count(len(search.settings.cases), 'case')}")
    summary_md(search, rows, fronts, best, checks or {}, heldout, out / "summary.md")
    return {"rows": rows, "best": best}


def _count(n: int, noun: str) -> str:
    return f"{n} {noun}{'' if n == 1 else 's'}"
