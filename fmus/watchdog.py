"""FMU calls that can be interrupted: run on a worker thread while the main thread waits.

A foreign call (ctypes releases the GIL) that never returns — an FMU looping
forever inside ``fmi2DoStep`` — would make the main thread deaf to SIGINT:
Python runs signal handlers only between bytecodes of the main thread.  The
long FMI calls (``doStep``, instantiation and initialization, the event
iteration) therefore run on one daemon worker thread; the main thread waits
on an event, which a signal interrupts, and optionally gives up after
``timeout`` seconds.  A call that was abandoned leaves its worker stuck in
the FMU: the next call gets a fresh worker, and the instance is marked so
that nothing else touches it (freeing it could race with the stuck call).
Calls made from a thread other than the main one run directly.
"""
from __future__ import annotations

import queue
import threading


class Abandoned(Exception):
    """An FMU call that did not return within its timeout (the instance adds the names)."""


class _Worker:
    def __init__(self):
        self.jobs: queue.SimpleQueue = queue.SimpleQueue()
        self.thread = threading.Thread(target=self._loop, name="meshflight-fmu-call", daemon=True)
        self.thread.start()

    def _loop(self) -> None:
        while True:
            fn, box, done = self.jobs.get()
            try:
                box[0] = fn()
            except BaseException as e:  # noqa: BLE001 - handed back to the waiting thread as is
                box[1] = e
            done.set()


_worker: _Worker | None = None
_lock = threading.Lock()


def call(fn, timeout: float | None = None):
    """Run ``fn()`` on the worker thread and wait for it, interruptibly (Ctrl-C) and at most ``timeout`` s.

    Parameters
    ----------
    fn : callable
        The FMU call, without arguments.
    timeout : float, optional
        Seconds to wait (None or 0: no limit).

    Raises
    ------
    KeyboardInterrupt
        When SIGINT arrives while waiting (the worker stays behind, stuck in the call).
    Abandoned
        When the call has not returned after ``timeout`` seconds.
    """
    global _worker
    if threading.current_thread() is not threading.main_thread():
        return fn()
    with _lock:
        if _worker is None:
            _worker = _Worker()
        w = _worker
    box: list = [None, None]
    done = threading.Event()
    w.jobs.put((fn, box, done))
    try:
        finished = done.wait(timeout if timeout and timeout > 0 else None)
    except BaseException:
        _retire(w)
        raise
    if not finished:
        _retire(w)
        raise Abandoned
    if box[1] is not None:
        raise box[1]
    return box[0]


def _retire(w: _Worker) -> None:
    """The worker is stuck in an FMU call: the next call starts a new one."""
    global _worker
    with _lock:
        if _worker is w:
            _worker = None
