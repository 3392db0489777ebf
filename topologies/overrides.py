"""``--set KEY=VALUE`` overrides: parsing the values and applying dotted keys to a topology document."""
from __future__ import annotations

import copy
import re
import tomllib
from typing import Any

from meshflight.components.errors import MeshflightError, TopologyError
from meshflight.components.limits import limits

from .schema import check_depth, short

__all__ = ["apply_overrides", "parse_overrides", "parse_value"]


def parse_value(text: str) -> Any:
    """Parse the right-hand side of ``--set key=value`` as a TOML value (bare words are strings)."""
    if len(text) > limits().max_file_bytes:
        raise TopologyError(f"override value has {len(text)} characters (limit max_file_bytes)")
    try:
        value = tomllib.loads(f"v = {text}")["v"]
        check_depth(value, None)
        return value
    except tomllib.TOMLDecodeError:
        pass
    except ValueError as e:  # an integer beyond str -> int's digit limit
        raise TopologyError(f"override value is out of range ({str(e).split(':')[0]})") from None
    except RecursionError:
        raise TopologyError("override value is nested too deeply") from None
    if re.fullmatch(r"[A-Za-z_][A-Za-z0-9_\-]*", text):
        return text
    raise MeshflightError(f"cannot read override value {short(text)} as TOML (numbers, [lists], \"strings\")")


def parse_overrides(items: list[str] | None) -> dict[str, Any]:
    """Turn ``["vehicle.tau=0.2", ...]`` into ``{"vehicle.tau": 0.2, ...}``.

    Parameters
    ----------
    items : list of str or None
        ``KEY=VALUE`` strings, as given to ``--set``.

    Returns
    -------
    dict
    """
    out = {}
    for it in items or []:
        if "=" not in it:
            raise MeshflightError(f"override {short(it)} must read KEY=VALUE, e.g. vehicle.tau=0.2")
        k, v = it.split("=", 1)
        try:
            out[k.strip()] = parse_value(v.strip())
        except MeshflightError as e:
            raise TopologyError(f"--set {k.strip()[:80]}: {e.detail}") from None
    return out


def apply_overrides(doc: dict, overrides: dict[str, Any], source: str | None) -> dict:
    """Apply dotted-key overrides to a parsed topology document (a deep copy is returned).

    ``vehicle.tau`` sets a key of a table; in explicit files ``NAME.param``
    sets a parameter of block ``NAME``.

    Parameters
    ----------
    doc : dict
        The parsed document.
    overrides : dict
        Dotted keys and values (:func:`parse_overrides`).
    source : str or None
        File name for error messages.

    Returns
    -------
    dict
    """
    doc = copy.deepcopy(doc)
    for key, value in overrides.items():
        parts = key.split(".")
        if not all(parts):
            raise TopologyError(f"override key {key!r} is malformed", file=source)
        blocks = {b.get("name"): b for b in doc.get("blocks", []) if isinstance(b, dict)}
        if parts[0] in blocks and parts[0] not in doc:
            target = blocks[parts[0]].setdefault("params", {})
            parts = parts[1:]
            if not parts:
                raise TopologyError(f"override {key!r} names a block but no parameter", file=source, block=key)
        else:
            target = doc
            if parts[0] not in doc and len(parts) > 1:
                known = sorted(k for k, v in doc.items() if isinstance(v, dict)) + sorted(blocks)
                raise TopologyError(f"override {key!r}: no table or block named {parts[0]!r} "
                                    f"(tables and blocks: {', '.join(map(str, known))})", file=source)
        for p in parts[:-1]:
            nxt = target.get(p)
            if nxt is None:
                nxt = target[p] = {}
            if not isinstance(nxt, dict):
                raise TopologyError(f"override {key!r}: {p!r} is not a table", file=source)
            target = nxt
        target[parts[-1]] = value
    return doc
