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

import math
import os
import re
import tomllib
from typing import Any, Callable

from meshflight.components import block_type
from meshflight.components.errors import MeshflightError, TopologyError

from meshflight.components.limits import limits

from .diagram import Diagram
from .specs import Origin
from .overrides import apply_overrides, parse_overrides, parse_value  # noqa: F401  (re-exported)
from .sections import ANALYSIS_KEYS, FORMATION_KEYS, _analysis, _formation, _synthesis  # noqa: F401
from .schema import check_depth, check_values, expect, kind_name, short, unknown_key

TOP_KEYS = {"name", "description", "sample_time", "t_final", "blocks", "connections", "analysis",
            "formation", "pattern", "vehicle", "controller", "leader", "leader_controller",
            "follower_controller", "channel", "reference", "synthesis"}
PATTERN_TABLES = ("vehicle", "controller", "leader", "leader_controller", "follower_controller", "channel",
                  "reference")
CONNECTION_KEYS = {"from", "to"}


# File formats and block types that layers above the loader contribute: the FMI/SSP
# layer (meshflight.fmus) registers ".ssp"/".ssd" and the "FMU" block type when it is
# imported, and the public face imports it before handing out ``load``.  The loader
# itself imports no layer above it.
_FILE_LOADERS: dict[str, Callable[..., Diagram]] = {}
_BLOCK_TYPES: dict[str, Callable[[], type]] = {}
_PROVIDERS = {".ssp": "meshflight.fmus", ".ssd": "meshflight.fmus", "FMU": "meshflight.fmus"}


def register_file_loader(suffixes: str | tuple[str, ...], loader: Callable[..., Diagram]) -> None:
    """Make :func:`load` hand files ending in ``suffixes`` (case-insensitive) to ``loader``.

    ``loader(path, overrides=...)`` returns a validated :class:`Diagram`.
    """
    for suffix in (suffixes,) if isinstance(suffixes, str) else suffixes:
        _FILE_LOADERS[suffix.lower()] = loader


def register_block_type(name: str, resolve: Callable[[], type]) -> None:
    """Make ``type = name`` in ``[[blocks]]`` build the class ``resolve()`` returns.

    ``resolve`` is called on first use, so a provider can defer its heavy imports.
    """
    _BLOCK_TYPES[name] = resolve


def _file_loader(source: str) -> Callable[..., Diagram] | None:
    _, suffix = os.path.splitext(source.lower())
    if suffix in _FILE_LOADERS:
        return _FILE_LOADERS[suffix]
    if suffix in _PROVIDERS:
        raise TopologyError(f"no loader is registered for {suffix} files (import {_PROVIDERS[suffix]})",
                            file=source)
    return None


def _block_class(name: str) -> type:
    if name in _BLOCK_TYPES:
        return _BLOCK_TYPES[name]()
    if name in _PROVIDERS:
        raise MeshflightError(f"block type {name!r} is not registered (import {_PROVIDERS[name]})")
    return block_type(name)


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

    def table_line(self, table: str) -> int | None:
        """The line of the ``[table]`` header (or of its first dotted ``table.key``), None if the text has neither."""
        for i, ln in enumerate(self.text, 1):
            if re.match(r"^\s*\[\s*" + re.escape(table) + r"\s*\]", ln) or re.match(r"^\s*" + re.escape(table) + r"\.", ln):
                return i
        return None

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


def parse_toml(text: str, source: str | None) -> dict:
    """Parse TOML text; every failure of the parser is a :class:`TopologyError` with the line."""
    cap = limits().max_file_bytes
    if len(text) > cap:
        raise TopologyError(f"topology text has {len(text)} characters (limit max_file_bytes = {cap})", file=source)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:   # the parser's own message ("... (at line 3, column 7)")
        m = re.search(r"line (\d+)", str(e))
        raise TopologyError(f"TOML syntax error: {e}", file=source, line=int(m.group(1)) if m else None) from None
    except ValueError as e:  # an integer beyond Python's digit limit for str -> int
        m = re.search(r"\d{4000,}", text)
        line = text.count("\n", 0, m.start()) + 1 if m else None
        raise TopologyError(f"number out of range ({str(e).split(':')[0]}); integers must lie within ±2^53",
                            file=source, line=line) from None
    except RecursionError:
        raise TopologyError(f"arrays and tables are nested too deeply (limit max_depth = {limits().max_depth})",
                            file=source) from None


