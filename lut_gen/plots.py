"""Control-surface plots (matplotlib, headless): the paper's Fig. 5 views and the others."""
from __future__ import annotations

from pathlib import Path

import numpy as np


def _mpl():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _surface(ax, fis, out, xa, ya, fixed, n=41):
    """Surface of output `out` over inputs xa, ya (indices), the third input at `fixed`."""
    va, vb = fis.inputs[xa], fis.inputs[ya]
    x = np.linspace(va.lo, va.hi, n)
    y = np.linspace(vb.lo, vb.hi, n)
    if va.magnitude:
        x = np.linspace(0, min(va.hi, 0.08), n)     # the sets live in the first 8 cm
    if vb.magnitude:
        y = np.linspace(0, min(vb.hi, 0.08), n)
    X, Y = np.meshgrid(x, y, indexing="ij")
    cols = [None] * 3
    cols[xa], cols[ya] = X.ravel(), Y.ravel()
    third = 3 - xa - ya
    cols[third] = np.full(X.size, fixed)
    Z = fis.evaluate(*cols, outputs=[out])[:, 0].reshape(X.shape)
    ax.plot_surface(X, Y, Z, cmap="viridis", linewidth=0, antialiased=True)
    ax.set_xlabel(f"{va.name} [{va.unit}]")
    ax.set_ylabel(f"{vb.name} [{vb.unit}]")
    ax.set_zlabel(out)
    ax.set_title(f"{out}({va.name}, {vb.name}), {fis.inputs[third].name} = {fixed:g}", fontsize=9)


def _views(fis):
    # (output, x input, y input, value of the third input); the first two are Fig. 5
    # (e_theta = +-0.05 rad: S+ resp. S- alone, where Table 1's rules 1-9 / 37-45 act)
    return [("ky", 0, 1, 0.05), ("ky", 2, 1, 0.015), ("kx", 0, 1, 0.05),
            ("kd", 0, 1, 0.05), ("ky", 0, 1, -0.05), ("kth", 2, 1, 0.015)]


def surfaces_png(fis, path, tables=None) -> Path:
    plt = _mpl()
    views = _views(fis)
    fig = plt.figure(figsize=(15, 9))
    for k, (out, xa, ya, fixed) in enumerate(views):
        ax = fig.add_subplot(2, 3, k + 1, projection="3d")
        _surface(ax, fis, out, xa, ya, fixed)
    fig.suptitle(f"{fis.spec.name}: control surfaces (float FIS, {fis.spec.defuzzifier}); "
                 "top left and top middle are the paper's Fig. 5 views")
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
    for k, (out, xa, ya, fixed) in enumerate(_views(fis)):
        fig = plt.figure(figsize=(6, 5))
        ax = fig.add_subplot(1, 1, 1, projection="3d")
        _surface(ax, fis, out, xa, ya, fixed, n=41)
        name = f"{out}_{fis.inputs[xa].name}_{fis.inputs[ya].name}.png"
        if k == 4:
            name = f"{out}_{fis.inputs[xa].name}_{fis.inputs[ya].name}_neg_eth.png"
        p = outdir / (("fig5_" if k < 2 else "") + name)
        fig.tight_layout()
        fig.savefig(p, dpi=90, metadata={"Software": None})
        plt.close(fig)
        files.append(p)
    return files
