"""Strictness rules every topology document passes before anything is built from it.

Checked on the parsed TOML (and on ``--set`` overrides) without recursion, so a
hostile file cannot raise ``RecursionError``, ``OverflowError`` or hang:

* nesting of arrays and tables is at most ``max_depth`` levels;
* integers lie within ±``max_int`` (2^53, exact as floats); a 400-digit
  ``tau`` is an error, not an ``OverflowError``;
* floats are finite and not subnormal (|x| ≥ 2.2e-308 or exactly 0): a
  subnormal coefficient only ever comes from a typo and overflows when divided by;
* booleans are not numbers: an array mixing ``true``/``false`` with numbers is an error;
* arrays hold at most ``max_size`` entries.

The limits are those of :mod:`meshflight.components.limits`; the rules are
documented in ``docs/topology.md`` ("Strictness" and "Limits").
"""
from __future__ import annotations

import difflib
import math
import sys
from typing import Any, Iterable

from meshflight.components.base import _short
from meshflight.components.limits import limits
from meshflight.components.errors import TopologyError


def suggest(word: Any, choices: Iterable[str]) -> str:
    """`` (did you mean 'x'?)`` when a close match exists, else ``""``."""
    if not isinstance(word, str):
        return ""
    m = difflib.get_close_matches(word, [str(c) for c in choices], n=1, cutoff=0.6)
    return f" (did you mean {m[0]!r}?)" if m else ""


def unknown_key(what: str, key: Any, allowed: Iterable[str]) -> str:
    allowed = sorted(allowed)
    return f"{what}: unknown key {key!r}{suggest(key, allowed)}; allowed: {', '.join(allowed)}"


def kind_name(v: Any) -> str:
    if isinstance(v, bool):
        return "a boolean"
    if isinstance(v, int):
        return "an integer"
    if isinstance(v, float):
        return "a number"
    if isinstance(v, str):
        return "a string"
    if isinstance(v, list):
        return "an array"
    if isinstance(v, dict):
        return "a table"
    return type(v).__name__


def short(v: Any, n: int = 40) -> str:
    """A repr of ``v`` that stays short (and never converts a huge int to decimal)."""
    return _short(v, n, kind_name)


def _describe(path: list, doc: dict) -> tuple[str, str | None]:
    """Say where ``path`` is in words: ``parameter 'tau' of block 'v1'`` or ``[pattern] spacing``."""
    block = None
    if len(path) >= 2 and path[0] == "blocks" and isinstance(path[1], int):
        blocks = doc.get("blocks")
        b = blocks[path[1]] if isinstance(blocks, list) and path[1] < len(blocks) else None
        name = b.get("name") if isinstance(b, dict) and isinstance(b.get("name"), str) else None
        block = name
        head = f"block {name!r}" if name else f"block #{path[1] + 1}"
        rest = path[2:]
        if len(rest) >= 2 and rest[0] == "params":
            return f"parameter {rest[1]!r}" + "".join(f"[{p}]" for p in rest[2:]) + f" of {head}", block
        return head + "".join(f".{p}" if isinstance(p, str) else f"[{p}]" for p in rest), block
    if path and isinstance(path[0], str):
        s = path[0] if len(path) == 1 else f"[{path[0]}] " + ".".join(str(p) for p in path[1:] if isinstance(p, str))
        s += "".join(f"[{p}]" for p in path[1:] if isinstance(p, int))
        return s, None
    return "value", None


def line_of(path: list, lines) -> int | None:
    """Best-effort line of ``path`` in the TOML text (tomllib keeps none)."""
    if lines is None or not path:
        return None
    keys = [p for p in path if isinstance(p, str)]
    if path[0] in ("blocks", "connections") and len(path) >= 2 and isinstance(path[1], int):
        key = keys[-1] if len(keys) > 1 else None
        return lines.key_in_item(path[0], path[1], key) if key else lines.array_item(path[0], path[1])
    return lines.table_key(keys[0], keys[-1]) if keys else None


def check_depth(obj: Any, source: str | None) -> None:
    """Reject documents nested deeper than ``max_depth`` (iteratively, before anything recurses)."""
    limit = limits().max_depth
    stack = [(obj, 0)]
    while stack:
        v, depth = stack.pop()
        if depth > limit:
            raise TopologyError(f"arrays and tables are nested more than {limit} levels deep "
                                "(limit max_depth, see docs/topology.md)", file=source)
        if isinstance(v, dict):
            stack.extend((x, depth + 1) for x in v.values())
        elif isinstance(v, list):
            stack.extend((x, depth + 1) for x in v)


def check_values(doc: dict, source: str | None, lines=None) -> None:
    """Apply the strictness rules of this module to every value of ``doc``."""
    lim = limits()
    stack: list[tuple[Any, list]] = [(doc, [])]
    while stack:
        v, path = stack.pop()
        problem = None
        if isinstance(v, bool):
            pass
        elif isinstance(v, int):
            if abs(v) > lim.max_int:
                problem = f"{short(v)} is out of range (integers must lie within ±2^53; limit max_int)"
        elif isinstance(v, float):
            if not math.isfinite(v):
                problem = f"not a finite number ({v})"
            elif v != 0.0 and abs(v) < sys.float_info.min:
                problem = f"{v!r} is subnormal (a nonzero number must be at least {sys.float_info.min:.3g} in size)"
        elif isinstance(v, list):
            if len(v) > lim.max_size:
                problem = f"{len(v)} entries (limit max_size = {lim.max_size})"
            elif any(isinstance(x, bool) for x in v) and any(
                    isinstance(x, (int, float)) and not isinstance(x, bool) for x in v):
                problem = (f"booleans mixed with numbers ({short(v)}); booleans are not numbers, "
                           "write 0 or 1")
            else:
                stack.extend((x, path + [i]) for i, x in reversed(list(enumerate(v))))
        elif isinstance(v, dict):
            stack.extend((x, path + [k]) for k, x in reversed(list(v.items())))
        if problem:
            where, block = _describe(path, doc)
            raise TopologyError(f"{where}: {problem}", file=source, line=line_of(path, lines), block=block)


def expect(value: Any, kinds: type | tuple, what: str, source: str | None, line: int | None = None,
           block: str | None = None) -> Any:
    """Return ``value`` if it is one of ``kinds`` (booleans never count as numbers), else raise."""
    ok = isinstance(value, kinds) and not (isinstance(value, bool) and bool not in (
        kinds if isinstance(kinds, tuple) else (kinds,)))
    if not ok:
        names = {str: "a string", dict: "a table", list: "an array", int: "an integer", float: "a number",
                 bool: "true or false"}
        want = " or ".join(names.get(k, k.__name__) for k in (kinds if isinstance(kinds, tuple) else (kinds,)))
        raise TopologyError(f"{what} must be {want}, got {kind_name(value)} ({short(value)})", file=source,
                            line=line, block=block)
    return value