def read_toml(path: str) -> tuple[dict, str]:
    """Read and parse a TOML file, turning syntax errors into :class:`TopologyError` with the line.

    Only regular files are read (a FIFO or ``/dev/zero`` would block or never end), and only up to
    the ``max_file_bytes`` limit.
    """
    import stat
    cap = limits().max_file_bytes
    try:
        st = os.stat(path)
        if stat.S_ISDIR(st.st_mode):
            raise TopologyError("is a directory, not a topology file", file=path)
        if not stat.S_ISREG(st.st_mode):
            raise TopologyError("is not a regular file (a pipe or device cannot be a topology)", file=path)
        if st.st_size > cap:
            raise TopologyError(f"topology file has {st.st_size} bytes (limit max_file_bytes = {cap}; raise it "
                                "with MESHFLIGHT_MAX_FILE_BYTES)", file=path)
        with open(path, "rb") as fh:
            raw = fh.read(cap + 1)
    except OSError as e:
        raise TopologyError(f"cannot read topology file: {e.strerror or e}", file=path) from None
    except ValueError as e:  # an embedded NUL in the path
        raise TopologyError(f"cannot read topology file: {e}", file=repr(path)) from None
    if len(raw) > cap:
        raise TopologyError(f"topology file is larger than max_file_bytes = {cap}", file=path)
    text = raw.decode("utf-8", errors="replace")
    return parse_toml(text, path), text


