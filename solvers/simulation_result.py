"""The result of a co-simulation: time, every recorded signal, the channels' mode sequences.

Produced by :func:`meshflight.solvers.cosim.simulate` and by
:func:`meshflight.solvers.mcaplog.read_log` (a run read back from its MCAP log);
kept apart from both so that neither has to import the other.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class SimulationResult:
    """Time vector and every recorded signal of a co-simulation.

    Attributes
    ----------
    time : ndarray, shape (n,)
    signals : dict of str to ndarray
        ``"block.port"`` → array of shape (n,) for scalar ports, (n, size) otherwise.
    modes : dict of str to ndarray
        Channel name → realised mode sequence θ(k) (int), shape (n,).
    units : dict of str to str
    meta : dict
        Run settings (seed, step, topology) and the formation description.
    """

    time: np.ndarray
    signals: dict[str, np.ndarray]
    modes: dict[str, np.ndarray] = field(default_factory=dict)
    units: dict[str, str] = field(default_factory=dict)
    meta: dict = field(default_factory=dict)

    def __getitem__(self, name: str) -> np.ndarray:
        if name in self.signals:
            return self.signals[name]
        if name.endswith(".theta") and name[:-6] in self.modes:
            return self.modes[name[:-6]]
        raise KeyError(f"no signal {name!r} in this result (e.g. {', '.join(list(self.signals)[:5])} …)")

    def __contains__(self, name: str) -> bool:
        return name in self.signals or (name.endswith(".theta") and name[:-6] in self.modes)

    @property
    def names(self) -> list[str]:
        """Recorded signal names, in diagram order."""
        return list(self.signals)

    @property
    def steps(self) -> int:
        return len(self.time) - 1

    def followers(self) -> list[dict]:
        """Peak spacing error and peak control of every follower, in vehicle order."""
        out = []
        for f in self.meta.get("formation", {}).get("followers", []):
            e = np.atleast_2d(self.signals[f["spacing_error"]].T).T if f["spacing_error"] in self.signals else None
            u = np.atleast_2d(self.signals[f["control"]].T).T if f["control"] in self.signals else None
            out.append({"name": f["name"],
                        "peak_spacing_error": float(np.max(np.abs(e))) if e is not None else None,
                        "peak_control": float(np.max(np.abs(u))) if u is not None else None})
        return out
