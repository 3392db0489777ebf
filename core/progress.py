"""Progress on stderr that is never silent: a live bar on a terminal, plain lines otherwise.

The solvers report through the callback protocol of
:mod:`meshflight.solvers.progress` (``progress(stage, i, n, note)``); a
:class:`ProgressRenderer` is such a callback.  The CLI installs one for
each command (:func:`command_progress`); library code can do the same::

    with meshflight.progress.reporting():
        rows = meshflight.analysis.mjls_analysis(d, ps)

On a terminal the bar is redrawn at most every 0.2 s.  When stderr is not
a terminal (a pipe, a log file, CI) a plain line — clock, stage, i/N,
elapsed, estimate, the innermost stage's note — is printed as soon as the
work has lasted ``delay`` seconds and then at least every ``interval``
seconds, also while one long call (an LMI solve in cvxpy) cannot report:
a heartbeat thread prints the current stage.  ``MESHFLIGHT_PROGRESS=0``
or the CLI's ``--quiet`` silence it; ``MESHFLIGHT_PROGRESS=1`` forces it
on for library use.
"""
from __future__ import annotations

import contextlib
import os
import sys
import threading
import time
from typing import Callable, Iterator

from meshflight.solvers.progress import reporting as _reporting


def _env_seconds(name: str, default: float) -> float:
    try:
        v = float(os.environ.get(name, default))
    except ValueError:
        return default
    return v if 0.0 <= v < 1e6 else default


#: seconds between plain lines when stderr is not a terminal (the issue asks for ≤ 10 s);
#: ``MESHFLIGHT_PROGRESS_INTERVAL`` overrides it
INTERVAL = _env_seconds("MESHFLIGHT_PROGRESS_INTERVAL", 5.0)
#: quiet start: nothing is shown for work shorter than this (short commands print no progress);
#: ``MESHFLIGHT_PROGRESS_DELAY`` overrides it
DELAY = _env_seconds("MESHFLIGHT_PROGRESS_DELAY", 2.0)


def enabled_by_env(default: bool = True) -> bool:
    """``MESHFLIGHT_PROGRESS``: ``0``/``false``/empty silence progress, anything else enables it."""
    env = os.environ.get("MESHFLIGHT_PROGRESS")
    if env is None:
        return default
    return env.strip().lower() not in ("0", "", "false", "no", "off")


def format_status(stages, t0: float, now: float) -> str:
    """One line for ``stages`` (``[stage, i, n, note, t_start]``, outermost first): stages with i/N,
    elapsed since ``t0``, an estimate from the outermost counted stage (linear in i), the innermost note."""
    parts = []
    eta = None
    for stage, i, n, note, t_start in stages:
        if n > 0:
            parts.append(f"{stage} {min(i, n)}/{n}")
            if eta is None and 0 < i < n:
                eta = (now - t_start) * (n - i) / i
        else:
            parts.append(f"{stage}" + (f" #{i}" if i else ""))
    head = " › ".join(parts) if parts else "working"
    note = next((s[3] for s in reversed(stages) if s[3]), "")
    text = f"{head}, {_clock_text(now - t0)} elapsed"
    if eta is not None:
        text += f", ~{_clock_text(eta)} left"
    return text + (f" ({note})" if note else "")


def _clock_text(seconds: float) -> str:
    seconds = max(0.0, seconds)
    if seconds < 60:
        return f"{seconds:.0f} s"
    m, s = divmod(int(round(seconds)), 60)
    return f"{m} min {s:02d} s" if m < 60 else f"{m // 60} h {m % 60:02d} min"


