"""Packet statistics of a co-simulation, for the text output of ``meshflight run``.

Which modes mean "received" is the channel's own business (its ``mode_labels``:
``received``, ``good/received``, ...); this module only counts.
"""
from __future__ import annotations

import numpy as np


def channel_statistics(diagram, result) -> list[dict]:
    """Per channel: packets sent (one per communication step), received, lost, loss rate, longest loss burst.

    Parameters
    ----------
    diagram : Diagram
        The diagram that was run (its channels say which modes are 'received').
    result : SimulationResult
        ``result.modes`` holds each channel's realised θ(k).

    Returns
    -------
    list of dict
        ``{"name", "model", "sent", "received", "lost", "loss_rate", "longest_burst"}`` in diagram order.
    """
    from meshflight.graph_draw import channel_model
    out = []
    for name, theta in result.modes.items():
        b = diagram.blocks[name]
        labels = b.mode_labels() if hasattr(b, "mode_labels") else [str(k) for k in range(b.n_modes)]
        rx_modes = [k for k, lab in enumerate(labels) if lab.split("/")[-1] == "received"]
        th = np.asarray(theta).astype(int)
        rx = np.isin(th, rx_modes)
        lost = ~rx
        burst = 0
        for row in np.atleast_2d(lost):     # longest run of consecutive losses (per run of an ensemble)
            run = 0
            for x in row:
                run = run + 1 if x else 0
                burst = max(burst, run)
        out.append({"name": name, "model": channel_model(b) or b.type_name, "sent": int(th.size),
                    "received": int(rx.sum()), "lost": int(lost.sum()),
                    "loss_rate": float(lost.mean()) if th.size else 0.0, "longest_burst": int(burst)})
    return out


def channel_lines(stats: list[dict]) -> list[str]:
    """The statistics as text lines (one per channel)."""
    return [f"  channel {s['name']} ({s['model']}): {s['sent']} packets sent, {s['received']} received, "
            f"{s['lost']} lost (loss rate {s['loss_rate']:.3f}), longest loss burst {s['longest_burst']} "
            f"step{'s' if s['longest_burst'] != 1 else ''}" for s in stats]