def load(path: str | os.PathLike | None = None, overrides: dict[str, Any] | None = None, *,
         text: str | None = None) -> Diagram:
    """Load a topology file into a validated :class:`Diagram`.

    Parameters
    ----------
    path : str or path-like
        The TOML file (a file whose suffix has a registered loader, such as ``.ssp``/``.ssd``
        from :mod:`meshflight.fmus`, is handed to that loader).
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
    source = _checked_source(path, text, overrides)
    if text is None and (file_loader := _file_loader(source)) is not None:
        return _load_with(file_loader, source, overrides)
    if text is None:
        doc, text = read_toml(source)
    else:
        doc = parse_toml(text, source)
    lines = _Lines(text)
    try:
        check_depth(doc, source)
        check_depth(overrides or {}, source)
        patterned, explicit, later = _expanded(doc, overrides or {}, source, lines)
        # the origin is kept for re-building the diagram (topologies.rebuild)
        d = build_explicit(explicit, source, lines, origin=Origin.of(explicit, patterned, later))
    except MeshflightError as e:
        if e.line is None and e.where is not None:  # ("pattern", "lambda"): the line of that key
            e.line = lines.table_key(*e.where)
        raise e.with_file(source) from None
    except RecursionError:
        raise TopologyError("the document is nested too deeply", file=source) from None
    return d


def _checked_source(path, text, overrides) -> str:
    """The source name of a :func:`load` call, its arguments checked (TopologyError if unusable)."""
    if path is not None and not isinstance(path, (str, os.PathLike)):
        raise TopologyError(f"topology path must be a string or path, got {kind_name(path)} ({short(path)})")
    if text is not None and not isinstance(text, str):
        raise TopologyError(f"topology text must be a string, got {kind_name(text)}")
    source = os.fspath(path) if path is not None else "<string>"
    if not isinstance(source, str):
        raise TopologyError(f"topology path must be text, got {kind_name(source)} ({short(source)})")
    if overrides is not None:
        if not isinstance(overrides, dict):
            raise TopologyError(f"overrides must be a dict of dotted keys and values, got {kind_name(overrides)}",
                                file=source)
        bad = [k for k in overrides if not isinstance(k, str)]
        if bad:
            raise TopologyError(f"override key {short(bad[0])} must be a string such as 'vehicle.tau'", file=source)
    return source


def _load_with(file_loader: Callable[..., Diagram], source: str, overrides) -> Diagram:
    """A file of a registered suffix (.ssp, .ssd) through its loader; a damaged file is one TopologyError."""
    try:
        return file_loader(source, overrides=overrides)
    except (MeshflightError, KeyboardInterrupt, MemoryError):
        raise
    except Exception as e:  # a damaged archive or XML document is the user's file: one line, exit 2
        first = (str(e).splitlines() or [""])[0][:200]
        raise TopologyError(f"cannot read this {os.path.splitext(source)[1]} file ({type(e).__name__}: {first})",
                            file=source, line=getattr(e, "lineno", None)) from None


def _expanded(doc: dict, overrides: dict, source: str, lines: "_Lines") -> tuple[dict | None, dict, dict]:
    """The document with its overrides applied, checked, and its [pattern] expanded to the explicit form.

    Returns the patterned document (None without a [pattern]), the explicit one, and the overrides of
    blocks the pattern generated (applied to the explicit document after expansion).
    """
    # in a patterned file, ``NAME.param`` may set a parameter of a block the pattern generates
    # (``--set ch_v3.p=0.5``): those keys wait until the pattern is expanded
    later = ({k: v for k, v in overrides.items()
              if "." in k and k.split(".")[0] not in doc and k.split(".")[0] not in TOP_KEYS}
             if "pattern" in doc else {})
    doc = apply_overrides(doc, {k: v for k, v in overrides.items() if k not in later}, source)
    check_values(doc, source, lines)
    unknown = sorted(set(doc) - TOP_KEYS)
    if unknown:
        hint = ("; the seed of the loss process is an argument: run --seed N or simulate(d, seed=N)"
                if unknown[0] == "seed" else "")
        raise TopologyError(unknown_key("top level", unknown[0], TOP_KEYS) + hint,
                            line=lines.table_key(unknown[0], unknown[0]))
    if "pattern" in doc:
        from .patterns import expand
        return doc, apply_overrides(expand(doc, source), later, source), later
    stray = [k for k in PATTERN_TABLES if k in doc]
    if stray:
        raise TopologyError(f"[{stray[0]}] is only read by a [pattern]; an explicit file lists its blocks "
                            "in [[blocks]]", line=lines.table_key(stray[0], stray[0]))
    return None, doc, {}


def _number(doc: dict, key: str, default, source, lines) -> float | None:
    v = doc.get(key, default)
    if v is None:
        return None
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise TopologyError(f"{key} must be a number, got {v!r}", file=source, line=lines.table_key(key, key))
    if not math.isfinite(v) or v <= 0:
        raise TopologyError(f"{key} must be a positive number, got {v!r}", file=source,
                            line=lines.table_key(key, key))
    if key == "sample_time" and v < limits().min_sample_time:
        raise TopologyError(f"sample_time {v!r} s is below the limit min_sample_time = {limits().min_sample_time:g} s",
                            file=source, line=lines.table_key(key, key))
    return float(v)


def build_explicit(doc: dict, source: str | None, lines: _Lines | None = None, origin: Origin | None = None) -> Diagram:
    """Build a Diagram from the explicit form (``[[blocks]]`` + ``[[connections]]``).

    ``origin`` is what the diagram records as built from (default: ``doc`` alone).
    """
    lines = lines or _Lines("")
    d = Diagram(sample_time=_number(doc, "sample_time", 0.01, source, lines),
                t_final=_number(doc, "t_final", None, source, lines),
                name=expect(doc.get("name", os.path.splitext(os.path.basename(source or "diagram"))[0]), str,
                            "name", source, lines.table_key("name", "name")),
                source=source)
    for key in ("description",):
        if key in doc:
            expect(doc[key], str, key, source, lines.table_key(key, key))
    blocks = doc.get("blocks", [])
    if not isinstance(blocks, list):
        raise TopologyError(f"blocks must be an array of tables ([[blocks]]), got {kind_name(blocks)}",
                            file=source, line=lines.table_key("blocks", "blocks"))
    if not blocks:
        raise TopologyError("a topology needs [[blocks]] (or a [pattern])", file=source)
    cap = limits().max_blocks
    if len(blocks) > cap:
        raise TopologyError(f"the diagram has {len(blocks)} blocks (limit max_blocks = {cap}; raise it with "
                            "--max-blocks or MESHFLIGHT_MAX_BLOCKS)", file=source)
    for i, b in enumerate(blocks):
        _add_block(d, i, b, source, lines)
    _add_connections(d, doc.get("connections", []), source, lines)
    d.analysis = _analysis(doc.get("analysis", {}), d, source, lines)
    syn = doc.get("synthesis")
    if syn is not None:
        d.synthesis = _synthesis(syn, d, source, lines)
    d.meta = {k: doc[k] for k in ("description",) if k in doc}
    d.origin = origin if origin is not None else Origin.of(doc)
    f = doc.get("formation")
    if f is not None:
        d.formation = _formation(f, d, source, lines)
    d.build()
    return d


def _add_block(d: Diagram, i: int, b: Any, source: str | None, lines: _Lines) -> None:
    """Block #i+1 of ``[[blocks]]`` checked, constructed from its type and parameters, and added to ``d``."""
    if not isinstance(b, dict):
        raise TopologyError(f"block #{i + 1} must be a table with 'name' and 'type', got {kind_name(b)} "
                            f"({short(b)})", file=source, line=lines.array_item("blocks", i))
    line = b.get("_line") or lines.array_item("blocks", i)
    if "name" not in b or "type" not in b:
        raise TopologyError(f"block #{i + 1} needs 'name' and 'type'", file=source, line=line)
    expect(b["name"], str, f"block #{i + 1}: name", source, lines.key_in_item("blocks", i, "name") or line)
    expect(b["type"], str, f"block {b['name']!r}: type", source,
           lines.key_in_item("blocks", i, "type") or line, block=b["name"])
    extra = sorted(set(b) - {"name", "type", "params", "_line"})
    if extra:
        raise TopologyError(unknown_key(f"block {b['name']!r}", extra[0], {"name", "type", "params"}) +
                            " (block parameters go in params = {...})",
                            file=source, line=line, block=b["name"])
    try:
        cls = _block_class(b["type"])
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
            if isinstance(params.get("path"), str):
                _check_archive(params["path"], b["name"])
        blk = cls(b["name"], **params)
    except MeshflightError as e:     # a fault in a parameter says which (where = ("params", name))
        ln = lines.key_in_item("blocks", i, e.where[1]) if e.where and e.where[0] == "params" else None
        raise TopologyError(e.detail, file=source, line=ln or line, block=b["name"], where=e.where) from None
    except TypeError as e:
        raise TopologyError(f"block {b['name']!r}: {e}", file=source, line=line, block=b["name"]) from None
    except Exception as e:  # a damaged FMU archive is the user's file, not our bug: one line, exit 2
        if b["type"] != "FMU":
            raise
        first = (str(e).splitlines() or [""])[0][:200]
        raise TopologyError(f"block {b['name']!r}: cannot load the FMU ({type(e).__name__}: {first})",
                            file=source, line=lines.key_in_item("blocks", i, "path") or line,
                            block=b["name"]) from None
    d.add(blk, line=line)


