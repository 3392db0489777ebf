"""Topology files (TOML): schema check, overrides, pattern expansion, Diagram construction.

Two forms, documented in ``docs/topology.md``:

* **explicit**: ``[[blocks]]`` (``name``, ``type``, ``params``) and
  ``[[connections]]`` (``from = "block.port"``, ``to = "block.port"``);
* **pattern**: a ``[pattern]`` table (``kind = "predecessor"`` …) with the
  shared ``[vehicle]`` and ``[controller]`` tables, expanded by
  :mod:`meshflight.topologies.patterns`.

Topology files are data: nothing in them is evaluated.
"""
from __future__ import annotations

import copy
import math
import os
import re
import tomllib
from typing import Any

from meshflight.components import block_type
from meshflight.components.errors import MeshflightError, TopologyError

from .diagram import Diagram, Formation

TOP_KEYS = {"name", "description", "sample_time", "t_final", "blocks", "connections", "analysis",
            "formation", "pattern", "vehicle", "controller", "leader", "leader_controller",
            "follower_controller", "channel", "reference", "disturbance", "seed", "synthesis"}


class _Lines:
    """Maps table/array entries of a TOML text to line numbers (tomllib keeps none)."""

    def __init__(self, text: str):
        self.text = text.splitlines()
        self._headers: dict[str, list[int]] = {}

    def array_item(self, array: str, index: int) -> int | None:
        if array not in self._headers:
            pat = re.compile(r"^\s*\[\[\s*" + re.escape(array) + r"\s*\]\]")
            self._headers[array] = [i for i, ln in enumerate(self.text, 1) if pat.match(ln)]
        hs = self._headers[array]
        return hs[index] if index < len(hs) else None

    def key_in_item(self, array: str, index: int, key: str) -> int | None:
        start = self.array_item(array, index)
        if start is None:
            return None
        pat = re.compile(r"^\s*" + re.escape(key) + r"\s*=|[{,]\s*" + re.escape(key) + r"\s*=")
        for i in range(start, len(self.text)):
            ln = self.text[i]
            if i > start - 1 and re.match(r"^\s*\[", ln) and i != start - 1:
                break
            if pat.search(ln):
                return i + 1
        return start

    def table_key(self, table: str, key: str) -> int | None:
        start = None
        for i, ln in enumerate(self.text, 1):
            if re.match(r"^\s*\[\s*" + re.escape(table) + r"\s*\]", ln):
                start = i
                break
        if start is None:
            for i, ln in enumerate(self.text, 1):
                if re.match(r"^\s*" + re.escape(table) + r"\.", ln) or re.match(r"^\s*" + re.escape(key) + r"\s*=", ln):
                    return i
            return None
        for i in range(start, len(self.text)):
            ln = self.text[i]
            if re.match(r"^\s*\[", ln):
                break
            if re.match(r"^\s*" + re.escape(key) + r"\s*=", ln):
                return i + 1
        return start


def parse_value(text: str) -> Any:
    """Parse the right-hand side of ``--set key=value`` as a TOML value (bare words are strings)."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        if re.fullmatch(r"[A-Za-z_][A-Za-z0-9_\-]*", text):
            return text
        raise MeshflightError(f"cannot read override value {text!r} as TOML (numbers, [lists], \"strings\")") from None


def parse_overrides(items: list[str] | None) -> dict[str, Any]:
    """Turn ``["vehicle.tau=0.2", ...]`` into ``{"vehicle.tau": 0.2, ...}``."""
    out = {}
    for it in items or []:
        if "=" not in it:
            raise MeshflightError(f"override {it!r} must read KEY=VALUE, e.g. vehicle.tau=0.2")
        k, v = it.split("=", 1)
        out[k.strip()] = parse_value(v.strip())
    return out


def apply_overrides(doc: dict, overrides: dict[str, Any], source: str | None) -> dict:
    """Apply dotted-key overrides to a parsed topology document (a deep copy is returned).

    ``vehicle.tau`` sets a key of a table; in explicit files ``NAME.param``
    sets a parameter of block ``NAME``.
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