class ProgressRenderer:
    """A progress callback that draws on a stream.

    Parameters
    ----------
    stream : file, optional
        Default ``sys.stderr`` (looked up when drawing, so pytest's capture sees it).
    tty : bool, optional
        Live bar (True) or plain lines (False); default ``stream.isatty()``.
    interval : float
        Longest gap between plain lines, s.
    delay : float
        Nothing is shown before the work has lasted this long, s.
    clock : callable
        Monotonic seconds (a fake clock in tests).
    heartbeat : bool
        Start the thread that keeps the lines coming while no report arrives.
    """

    def __init__(self, stream=None, *, tty: bool | None = None, interval: float = INTERVAL, delay: float = DELAY,
                 clock: Callable[[], float] = time.monotonic, heartbeat: bool = True):
        self._stream = stream
        self.tty = bool(self.stream.isatty()) if tty is None else bool(tty)
        self.interval, self.delay, self.clock = float(interval), float(delay), clock
        self.t0 = clock()
        self.stages: list[list] = []       # [stage, i, n, note, t_start], outermost first
        self.last_line = None              # clock of the last plain line (or bar redraw)
        self.bar_shown = False
        self.lines = 0
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._thread = None
        # On a pipe the lines come from a watchdog process: scipy's LAPACK wrappers and slycot hold
        # the GIL for whole calls (a 400-state Schur form: 19 s without a thread switch), so a thread
        # alone could not keep the promise of a line every `interval` seconds.  Started at the first stage.
        self._dog = None
        self._dog_wanted = (heartbeat and not self.tty and stream is None and clock is time.monotonic
                            and sys.stderr is sys.__stderr__ and _dog_allowed())
        self._sent = (None, 0.0)
        if heartbeat:
            self._thread = threading.Thread(target=self._beat, name="meshflight-progress", daemon=True)
            self._thread.start()

    @property
    def stream(self):
        return self._stream if self._stream is not None else sys.stderr

    # -- the callback ---------------------------------------------------------------------------
    def __call__(self, stage: str, i: int, n: int, note: str = "") -> None:
        now = self.clock()
        with self._lock:
            for k, s in enumerate(self.stages):
                if s[0] == stage:
                    del self.stages[k + 1:]          # the stages nested in this one have ended
                    s[1:4] = i, n, note
                    break
            else:
                k = len(self.stages)
                self.stages.append([stage, i, n, note, now])
            if k > 0 and 0 < n <= i:                 # a nested stage that has finished leaves the line
                del self.stages[k:]
            if self._dog_wanted and self._dog is None:
                self._dog = _Watchdog.start()
                self._dog_wanted = self._dog is not None
            if self._dog is not None:
                self._send(now)
            else:
                self._maybe_draw(now)

    def message(self, text: str) -> None:
        """A permanent line (a finished step worth keeping in a log), printed at once."""
        with self._lock:
            if self._dog is not None and self._dog.send({"message": text.rstrip("\n")}):
                self.lines += 1
                return
            self._clear_bar()
            self._write(text.rstrip("\n") + "\n")
            self.last_line = self.clock()
            self.lines += 1
            self._redraw_bar(self.last_line)

    def tick(self) -> None:
        """What the heartbeat does every second: draw if a line (or the bar's clock) is due."""
        with self._lock:
            if self._dog is not None:
                if not self._dog.alive():          # the watchdog is gone: the thread takes over
                    self._dog = None
                return
            self._maybe_draw(self.clock())

    def close(self) -> None:
        """Stop the heartbeat and end the bar's line."""
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)
        if self._dog is not None:
            self._dog.stop()
            self._dog = None
        with self._lock:
            self._clear_bar(end_line=True)
            self.stages.clear()

    # -- drawing --------------------------------------------------------------------------------
    def status(self, now: float | None = None) -> str:
        """The current state in one line: elapsed, stages with i/N, estimate, innermost note."""
        return format_status(self.stages, self.t0, self.clock() if now is None else now)

    def _send(self, now: float) -> None:
        """The state to the watchdog: at once when the stages or a note changed, else at most every 0.25 s."""
        shape = tuple((s[0], s[3]) for s in self.stages)
        if shape == self._sent[0] and now - self._sent[1] < 0.25:
            return
        self._sent = (shape, now)
        if not self._dog.send({"t0": self.t0, "delay": self.delay, "interval": self.interval,
                               "stages": self.stages}):
            self._dog = None

    def _maybe_draw(self, now: float) -> None:
        if now - self.t0 < self.delay or not self.stages:
            return
        if self.tty:
            if self.last_line is None or now - self.last_line >= 0.2:
                self._redraw_bar(now)
        elif self.last_line is None or now - self.last_line >= self.interval:
            self._write(f"[meshflight {time.strftime('%H:%M:%S')}] {self.status(now)}\n")
            self.last_line = now
            self.lines += 1

    def _bar(self, now: float) -> str:
        counted = [s for s in self.stages if s[2] > 0]
        frac = min(counted[0][1] / counted[0][2], 1.0) if counted else 0.0
        width = 0
        try:
            width = os.get_terminal_size(self.stream.fileno()).columns - 1
        except (OSError, ValueError, AttributeError):
            pass
        width = width if width > 0 else 120          # a pseudo-terminal that reports no size
        cells = 24 if width >= 100 else 10
        fill = "#" * int(frac * cells)
        return f"[{fill:<{cells}}] {self.status(now)}"[:max(width, 40)]

    def _redraw_bar(self, now: float) -> None:
        if not self.tty or not self.stages or now - self.t0 < self.delay:
            return
        self._write("\r\x1b[2K" + self._bar(now))
        self.bar_shown, self.last_line = True, now

    def _clear_bar(self, end_line: bool = False) -> None:
        if self.bar_shown:
            self._write("\n" if end_line else "\r\x1b[2K")
            self.bar_shown = False

    def _write(self, text: str) -> None:
        try:
            self.stream.write(text)
            self.stream.flush()
        except (OSError, ValueError):       # a closed or broken stderr must not end the computation
            pass

    def _beat(self) -> None:
        while not self._stop.wait(1.0):
            self.tick()


