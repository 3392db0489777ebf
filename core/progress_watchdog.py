"""The watchdog of :mod:`meshflight.progress`: prints the plain progress lines of a piped command.

It runs as a child process (``python -m meshflight.progress_watchdog``), reads
JSON lines on stdin — ``{"t0", "delay", "interval", "stages"}`` states,
``{"message": text}`` lines to print at once, ``{"quit": true}`` — and writes
a stamped line to its stderr (the command's) whenever ``interval`` seconds
have passed since the last line, whatever the command is doing: a call that
holds the GIL for minutes (slycot, scipy's LAPACK wrappers) cannot stop it.
It ignores SIGINT and SIGHUP (the command handles them) and ends when its
stdin closes, so it never outlives the command.
"""
from __future__ import annotations

import json
import os
import select
import signal
import sys
import time


def _write(text: str) -> None:
    try:
        sys.stderr.write(text)
        sys.stderr.flush()
    except (OSError, ValueError):
        pass


def main() -> int:
    """Loop until stdin closes or a quit arrives."""
    for name in ("SIGINT", "SIGHUP"):
        if hasattr(signal, name):
            signal.signal(getattr(signal, name), signal.SIG_IGN)
    from meshflight.progress import format_status
    fd = sys.stdin.fileno()
    state, last, buf = None, None, b""
    while True:
        ready, _, _ = select.select([fd], [], [], 0.5)
        if ready:
            chunk = os.read(fd, 1 << 16)
            if not chunk:
                return 0
            buf += chunk
            *lines, buf = buf.split(b"\n")
            for line in lines:
                try:
                    doc = json.loads(line)
                except ValueError:
                    continue
                if doc.get("quit"):
                    return 0
                if "message" in doc:
                    _write(str(doc["message"]) + "\n")
                    last = time.monotonic()
                elif "stages" in doc:
                    state = doc
        now = time.monotonic()
        if (state and state["stages"] and now - state["t0"] >= state["delay"]
                and (last is None or now - last >= state["interval"])):
            _write(f"[meshflight {time.strftime('%H:%M:%S')}] {format_status(state['stages'], state['t0'], now)}\n")
            last = now


if __name__ == "__main__":
    sys.exit(main())
