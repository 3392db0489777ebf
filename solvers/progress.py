"""The progress protocol of the solvers: a callback, no presentation.

Long solver work reports ``progress(stage, i, n, note)``:

* ``stage`` — what runs, e.g. ``"loss sweep"`` or ``"H∞ search"``;
* ``i`` of ``n`` units done (``n = 0``: an open-ended stage, such as the
  tests of one γ search, whose total is not known in advance);
* ``note`` — a short free text (the current p, γ, bracket …).

A stage reported after another one is nested in it until the outer stage
reports again (a sweep point's γ search lives inside the sweep); a nested
stage that reports ``i == n > 0`` has finished.  The
renderer — a bar on a terminal, a line every few seconds otherwise — lives
in the face (:mod:`meshflight.progress`), which installs itself as the
*active* callback for the duration of a command with :func:`reporting`; a
solver asks for it with :func:`resolve` and stays silent when none is
installed.  The callback must be cheap and must not raise.
"""
from __future__ import annotations

import contextlib
import contextvars
from typing import Callable, Iterator, Optional

ProgressCallback = Callable[[str, int, int, str], None]

_ACTIVE: contextvars.ContextVar[Optional[ProgressCallback]] = contextvars.ContextVar("meshflight_progress",
                                                                                     default=None)


def active() -> ProgressCallback | None:
    """The callback installed by :func:`reporting` in this context, or None."""
    return _ACTIVE.get()


@contextlib.contextmanager
def reporting(callback: ProgressCallback | None) -> Iterator[ProgressCallback | None]:
    """Make ``callback`` the active progress callback inside the ``with`` block (None: silence)."""
    token = _ACTIVE.set(callback)
    try:
        yield callback
    finally:
        _ACTIVE.reset(token)


def resolve(progress) -> ProgressCallback | None:
    """The callback a solver should call for its ``progress`` argument.

    A callable is used as given; ``False`` silences; ``None`` or ``True``
    mean the active callback (None when nothing is installed).
    """
    if callable(progress):
        return progress
    if progress is False:
        return None
    return _ACTIVE.get()


class Progress:
    """``total`` units of one stage, reported to a progress callback (see :func:`resolve`).

    Parameters
    ----------
    label : str
        The stage.
    total : int
        Units of work.
    enabled : bool, callable or None
        As ``progress`` of :func:`resolve`.
    """

    def __init__(self, label: str, total: int, enabled=None):
        self.label, self.total = label, max(int(total), 1)
        self.callback = resolve(enabled)
        self.update(0)          # the stage opens now: work reported later nests inside it

    def update(self, done: int, note: str = "") -> None:
        """``done`` of ``total`` units finished."""
        if self.callback is not None:
            self.callback(self.label, int(done), self.total, note)

    def close(self) -> None:
        """Nothing to draw here; kept for callers written against the old bar."""
