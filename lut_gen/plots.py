"""Control-surface plots (matplotlib, headless): the paper's Fig. 5 views and the others."""
from __future__ import annotations

from pathlib import Path

import numpy as np


def _mpl():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _paper(fis) -> bool:
    return [v.name for v in fis.inputs] == ["ex", "ey", "eth"] and \
        all(n in fis.names for n in ("kx", "ky", "kth", "kd"))


def _surface(ax, fis, out, xa, ya, fixed, n=41):
    """Surface of output `out` over inputs xa, ya (indices), the other inputs at `fixed`
    (one value, or per input index a dict); a 1-input system gives a curve."""
    va = fis.inputs[xa]
    x = np.linspace(va.lo, va.hi, n)
    if va.magnitude and _paper(fis):
        x = np.linspace(0, min(va.hi, 0.08), n)     # the sets live in the first 8 cm
    if ya is None:
        Z = fis.evaluate(x, outputs=[out])[:, 0]
        ax.plot(x, Z)
        ax.set_xlabel(f"{va.name} [{va.unit}]" if va.unit else va.name)
        ax.set_ylabel(out)
        ax.set_title(f"{out}({va.name})", fontsize=9)
        return
    vb = fis.inputs[ya]
    y = np.linspace(vb.lo, vb.hi, n)
    if vb.magnitude and _paper(fis):
        y = np.linspace(0, min(vb.hi, 0.08), n)
    X, Y = np.meshgrid(x, y, indexing="ij")
    k = len(fis.inputs)
    rest = {i: (fixed[i] if isinstance(fixed, dict) else fixed) for i in range(k) if i not in (xa, ya)}
    cols = [None] * k
    cols[xa], cols[ya] = X.ravel(), Y.ravel()
    for i, val in rest.items():
        cols[i] = np.full(X.size, val)
    Z = fis.evaluate(*cols, outputs=[out])[:, 0].reshape(X.shape)
    ax.plot_surface(X, Y, Z, cmap="viridis", linewidth=0, antialiased=True)
    ax.set_xlabel(f"{va.name} [{va.unit}]" if va.unit else va.name)
    ax.set_ylabel(f"{vb.name} [{vb.unit}]" if vb.unit else vb.name)
    ax.set_zlabel(out)
    ax.set_title(f"{out}({va.name}, {vb.name})" + "".join(f", {fis.inputs[i].name} = {val:g}"
                                                           for i, val in rest.items()), fontsize=9)


def _views(fis):
    # (output, x input, y input, value of the third input); the first two are Fig. 5
    # (e_theta = +-0.05 rad: S+ resp. S- alone, where Table 1's rules 1-9 / 37-45 act)
    if _paper(fis):
        return [("ky", 0, 1, 0.05), ("ky", 2, 1, 0.015), ("kx", 0, 1, 0.05),
                ("kd", 0, 1, 0.05), ("ky", 0, 1, -0.05), ("kth", 2, 1, 0.015)]
    # any other system: each output over its first two inputs, the others at mid-range
    # (up to six views)
    mid = {i: (v.lo + v.hi) / 2 for i, v in enumerate(fis.inputs)}
    pairs = [(0, 1)] if len(fis.inputs) > 1 else [(0, None)]
    if len(fis.inputs) > 2:
        pairs.append((len(fis.inputs) - 2, len(fis.inputs) - 1))
    return [(o, a, b, mid) for o in fis.names for a, b in pairs][:6]


def surfaces_png(fis, path, tables=None) -> Path:
    plt = _mpl()
    views = _views(fis)
    fig = plt.figure(figsize=(15, 9))
    for k, (out, xa, ya, fixed) in enumerate(views):
        ax = fig.add_subplot(2, 3, k + 1, **({} if ya is None else {"projection": "3d"}))
        _surface(ax, fis, out, xa, ya, fixed)
    fig.suptitle(f"{fis.spec.name}: control surfaces (float FIS, {fis.spec.defuzzifier}); "
                 "top left and top middle are the paper's Fig. 5 views" if _paper(fis) else
                 f"{fis.spec.name}: output surfaces (float FIS, {fis.spec.defuzzifier})")
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=80, metadata={"Software": None})
    plt.close(fig)
    return path


def plot_all(fis, outdir: Path) -> list:
    plt = _mpl()
    outdir.mkdir(parents=True, exist_ok=True)
    files = [surfaces_png(fis, outdir / "surfaces.png")]
    paper = _paper(fis)
    for k, (out, xa, ya, fixed) in enumerate(_views(fis)):
        fig = plt.figure(figsize=(6, 5))
        ax = fig.add_subplot(1, 1, 1, **({} if ya is None else {"projection": "3d"}))
        _surface(ax, fis, out, xa, ya, fixed, n=41)
        name = f"{out}_{fis.inputs[xa].name}" + ("" if ya is None else f"_{fis.inputs[ya].name}") + ".png"
        if k == 4 and paper:
            name = f"{out}_{fis.inputs[xa].name}_{fis.inputs[ya].name}_neg_eth.png"
        p = outdir / (("fig5_" if k < 2 and paper else "") + name)
        fig.tight_layout()
        fig.savefig(p, dpi=90, metadata={"Software": None})
        plt.close(fig)
        files.append(p)
    return files