def read_toml(path: str) -> tuple[dict, str]:
    """Read and parse a TOML file, turning syntax errors into :class:`TopologyError` with the line."""
    try:
        with open(path, "rb") as fh:
            raw = fh.read()
    except OSError as e:
        raise TopologyError(f"cannot read topology file: {e.strerror}", file=path) from None
    text = raw.decode("utf-8", errors="replace")
    try:
        return tomllib.loads(text), text
    except tomllib.TOMLDecodeError as e:
        m = re.search(r"line (\d+)", str(e))
        raise TopologyError(f"TOML syntax error: {e}", file=path, line=int(m.group(1)) if m else None) from None


def _check_finite(obj: Any, where: str, source: str | None, lines: _Lines) -> None:
    if isinstance(obj, float) and not math.isfinite(obj):
        m = re.match(r"(blocks|connections)\[(\d+)\]\.(?:params\.)?([A-Za-z_0-9]+)", where)
        line = lines.key_in_item(m.group(1), int(m.group(2)), m.group(3)) if m else lines.table_key(
            where.split(".")[0], where.split(".")[-1])
        raise TopologyError(f"{where} is not a finite number ({obj})", file=source, line=line)
    if isinstance(obj, dict):
        for k, v in obj.items():
            _check_finite(v, f"{where}.{k}" if where else k, source, lines)
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            _check_finite(v, f"{where}[{i}]" if where else f"[{i}]", source, lines)


def load(path: str | os.PathLike | None = None, overrides: dict[str, Any] | None = None, *,
         text: str | None = None) -> Diagram:
    """Load a topology file into a validated :class:`Diagram`.

    Parameters
    ----------
    path : str or path-like
        The TOML file (``.ssp``/``.ssd`` files are handed to :mod:`meshflight.fmus.ssp`).
    overrides : dict, optional
        Dotted keys and values, as from ``--set``: ``{"vehicle.tau": 0.2}``.
    text : str, optional
        TOML text to load instead of a file (``path`` is then only used in messages).

    Returns
    -------
    Diagram
        Built and validated.

    Raises
    ------
    TopologyError
        Naming the file, the line where it is known, the block and the port.
    """
    source = os.fspath(path) if path is not None else "<string>"
    if text is None and source.lower().endswith((".ssp", ".ssd")):
        from meshflight.fmus.ssp import load_ssp
        return load_ssp(source, overrides=overrides)
    if text is None:
        doc, text = read_toml(source)
    else:
        try:
            doc = tomllib.loads(text)
        except tomllib.TOMLDecodeError as e:
            m = re.search(r"line (\d+)", str(e))
            raise TopologyError(f"TOML syntax error: {e}", file=source, line=int(m.group(1)) if m else None) from None
    lines = _Lines(text)
    try:
        doc = apply_overrides(doc, overrides or {}, source)
        _check_finite(doc, "", source, lines)
        unknown = sorted(set(doc) - TOP_KEYS)
        if unknown:
            raise TopologyError(f"unknown top-level key {unknown[0]!r} (allowed: {', '.join(sorted(TOP_KEYS))})",
                                line=lines.table_key(unknown[0], unknown[0]))
        if "pattern" in doc:
            from .patterns import expand
            doc = expand(doc, source)
        d = build_explicit(doc, source, lines)
    except MeshflightError as e:
        raise e.with_file(source) from None
    return d


def _number(doc: dict, key: str, default, source, lines) -> float | None:
    v = doc.get(key, default)
    if v is None:
        return None
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise TopologyError(f"{key} must be a number, got {v!r}", file=source, line=lines.table_key(key, key))
    if not math.isfinite(v) or v <= 0:
        raise TopologyError(f"{key} must be a positive number, got {v!r}", file=source,
                            line=lines.table_key(key, key))
    return float(v)