def _add_connections(d: Diagram, conns: Any, source: str | None, lines: _Lines) -> None:
    """Every ``[[connections]]`` entry (one source, one or several destinations) checked and wired in ``d``."""
    if not isinstance(conns, list):
        raise TopologyError(f"connections must be an array of tables ([[connections]]), got {kind_name(conns)} "
                            f"({short(conns)})", file=source, line=lines.table_key("connections", "connections"))
    for i, c in enumerate(conns):
        if not isinstance(c, dict):
            raise TopologyError(f"connection #{i + 1} must be a table with 'from' and 'to', got {kind_name(c)} "
                                f"({short(c)})", file=source, line=lines.array_item("connections", i))
        line = c.get("_line") or lines.key_in_item("connections", i, "to")
        extra = sorted(set(c) - CONNECTION_KEYS - {"_line"})
        if extra:
            raise TopologyError(unknown_key(f"connection #{i + 1}", extra[0], CONNECTION_KEYS), file=source,
                                line=lines.key_in_item("connections", i, extra[0]) or line)
        if "from" not in c or "to" not in c:
            raise TopologyError(f"connection #{i + 1} needs 'from' and 'to'", file=source, line=line)
        expect(c["from"], str, f"connection #{i + 1}: from", source, line)
        tos = c["to"] if isinstance(c["to"], list) else [c["to"]]
        for to in tos:
            expect(to, str, f"connection #{i + 1}: to", source, line)
            d.connect(c["from"], to, line=line)


def _check_archive(path: str, block: str) -> None:
    """Refuse an FMU whose zip entries would land outside its extraction folder (absolute, ``..``, ``\\``)."""
    import zipfile
    if not zipfile.is_zipfile(path):
        return  # a folder or a missing file: the FMU block says what is wrong
    with zipfile.ZipFile(path) as z:
        for name in z.namelist():
            parts = name.replace("\\", "/").split("/")
            if (name.startswith(("/", "\\")) or "\\" in name or ".." in parts
                    or re.match(r"^[A-Za-z]:", name)):
                raise TopologyError(f"block {block!r}: FMU archive {os.path.basename(path)!r} has an illegal entry "
                                    f"{name!r} (absolute, '..' or backslash paths would land outside the FMU)")
