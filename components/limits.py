"""Size limits on user input, so no topology, override or argument can hang or exhaust memory.

Every size a topology file or a command line controls is bounded.  The
defaults sit well above the largest formation of the thesis and of the
benchmarks (a 1000-car platoon, a 10×10 mesh), and each can be raised on
purpose: with an environment variable (``MESHFLIGHT_MAX_BLOCKS=50000``), with
the CLI's ``--max-blocks`` / ``--max-steps``, or in Python with
:func:`raised`::

    with meshflight.components.limits.raised(max_blocks=50_000):
        d = mf.load("huge.toml")

The limits are documented in ``docs/topology.md`` ("Limits").
"""
from __future__ import annotations

import contextlib
import os
from dataclasses import dataclass, fields, replace


@dataclass(frozen=True)
class Limits:
    """The bounds applied to input (see ``docs/topology.md``)."""

    #: bytes of a topology file (tomllib needs ~2.5 s per MB of dense arrays)
    max_file_bytes: int = 4_000_000
    #: blocks in one diagram, counted before a pattern is expanded
    max_blocks: int = 20_000
    #: nesting of arrays and tables in a topology document
    max_depth: int = 12
    #: entries of one block's state vector, port or parameter array
    max_size: int = 10_000
    #: a DelayChannel's delay in steps (its buffer of steps × size values is one casadi vector:
    #: 1000 steps compile in ~1.5 s, 10 000 took 65 s on this machine)
    max_delay_steps: int = 1_000
    #: communication steps of one run (t_final / sample_time)
    max_steps: int = 50_000_000
    #: recorded values of one run (steps × recorded scalars), about 8 bytes each
    max_values: int = 400_000_000
    #: magnitude of an integer anywhere in a topology (2^53: exact as a float)
    max_int: int = 2 ** 53
    #: smallest communication step in seconds
    min_sample_time: float = 1e-9


def _from_env() -> Limits:
    base = Limits()
    changes = {}
    for f in fields(Limits):
        raw = os.environ.get("MESHFLIGHT_" + f.name.upper())
        if raw is None:
            continue
        try:
            val = int(float(raw)) if isinstance(getattr(base, f.name), int) else float(raw)
        except (ValueError, OverflowError):
            continue
        if val > 0:
            changes[f.name] = val
    return replace(base, **changes)


_current: Limits = _from_env()


def limits() -> Limits:
    """The limits in force."""
    return _current


def set_limits(**changes) -> Limits:
    """Change limits for the rest of the process (the CLI's ``--max-blocks``); returns the old ones."""
    global _current
    old = _current
    _current = replace(_current, **{k: v for k, v in changes.items() if v is not None})
    return old


@contextlib.contextmanager
def raised(**changes):
    """Context manager: the given limits (e.g. ``max_blocks=50_000``) hold inside the ``with`` block."""
    global _current
    old = set_limits(**changes)
    try:
        yield _current
    finally:
        _current = old


__all__ = ["Limits", "limits", "set_limits", "raised"]