def build_explicit(doc: dict, source: str | None, lines: _Lines | None = None) -> Diagram:
    """Build a Diagram from the explicit form (``[[blocks]]`` + ``[[connections]]``)."""
    lines = lines or _Lines("")
    d = Diagram(sample_time=_number(doc, "sample_time", 0.01, source, lines),
                t_final=_number(doc, "t_final", None, source, lines),
                name=str(doc.get("name", os.path.splitext(os.path.basename(source or "diagram"))[0])),
                source=source)
    blocks = doc.get("blocks", [])
    if not isinstance(blocks, list) or not blocks:
        raise TopologyError("a topology needs [[blocks]] (or a [pattern])", file=source)
    for i, b in enumerate(blocks):
        line = lines.array_item("blocks", i) if not b.get("_line") else b["_line"]
        if not isinstance(b, dict) or "name" not in b or "type" not in b:
            raise TopologyError(f"block #{i + 1} needs 'name' and 'type'", file=source, line=line)
        extra = sorted(set(b) - {"name", "type", "params", "_line"})
        if extra:
            raise TopologyError(f"block {b['name']!r}: unknown key {extra[0]!r} (use params = {{...}})",
                                file=source, line=line, block=b["name"])
        try:
            cls = block_type(b["type"]) if b["type"] != "FMU" else _fmu_type()
        except MeshflightError as e:
            raise TopologyError(f"block {b['name']!r}: {e.detail}", file=source,
                                line=lines.key_in_item("blocks", i, "type") or line, block=b["name"]) from None
        params = b.get("params", {})
        if not isinstance(params, dict):
            raise TopologyError(f"block {b['name']!r}: params must be a table", file=source, line=line,
                                block=b["name"])
        try:
            if b["type"] == "FMU":
                params = dict(params)
                if "path" in params and source and not os.path.isabs(params["path"]):
                    params["path"] = os.path.join(os.path.dirname(os.path.abspath(source)), params["path"])
            blk = cls(b["name"], **params)
        except MeshflightError as e:
            bad = re.search(r"parameter '([^']+)'", e.detail)
            ln = lines.key_in_item("blocks", i, bad.group(1)) if bad else None
            raise TopologyError(e.detail, file=source, line=ln or line, block=b["name"]) from None
        except TypeError as e:
            raise TopologyError(f"block {b['name']!r}: {e}", file=source, line=line, block=b["name"]) from None
        d.add(blk, line=line)
    for i, c in enumerate(doc.get("connections", [])):
        line = c.get("_line") or lines.key_in_item("connections", i, "to")
        if not isinstance(c, dict) or "from" not in c or "to" not in c:
            raise TopologyError(f"connection #{i + 1} needs 'from' and 'to'", file=source, line=line)
        tos = c["to"] if isinstance(c["to"], list) else [c["to"]]
        for to in tos:
            d.connect(c["from"], to, line=line)
    d.analysis = dict(doc.get("analysis", {}))
    syn = doc.get("synthesis")
    if syn is not None:
        if not isinstance(syn, dict):
            raise TopologyError("[synthesis] must be a table with 'controls' and 'measurements'", file=source)
        d.synthesis = dict(syn)
        for ref in syn.get("controls", []):
            b, _, port = str(ref).partition(".")
            if b not in d.blocks or port not in d.blocks[b].inputs:
                raise TopologyError(f"[synthesis] control {ref!r} is not an input port of the diagram "
                                    "(the open slot the controller will drive)", file=source,
                                    line=lines.table_key("synthesis", "controls"), block=b, port=port)
            if (b, port) in d.connections:
                raise TopologyError(f"[synthesis] control {ref!r} is connected; the controller slot must be left open",
                                    file=source, line=lines.table_key("synthesis", "controls"), block=b, port=port)
            d.open_inputs.add((b, port))
    d.meta = {k: doc[k] for k in ("description", "seed") if k in doc}
    d.meta["document"] = doc
    f = doc.get("formation")
    if isinstance(f, dict):
        d.formation = Formation(kind=f.get("kind", "string"), pattern=f.get("pattern", ""),
                                leader=dict(f.get("leader", {})), followers=list(f.get("followers", [])),
                                info=dict(f.get("info", {})))
    d.build()
    return d


def _fmu_type():
    from meshflight.fmus.block import FmuBlock
    return FmuBlock
