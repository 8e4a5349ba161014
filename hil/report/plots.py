"""The paper's figures (6-10) and two of ours (gains, Lyapunov) from merged traces.

Each function takes `runs`, an ordered mapping label -> trace (hil.report.trace.merge output), and
writes one PNG. The Agg backend and fixed sizes/DPI keep the files reproducible."""
from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

_DPI = 110
_STYLE = {"fuzzy": dict(color="tab:blue"), "classical": dict(color="tab:red", linestyle="--"),
          "oracle": dict(color="tab:green", linestyle=":"),
          "classical_matched": dict(color="tab:orange", linestyle="-.")}
_META = {"Software": None}  # no matplotlib version in the PNG: same figure, same bytes


def _style(label):
    return _STYLE.get(label, {})


def _save(fig, path):
    fig.tight_layout()
    fig.savefig(path, dpi=_DPI, metadata=_META)
    plt.close(fig)


def _first(runs):
    return next(iter(runs.values()))


def fig6_reference(runs, path, reference_sample=None):
    """Fig. 6: the reference trajectory in the plane, and v_r, omega_r against time."""
    tr = _first(runs)
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
    a.plot(tr["xr"], tr["yr"], color="k")
    a.plot(tr["xr"][0], tr["yr"][0], "go", label="start")
    a.set_xlabel("x_r [m]"); a.set_ylabel("y_r [m]"); a.axis("equal"); a.grid(True)
    a.set_title("reference trajectory"); a.legend()
    if reference_sample is not None:
        b.plot(reference_sample["t"], reference_sample["v"], label="v_r [m/s]")
        b.plot(reference_sample["t"], reference_sample["omega"], label="omega_r [rad/s]")
    b.set_xlabel("t [s]"); b.grid(True); b.legend(); b.set_title("reference velocities")
    _save(fig, path)


def fig7_noise(runs, path):
    """Fig. 7: the disturbance in world X (slip velocity and/or displacement)."""
    tr = _first(runs)
    fig, a = plt.subplots(figsize=(8, 3.5))
    a.plot(tr["t"], tr["slip_vx"], label="slip velocity in X [m/s]")
    a.plot(tr["t"], tr["disp_x"], label="displacement in X [m]")
    a.set_xlabel("t [s]"); a.grid(True); a.legend(); a.set_title("noise in X")
    _save(fig, path)


def _error_fig(runs, path, key, label):
    fig, a = plt.subplots(figsize=(8, 3.5))
    for name, tr in runs.items():
        a.plot(tr["t"], tr[key], label=name, **_style(name))
    a.set_xlabel("t [s]"); a.set_ylabel(label); a.grid(True); a.legend()
    _save(fig, path)


def fig8_ex(runs, path):
    _error_fig(runs, path, "ex", "e_x [m]")


def fig9_ey(runs, path):
    _error_fig(runs, path, "ey", "e_y [m]")


def fig10_trajectories(runs, path):
    fig, a = plt.subplots(figsize=(6.5, 6))
    tr = _first(runs)
    a.plot(tr["xr"], tr["yr"], color="k", linewidth=2.5, alpha=0.35, label="reference")
    for name, tr in runs.items():
        a.plot(tr["x"], tr["y"], label=name, **_style(name))
    a.set_xlabel("x [m]"); a.set_ylabel("y [m]"); a.axis("equal"); a.grid(True); a.legend()
    a.set_title("actual trajectories")
    _save(fig, path)


def gains(runs, path):
    fig, axes = plt.subplots(4, 1, figsize=(8, 8), sharex=True)
    for ax, key in zip(axes, ("kx", "ky", "kth", "kd")):
        for name, tr in runs.items():
            ax.plot(tr["t"], tr[key], label=name, **_style(name))
        ax.set_ylabel(key); ax.grid(True)
    axes[0].legend(); axes[-1].set_xlabel("t [s]")
    _save(fig, path)


def lyapunov(runs, path):
    fig, (a, b) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for name, tr in runs.items():
        a.semilogy(tr["t"], np.maximum(tr["V0"], 1e-12), label=name, **_style(name))
        b.plot(tr["t"], tr["V0dot"], label=name, **_style(name))
    a.set_ylabel("V0 [m^2]"); a.grid(True); a.legend()
    b.set_ylabel("dV0/dt [m^2/s]"); b.set_xlabel("t [s]"); b.grid(True)
    b.axhline(0.0, color="k", linewidth=0.8)
    _save(fig, path)


FIGURES = ("fig6_reference.png", "fig7_noise.png", "fig8_ex.png", "fig9_ey.png",
           "fig10_trajectories.png", "gains.png", "lyapunov.png")


def all_figures(runs, out_dir, reference_sample=None) -> list[Path]:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = [out / n for n in FIGURES]
    fig6_reference(runs, paths[0], reference_sample)
    fig7_noise(runs, paths[1])
    fig8_ex(runs, paths[2])
    fig9_ey(runs, paths[3])
    fig10_trajectories(runs, paths[4])
    gains(runs, paths[5])
    lyapunov(runs, paths[6])
    return paths


def readable_log_x(ax, span=None) -> None:
    """A log x axis over the plotted data (or over `span`, a zoomed view's (lo, hi)) with ~5
    labelled ticks: efforts often span less than a decade, where the default log ticks label
    one value or none."""
    from matplotlib.ticker import FixedLocator, FuncFormatter, NullFormatter
    ax.set_xscale("log")
    lo, hi = (float(v) for v in (span if span is not None else ax.dataLim.intervalx))
    if math.isfinite(lo) and math.isfinite(hi) and hi > 0:
        lo = lo if lo > 0 else hi / 1000
        ticks = [hi]
        for digits in (2, 3, 4):        # as few digits as keep the ticks apart
            if hi > lo:
                ticks = sorted({float(f"{t:.{digits}g}") for t in np.geomspace(lo, hi, 5)})
            if len(ticks) >= 4:
                break
        ax.xaxis.set_major_locator(FixedLocator(ticks))
        ax.xaxis.set_major_formatter(FuncFormatter(lambda x, _: f"{x:.3g}"))
    ax.xaxis.set_minor_formatter(NullFormatter())
