"""A minimal progress line on stderr for long work (no dependency needed for one line)."""
from __future__ import annotations

import os
import sys
import time


class Progress:
    """Progress of ``total`` units of work, redrawn at most every 0.2 s.

    Shown when ``enabled`` is True, or when it is None, stderr is a terminal
    and the work has lasted more than a second.  ``MESHFLIGHT_PROGRESS=0``
    silences it, ``=1`` forces it.
    """

    def __init__(self, label: str, total: int, enabled: bool | None = None):
        env = os.environ.get("MESHFLIGHT_PROGRESS")
        if env is not None:
            enabled = env not in ("0", "", "false")
        self.label, self.total = label, max(int(total), 1)
        self.enabled = enabled
        self.auto = enabled is None and sys.stderr.isatty()
        self.t0 = time.monotonic()
        self.last = 0.0
        self.shown = False

    def update(self, done: int, note: str = "") -> None:
        now = time.monotonic()
        if not (self.enabled or (self.auto and now - self.t0 > 1.0)):
            return
        if now - self.last < 0.2 and done < self.total:
            return
        self.last = now
        frac = min(done / self.total, 1.0)
        bar = "#" * int(frac * 30)
        el = now - self.t0
        eta = el / frac - el if frac > 0 else float("nan")
        sys.stderr.write(f"\r{self.label}: [{bar:<30}] {100 * frac:5.1f}%  {el:6.1f}s elapsed"
                         f"{f', ~{eta:.0f}s left' if frac < 1 and eta == eta else ''} {note[:30]:<30}")
        sys.stderr.flush()
        self.shown = True

    def close(self) -> None:
        if self.shown:
            sys.stderr.write("\n")
            sys.stderr.flush()