def _dog_allowed() -> bool:
    # select() on a pipe is POSIX; elsewhere the heartbeat thread prints
    return os.name == "posix" and os.environ.get("MESHFLIGHT_PROGRESS_WATCHDOG", "1") != "0"


class _Watchdog:
    """The process that prints the plain lines (:mod:`meshflight.progress_watchdog`), fed JSON on its stdin."""

    def __init__(self, proc):
        self.proc = proc

    @classmethod
    def start(cls):
        import subprocess
        try:
            proc = subprocess.Popen([sys.executable, "-m", "meshflight.progress_watchdog"], stdin=subprocess.PIPE,
                                    stdout=subprocess.DEVNULL, stderr=None, close_fds=True)
        except OSError:
            return None
        return cls(proc)

    def alive(self) -> bool:
        return self.proc.poll() is None

    def send(self, doc: dict) -> bool:
        import json
        try:
            self.proc.stdin.write((json.dumps(doc) + "\n").encode())
            self.proc.stdin.flush()
            return True
        except (OSError, ValueError):
            return False

    def stop(self) -> None:
        self.send({"quit": True})
        try:
            self.proc.stdin.close()
        except OSError:
            pass
        try:
            self.proc.wait(timeout=5)
        except Exception:  # noqa: BLE001 - never let the watchdog outlive the command
            self.proc.kill()


class _Silent:
    """The renderer of ``--quiet``: accepts everything, draws nothing."""

    tty = False

    def __call__(self, stage, i, n, note=""):
        pass

    def message(self, text):
        pass

    def close(self):
        pass


_CURRENT: list = []


def current():
    """The renderer of the running command (with ``.message``), or None outside :func:`reporting`."""
    return _CURRENT[-1] if _CURRENT else None


@contextlib.contextmanager
def reporting(enabled: bool = True, **kwargs) -> Iterator[ProgressRenderer | _Silent]:
    """Render the solvers' progress inside the ``with`` block (``enabled=False``: silence it).

    ``MESHFLIGHT_PROGRESS=0`` silences it whatever ``enabled`` says.  Keyword
    arguments go to :class:`ProgressRenderer`.
    """
    r = ProgressRenderer(**kwargs) if (enabled and enabled_by_env()) else _Silent()
    _CURRENT.append(r)
    try:
        with _reporting(None if isinstance(r, _Silent) else r):
            yield r
    finally:
        _CURRENT.remove(r)
        r.close()


def command_progress(args):
    """The progress context of one CLI command: silent with ``--quiet`` or ``MESHFLIGHT_PROGRESS=0``."""
    return reporting(enabled=not getattr(args, "quiet", False))
