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


def _unit_of(units: str, j: int, size: int) -> str:
    """Unit of component j of a port whose unit may list one unit per component (``"ft,ft,ft,rad"``)."""
    parts = units.split(",") if units else []
    return parts[j] if len(parts) == size else units


def split_flat(result) -> tuple[list[tuple[str, str]], list[tuple[str, float, str]]]:
    """Signals that move, as (name, unit), and constant ones, as (component name, value, unit).

    A signal is constant when every component stays within 1e-12 (relative to its size) of its first value.
    """
    moving, flat = [], []
    for n in result.names:
        arr = result.signals[n]
        comps = _components(arr)
        unit = result.units.get(n, "")
        still = [bool(np.all(np.abs(y - y[0]) <= 1e-12 * max(1.0, float(np.abs(y[0]))))) for y in comps]
        if all(still):
            for j, y in enumerate(comps):
                label = n + (f"[{j}]" if arr.ndim > 1 else "")
                flat.append((label, float(y[0]), _unit_of(unit, j, len(comps))))
        else:
            moving.append((n, unit))
    return moving, flat


MAX_PANELS = 12


def _plot_all(result, outdir: str, title: str | None) -> list[str]:
    """Diagrams without a formation: one panel per moving signal, labelled with its name and unit.

    Constant signals are not drawn: they are listed under the panels (name = value unit), as are
    moving signals beyond the first :data:`MAX_PANELS`.
    """
    moving, flat = split_flat(result)
    shown, rest = moving[:MAX_PANELS], moving[MAX_PANELS:]
    n = max(1, len(shown))
    notes = []
    if flat:
        consts = ", ".join(f"{lab} = {v:.4g}" + (f" {u}" if u else "") for lab, v, u in flat[:24])
        notes.append(f"constant, not drawn ({len(flat)}): {consts}" + (" …" if len(flat) > 24 else ""))
    if rest:
        notes.append(f"not drawn (more than {MAX_PANELS} panels): " + ", ".join(nm for nm, _ in rest))
    import textwrap
    note = "\n".join(textwrap.fill(t, 130) for t in notes)
    lines = note.count("\n") + 1 if note else 0
    fig_h = 1.9 * n + 0.9 + 0.17 * lines
    fig, axes = plt.subplots(n, 1, figsize=(9, fig_h), squeeze=False, sharex=True)
    for ax, (name, unit) in zip(axes[:, 0], shown):
        arr = result.signals[name]
        comps = _components(arr)
        units = {_unit_of(unit, j, len(comps)) for j in range(len(comps))}
        for j, y in enumerate(comps):
            ax.plot(result.time, y, lw=1.2, label=f"[{j}] ({_unit_of(unit, j, len(comps)) or 'no unit'})"
                    if len(comps) > 1 else None)
        shown_unit = units.pop() if len(units) == 1 else "mixed units, see legend"
        ax.set_ylabel(f"{name}\n({shown_unit or 'no unit'})", fontsize=8)
        if len(comps) > 1:
            ax.legend(fontsize=7, loc="upper right", ncol=min(4, len(comps)))
        ax.grid(True, alpha=0.3)
    if not shown:
        axes[0, 0].text(0.5, 0.5, "every signal is constant", ha="center", va="center", transform=axes[0, 0].transAxes)
    axes[-1, 0].set_xlabel("time (s)")
    top = 1.0 - 0.45 / fig_h
    bottom = (0.17 * lines + 0.15) / fig_h if note else 0.0
    if note:
        fig.text(0.01, 0.005, note, fontsize=7, va="bottom", ha="left", family="monospace")
    fig.suptitle(title or os.path.splitext(os.path.basename(str(result.meta.get("topology", "signals"))))[0])
    fig.tight_layout(rect=(0, bottom, 1, top))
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
