"""The sweep's report from its rows (hil.studies.sweep_rows.read_rows of DIR/runs.csv):
summary.md with the fuzzy/classical ratios, pareto.png (tracking error vs effort) and
roa.png (which starting errors converge). Works on a partial runs.csv too (an interrupted
sweep)."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

# (column, label) of the ratios summary.md reports. For every one of them lower is better.
RATIO_METRICS = (
    ("tracking.e_x.peak", "peak |e_x|"),
    ("tracking.e_y.peak", "peak |e_y|"),
    ("tracking.e_theta.peak", "peak |e_theta|"),
    ("tracking.e_x.delay_time", "delay time e_x"),
    ("tracking.e_y.delay_time", "delay time e_y"),
    ("tracking.e_x.settling_time", "settling time e_x"),
    ("tracking.e_y.settling_time", "settling time e_y"),
    ("tracking.e_x.rms_after_settling", "RMS e_x after settling"),
    ("tracking.e_y.rms_after_settling", "RMS e_y after settling"),
    ("rms_pos_total", "RMS position error, whole run"),
    ("tracking.e_theta.rms_total", "RMS e_theta, whole run"),
    ("effort.effort_int_tau2", "control effort int tau^2 dt"),
    ("effort.peak_torque", "peak torque"),
    ("effort.saturation_time_s", "time in torque saturation"),
)

PARETO_METRIC = "rms_pos_total"
EFFORT = "effort.effort_int_tau2"


def faulted_run(r) -> bool:
    return bool(r.get("fw_fault"))


def _ok(rows, role):
    """Rows of a role that ran to an end: no harness error, no firmware fault."""
    return [r for r in rows if r["role"] == role and not r.get("error") and not faulted_run(r)]


def by_case(rows, role, scale=None) -> dict[int, dict]:
    out = {}
    for r in _ok(rows, role):
        if scale is not None and (r.get("scale") is None or abs(r["scale"] - scale) > 1e-12):
            continue
        out[r["case"]] = r
    return out


def ratio_stats(fuzzy: dict[int, dict], classical: dict[int, dict], column: str) -> dict:
    """Over the cases both controllers ran: the fuzzy/classical ratio's median and 5/95 %
    (cases where the classical value is 0 or either is missing are left out of the ratio),
    and the shares of cases in which fuzzy is strictly lower (better) and strictly higher;
    the rest are ties."""
    ratios, wins, losses, n = [], 0, 0, 0
    for c in sorted(set(fuzzy) & set(classical)):
        f, k = fuzzy[c].get(column), classical[c].get(column)
        if f is None or k is None or not (math.isfinite(f) and math.isfinite(k)):
            continue
        n += 1
        wins += f < k
        losses += f > k
        if k > 0:
            ratios.append(f / k)
    if not ratios:
        return {"n": n, "median": None, "p5": None, "p95": None,
                "fuzzy_wins": wins / n if n else None, "classical_wins": losses / n if n else None}
    a = np.asarray(ratios)
    return {"n": n, "median": float(np.median(a)), "p5": float(np.percentile(a, 5)),
            "p95": float(np.percentile(a, 95)), "fuzzy_wins": wins / n,
            "classical_wins": losses / n}


def _f(v, fmt="{:.4g}"):
    return "n/a" if v is None else fmt.format(v)


def _cell(text: str) -> str:
    """A markdown table cell: a '|' in it (|e_x|) would end the cell."""
    return str(text).replace("|", "\\|")


def _ratio_table(fuzzy, classical) -> list[str]:
    lines = ["| metric | cases | median fuzzy/classical | 5 % | 95 % | fuzzy better | classical better |",
             "|---|---:|---:|---:|---:|---:|---:|"]
    for col, label in RATIO_METRICS:
        label = _cell(label)
        s = ratio_stats(fuzzy, classical, col)
        if s["median"] is None and s["n"] and not s["fuzzy_wins"] and not s["classical_wins"]:
            lines.append(f"| {label} | {s['n']} | tie: both 0 in every case | | | 0% | 0% |")
            continue
        lines.append(f"| {label} | {s['n']} | {_f(s['median'])} | {_f(s['p5'])} | "
                     f"{_f(s['p95'])} | {_f(s['fuzzy_wins'], '{:.0%}')} | "
                     f"{_f(s['classical_wins'], '{:.0%}')} |")
    return lines


def _gains_text(gains) -> str:
    """The scale-1 classical gains (the table's [classical]) as the summary states them."""
    if not gains:
        return "Kc * s, Kd * s"
    kx, ky, kth, kd = gains
    return f"Kc = [{kx:g} {ky:g} {kth:g}] * s, Kd = {kd:g} * s"


def summary_lines(rows, meta: dict, complete: bool) -> list[str]:
    fz = by_case(rows, "fuzzy")
    paper = by_case(rows, "paper")
    matched = by_case(rows, "matched")
    cases = sorted({r["case"] for r in rows})
    errors = [r for r in rows if r.get("error")]
    ran = {r["role"] for r in rows}          # the summary speaks of what ran, nothing else
    classical = ["at s = 1 (paper)" if "paper" in ran else None,
                 f"on the front s = {meta.get('scales', '?')}" if "front" in ran else None,
                 f"at the effort-matched s (|effort / fuzzy effort - 1| <= "
                 f"{meta.get('match_tol', 0.01):.1%})" if "matched" in ran else None]
    classical = [c for c in classical if c]
    lines = [f"# Sweep: {meta.get('scenario', '?')}", ""]
    if not complete:
        lines += ["**Interrupted: this summary covers only the runs that finished.**", ""]
    lines += [
        f"- cases: {len(cases)}, runs: {len(rows)}, failed runs: {len(errors)}",
        f"- controllers: fuzzy (tables {meta.get('table', '?')})"
        + (f"; classical {_gains_text(meta.get('classical'))}, {', '.join(classical[:-1])}"
           f"{' and ' if len(classical) > 1 else ''}{classical[-1]}" if classical
           else "; no classical runs"),
        f"- varied: {meta.get('vary') or _unvaried(meta)}; "
        f"seed {meta.get('seed', '?')}",
        f"- torque limit {meta.get('torque_limit_nm', '?')} N*m per wheel (active in every run)",
        "- ratios are fuzzy / classical per case (< 1: fuzzy lower, i.e. better for every row "
        "below; for effort, lower means cheaper). Settling times use the fuzzy run's band for "
        "both controllers of a case. A case where either run failed or the firmware faulted "
        "is left out of that comparison (see the faults table below).",
    ]
    if "paper" in ran:
        lines += ["", "## Fuzzy vs the paper's classical gains (s = 1)", ""]
        lines += _ratio_table(fz, paper)
    if "matched" in ran:
        lines += ["", "## Fuzzy vs classical at matched effort", ""]
        lines += _ratio_table(fz, matched)
        lines += ["", f"(Effort is matched to within {meta.get('match_tol', 0.01):.1%}: its row "
                  "shows only the matching residual, not a difference between the controllers.)"]
        ms = [r["scale"] for r in matched.values()]
        lines += [""]
        if ms:
            a = np.asarray(ms)
            lines.append(f"Effort-matched scale s: median {np.median(a):.3g}, 5 % "
                         f"{np.percentile(a, 5):.3g}, 95 % {np.percentile(a, 95):.3g} "
                         f"({len(ms)} of {len(fz)} fuzzy cases matched).")
        else:
            lines.append("No case was effort-matched.")
    lines += ["", "## Convergence and firmware faults", "",
              "Converged: the run went its full length without a firmware fault and its final "
              "|e_x|, |e_y|, |e_theta| (max over the last 10 %) are within the thresholds. A "
              "firmware fault (the node's safe state, e.g. OVERFLOW of its int32 arithmetic) "
              "ends the run at that tick.", "",
              "| controller | converged | firmware faulted | runs |", "|---|---:|---:|---:|"]
    for role, label in (("fuzzy", "fuzzy"), ("paper", "classical s = 1"),
                        ("front", "classical on the front (all scales)"),
                        ("matched", "classical, matched effort")):
        rs = [r for r in rows if r["role"] == role]
        if not rs:
            continue
        conv = sum(1 for r in rs if not r.get("error") and r.get("converged") == 1)
        faulted = [r for r in rs if faulted_run(r)]
        lines.append(f"| {label} | {conv} | {len(faulted)} | {len(rs)} |")
    front_faults = sorted({r["scale"] for r in rows if r["role"] == "front" and faulted_run(r)})
    if front_faults:
        lines += ["", "The firmware faulted on the front at s = "
                  + ", ".join(f"{s:.3g}" for s in front_faults)
                  + " (in some cases); those runs are left out of the front's median in "
                  "pareto.png and effort matching never picks a faulted run."]
    if errors:
        lines += ["", "## Failed runs", ""]
        for r in errors[:20]:
            at = "" if r.get("scale") is None else f" s={r['scale']:.4g}"
            lines.append(f"- case {r['case']} {r['role']}{at}: {r['error']}")
        if len(errors) > 20:
            lines.append(f"- ... and {len(errors) - 20} more (see runs.csv, column error)")
    return lines


def _figure():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def pareto_plot(rows, path, metric: str = PARETO_METRIC, meta: dict | None = None) -> None:
    """Tracking error vs effort. Left, absolute: every classical front run (faint), the
    front's median per scale (line), the fuzzy cloud, the paper and the matched runs.
    Right, per case relative to that case's paper-gain run (s = 1), which takes out what
    the cases' noise and mismatch do to both controllers alike: a fuzzy point above the
    classical line is worse than classical at the same effort."""
    plt = _figure()
    fig, (ax, axr) = plt.subplots(1, 2, figsize=(13, 5))
    front = [r for r in _ok(rows, "front") if r.get(metric) is not None]
    paper = {r["case"]: r for r in _ok(rows, "paper") if r.get(metric)}
    if front:
        ax.scatter([r[EFFORT] for r in front], [r[metric] for r in front],
                   s=8, color="tab:blue", alpha=0.25, label="classical runs on the front")
        scales = sorted({r["scale"] for r in front})
        med = [(np.median([r[EFFORT] for r in front if r["scale"] == s]),
                np.median([r[metric] for r in front if r["scale"] == s]), s) for s in scales]
        ax.plot([m[0] for m in med], [m[1] for m in med], "-o", color="tab:blue",
                label="classical front (median over cases)")
        for x, y, s in med:
            ax.annotate(f"s={s:.3g}", (x, y), textcoords="offset points", xytext=(4, 4),
                        fontsize=7, color="tab:blue")
        rel = [(s, [(r[EFFORT] / paper[r["case"]][EFFORT], r[metric] / paper[r["case"]][metric])
                    for r in front if r["scale"] == s and r["case"] in paper
                    and paper[r["case"]][EFFORT] > 0]) for s in scales]
        rel = [(s, pts) for s, pts in rel if pts]
        if rel:
            for s, pts in rel:
                axr.scatter([p[0] for p in pts], [p[1] for p in pts], s=8, color="tab:blue",
                            alpha=0.25)
            mx = [np.median([p[0] for p in pts]) for _, pts in rel]
            my = [np.median([p[1] for p in pts]) for _, pts in rel]
            axr.plot(mx, my, "-o", color="tab:blue", label="classical front (median)")
            for x, y, (s, _) in zip(mx, my, rel):
                axr.annotate(f"s={s:.3g}", (x, y), textcoords="offset points", xytext=(4, 4),
                             fontsize=7, color="tab:blue")
    for role, style, label in (("fuzzy", dict(color="tab:red", s=18, marker="o"), "fuzzy"),
                               ("matched", dict(color="tab:green", s=18, marker="^"),
                                "classical, matched effort"),
                               ("paper", dict(color="black", s=70, marker="*", zorder=5),
                                "classical s = 1 (paper)")):
        rs = [r for r in _ok(rows, role) if r.get(metric) is not None]
        if rs:
            ax.scatter([r[EFFORT] for r in rs], [r[metric] for r in rs], label=label, **style)
            rr = [r for r in rs if r["case"] in paper and paper[r["case"]][EFFORT] > 0]
            if rr:
                axr.scatter([r[EFFORT] / paper[r["case"]][EFFORT] for r in rr],
                            [r[metric] / paper[r["case"]][metric] for r in rr], label=label,
                            **style)
    bad = [r for r in rows if r["role"] == "front" and faulted_run(r) and r.get(metric) is not None]
    if bad:
        ax.scatter([max(r[EFFORT], 1e-9) for r in bad], [r[metric] for r in bad], s=14,
                   marker="x", color="grey", label="classical, firmware faulted (left out)")
    from ..report.plots import readable_log_x
    for a in (ax, axr):
        readable_log_x(a)
        a.grid(True, which="both", alpha=0.3)
        if a.get_legend_handles_labels()[0]:
            a.legend(fontsize=8)
    ax.set_xlabel("control effort  int (tau_r^2 + tau_l^2) dt  [N^2 m^2 s]")
    ax.set_ylabel("RMS position error over the run  [m]" if metric == PARETO_METRIC else metric)
    ax.set_title(f"Error vs effort: {(meta or {}).get('scenario', '')}")
    axr.set_xlabel("effort / the case's classical s = 1 effort")
    axr.set_ylabel("error / the case's classical s = 1 error")
    axr.set_title("Per case, relative to the paper's classical gains")
    fig.tight_layout()
    fig.savefig(path, dpi=100, metadata={"Software": None})
    plt.close(fig)


def roa_plot(rows, path, meta: dict | None = None) -> None:
    """Which starting errors (e_y(0), e_theta(0)) converge, per controller that ran."""
    plt = _figure()
    meta = meta or {}
    panels = [(role, title) for role, title in
              (("fuzzy", "fuzzy"), ("paper", "classical s = 1"),
               ("matched", "classical, matched effort")) if any(r["role"] == role for r in rows)]
    panels = panels or [("fuzzy", "fuzzy")]
    fig, axes = plt.subplots(1, len(panels), figsize=(4.5 * len(panels) + 1, 4.5),
                             sharex=True, sharey=True, squeeze=False)
    axes = axes[0]
    have = [r for r in rows if r.get("start.e_y") is not None or r.get("start.e_theta") is not None]
    groups = (("converged", lambda r: not r.get("error") and r.get("converged") == 1,
               dict(color="tab:green", marker="o")),
              ("ran, did not converge", lambda r: not r.get("error") and not faulted_run(r)
               and r.get("converged") != 1, dict(color="tab:red", marker="x")),
              ("firmware fault (safe state)", lambda r: not r.get("error") and faulted_run(r),
               dict(color="tab:orange", marker="^")),
              ("run failed", lambda r: bool(r.get("error")), dict(color="black", marker="s")))
    for ax, (role, title) in zip(axes, panels):
        rs = [r for r in have if r["role"] == role]
        for label, pick, style in groups:
            sel = [r for r in rs if pick(r)]
            if sel:
                ax.scatter([r.get("start.e_y") or 0.0 for r in sel],
                           [r.get("start.e_theta") or 0.0 for r in sel], s=16,
                           label=f"{label} ({len(sel)})", **style)
        ax.set_title(title)
        ax.set_xlabel("e_y(0) [m]")
        ax.grid(True, alpha=0.3)
        if rs:
            ax.legend(fontsize=7)
    axes[0].set_ylabel("e_theta(0) [rad]")
    if not have:        # in each panel: a line across the figure runs over the panels' edges
        for ax in axes:
            ax.text(0.5, 0.5, "no starting-error variation\nin this sweep (use --vary\n"
                    "start.e_y=A:B,start.e_theta=A:B)", ha="center", va="center",
                    fontsize=8, transform=ax.transAxes)
    fig.suptitle(f"Convergence map: {meta.get('scenario', '')}, torque limit "
                 f"{meta.get('torque_limit_nm', '?')} N*m active")
    fig.tight_layout()
    fig.savefig(path, dpi=100, metadata={"Software": None})
    plt.close(fig)


def write_report(out_dir, rows, complete: bool = True, meta: dict | None = None) -> None:
    out = Path(out_dir)
    meta = meta or {}
    (out / "summary.md").write_text("\n".join(summary_lines(rows, meta, complete)) + "\n")
    pareto_plot(rows, out / "pareto.png", meta=meta)
    roa_plot(rows, out / "roa.png", meta=meta)


def _unvaried(meta: dict) -> str:
    if meta.get("same_cases"):
        return "nothing, and the pose sensor has no noise: **every case is the same run**"
    return "nothing (cases differ only in the pose-noise seed)"
