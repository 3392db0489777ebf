"""Figures the CLI writes: time-domain plots of co-simulation runs (Fig 2.6 style) and H∞ loss curves (Fig 5.3/5.5)."""
from __future__ import annotations

import os

import numpy as np

from ._pyplot import plt


def _components(arr: np.ndarray) -> list[np.ndarray]:
    return [arr] if arr.ndim == 1 else [arr[:, j] for j in range(arr.shape[1])]


def plot_run(result, outdir: str, title: str | None = None) -> list[str]:
    """Write PNGs of every follower's spacing error and control input.

    Files: ``platoon.png`` (controls left, spacing errors right, as the
    thesis' Fig 2.6), ``spacing_errors.png`` and ``controls.png``.  Vector
    signals (meshes) are drawn per component.

    Returns
    -------
    list of str
        Paths written.
    """
    os.makedirs(outdir, exist_ok=True)
    followers = result.meta.get("formation", {}).get("followers", [])
    if not followers:
        return _plot_all(result, outdir, title)
    t = result.time
    name = title or os.path.splitext(os.path.basename(str(result.meta.get("topology", "run"))))[0]
    paths = []

    def draw(ax, key, ylabel, comp_names=None):
        for f in followers:
            sig = f.get(key)
            if sig not in result.signals:
                continue
            unit = result.units.get(sig, "")
            for j, y in enumerate(_components(result.signals[sig])):
                lab = f["name"] + (f" [{comp_names[j] if comp_names and j < len(comp_names) else j}]"
                                   if result.signals[sig].ndim > 1 else "")
                ax.plot(t, y, label=lab, lw=1.2)
            ax.set_ylabel(f"{ylabel} ({unit})" if unit else ylabel)
        ax.set_xlabel("time (s)")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7, ncol=2)

    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    draw(axes[0], "control", "control input u_i")
    axes[0].set_title("control inputs")
    draw(axes[1], "spacing_error", "spacing error e_i")
    axes[1].set_title("spacing errors")
    fig.suptitle(name)
    fig.tight_layout()
    p = os.path.join(outdir, "platoon.png")
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)
    for key, label, fname in (("spacing_error", "spacing error e_i", "spacing_errors.png"),
                              ("control", "control input u_i", "controls.png")):
        fig, ax = plt.subplots(figsize=(7, 4.5))
        draw(ax, key, label)
        ax.set_title(f"{name}: {label}")
        fig.tight_layout()
        p = os.path.join(outdir, fname)
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)
    return paths


def _plot_all(result, outdir: str, title: str | None) -> list[str]:
    """Diagrams without a formation: one panel per block with its outputs."""
    by_block: dict[str, list[str]] = {}
    for n in result.names:
        by_block.setdefault(n.split(".")[0], []).append(n)
    blocks = list(by_block)[:12]
    fig, axes = plt.subplots(len(blocks), 1, figsize=(8, 2.2 * len(blocks)), squeeze=False)
    for ax, b in zip(axes[:, 0], blocks):
        for n in by_block[b]:
            for j, y in enumerate(_components(result.signals[n])):
                ax.plot(result.time, y, label=n + (f"[{j}]" if result.signals[n].ndim > 1 else ""))
        ax.legend(fontsize=7)
        ax.grid(True, alpha=0.3)
    axes[-1, 0].set_xlabel("time (s)")
    fig.suptitle(title or "signals")
    fig.tight_layout()
    p = os.path.join(outdir, "signals.png")
    fig.savefig(p, dpi=100)
    plt.close(fig)
    return [p]


def plot_loss_curve(ps, normalized, path, title: str = "", *, labels=None, ylim=None):
    """Plot normalized H∞ vs loss probability (Fig 5.3 / 5.5 style) to ``path``.

    ``normalized`` may be one curve or a list of curves (with ``labels``).
    Infinite values (infeasible points) are left out.  (Moved here from
    :mod:`meshflight.solvers.synthesis`: solvers compute, the face draws.)
    """
    curves = normalized if (len(normalized) and np.ndim(normalized[0]) == 1) else [normalized]
    pss = ps if (len(ps) and np.ndim(ps[0]) == 1) else [ps] * len(curves)
    fig, ax = plt.subplots(figsize=(5.5, 4))
    for k, (x, y) in enumerate(zip(pss, curves)):
        x, y = np.asarray(x, float), np.asarray(y, float)
        ok = np.isfinite(y)
        ax.plot(x[ok], y[ok], marker=".", label=None if labels is None else labels[k])
    ax.set_xlabel("packet loss probability p")
    ax.set_ylabel("normalized H∞ performance γ(p)/γ(0)")
    if ylim:
        ax.set_ylim(*ylim)
    ax.grid(True, alpha=0.3)
    if title:
        ax.set_title(title)
    if labels is not None:
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
