"""Numeric fields of a reproduction row: value, thesis value, unit and relative tolerance.

A target may return its numbers itself, as a third element of ``compute()``:
a list of ``{"name": str, "value": float, "thesis": float | None, "unit": str,
"tolerance_rel": float | None}`` (full precision; ``tolerance_abs`` where the
target's tolerance is absolute).  Otherwise the numbers are
read from the two printed sentences when they pair up one to one (same count
of numbers, same units): the thesis column is the thesis' value as printed,
the meshflight column the tool's value to the digits it prints
(``"source": "text"`` says so).  Targets whose sentences do not pair up
(qualitative, curves, structures) get no numeric fields: an empty list,
never a guess.
"""
from __future__ import annotations

import re
from typing import Any

# a number, then an optional unit the targets print (rad/s before s: the longest first)
_NUMBER = re.compile(r"(?<![\w.])([-+]?\d+(?:\.\d+)?(?:[eE][-+]?\d+)?)(?:\s*(rad/s|bit/s|ft|s)(?![\w/]))?")


def numbers(text: str) -> list[tuple[float, str]]:
    """``(value, unit)`` of every number in a printed sentence (the unicode minus read as '-')."""
    text = str(text).replace("\u2212", "-")
    out = []
    for m in _NUMBER.finditer(text):
        tail = text[m.end():m.end() + 1]
        if tail in ("i", "j"):                         # a complex entry: not a scalar quantity
            return []
        out.append((float(m.group(1)), m.group(2) or ""))
    return out


def relative_tolerance(tolerance: str, unit: str) -> float | None:
    """The relative tolerance a target states for a quantity of ``unit``: ``"1 %"`` → 0.01;
    ``"1 % on norms, 3 % on frequencies"`` (or ``"… on peaks, … on ω"``) → 0.03 for rad/s, else 0.01;
    None otherwise."""
    m = re.fullmatch(r"\s*(\d+(?:\.\d+)?)\s*% on (?:norms|peaks), (\d+(?:\.\d+)?)\s*% on (?:frequencies|ω)\s*",
                     tolerance)
    if m:
        return float(m.group(2 if unit == "rad/s" else 1)) / 100
    m = re.fullmatch(r"\s*(\d+(?:\.\d+)?)\s*%\s*", tolerance)
    return float(m.group(1)) / 100 if m else None


def values(outcome) -> list[dict[str, Any]]:
    """The numeric fields of an :class:`~meshflight.reproduce.Outcome` (see the module docstring)."""
    if outcome.numbers:
        return [dict(v, source="compute") for v in outcome.numbers]
    if outcome.error:
        return []
    ours, theirs = numbers(outcome.meshflight), numbers(outcome.target.thesis)
    if not ours or len(ours) != len(theirs) or any(a[1] != b[1] for a, b in zip(ours, theirs)):
        return []
    return [{"value": v, "thesis": t, "unit": u, "tolerance_rel": relative_tolerance(outcome.target.tolerance, u),
             "source": "text"} for (v, u), (t, _) in zip(ours, theirs)]
