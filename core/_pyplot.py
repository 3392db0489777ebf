"""matplotlib.pyplot for the figures the CLI and the reports write.

No module chooses a backend when it is imported: the choice is made once, here,
when the first figure is drawn.  Figures are written to files, so the backend is
Agg (no display needed) — unless the user's program has already imported pyplot,
in which case its backend is left alone (switching it would close the user's
figures; every backend can save a PNG).
"""
from __future__ import annotations

import sys

_PLT = None


def pyplot():
    """Return ``matplotlib.pyplot``, choosing the backend on the first call."""
    global _PLT
    if _PLT is None:
        import matplotlib
        if "matplotlib.pyplot" not in sys.modules:
            matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        _PLT = plt
    return _PLT


class _LazyPyplot:
    """Stands in for ``import matplotlib.pyplot as plt`` at module level; resolves on first use."""

    def __getattr__(self, name):
        return getattr(pyplot(), name)


#: use as ``from meshflight._pyplot import plt``; ``plt.subplots(...)`` picks the backend then
plt = _LazyPyplot()
