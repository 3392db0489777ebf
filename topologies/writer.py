"""Writing a loaded diagram back as an explicit topology file (TOML text), with blocks added.

The topology layer reads and writes the TOML format; the CLI hands this
module what to change (``meshflight synthesize -o`` closes the controller
slot with an ``MJLSController`` block) and writes the text it returns.  The
document is the one the loader recorded (:class:`~.specs.Origin`: overrides
applied, a pattern expanded), so nothing is read from disk.
"""
from __future__ import annotations

import json
from typing import Any, Iterable

import numpy as np

from meshflight.components.errors import TopologyError

from .diagram import Diagram

__all__ = ["closed_document", "toml_text", "toml_value"]

#: top-level keys written before the blocks
HEADER_KEYS = ("name", "description", "sample_time", "t_final")


def toml_value(v: Any) -> str:
    """``v`` (a number, string, boolean, array, inline table or ndarray) as a TOML value.

    Parameters
    ----------
    v : object
        The value.

    Returns
    -------
    str

    Raises
    ------
    TypeError
        For a value TOML cannot hold.
    """
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return repr(float(v))
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, np.ndarray):
        return toml_value(v.tolist())
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {toml_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def closed_document(diagram: Diagram, *, params: dict[str, dict] | None = None, blocks: Iterable[dict] = (),
                    connections: Iterable[dict] = ()) -> dict:
    """The diagram's explicit document with block parameters changed and blocks and connections added.

    The ``[synthesis]`` and ``[formation]`` tables are left out (a closed slot
    is no slot; the formation names the old blocks); ``[analysis]`` is the
    diagram's :class:`~.specs.AnalysisSpec`.

    Parameters
    ----------
    diagram : Diagram
        A loaded diagram (``diagram.origin`` set by the loader).
    params : dict, optional
        ``{block name: {parameter: value}}`` merged into those blocks' ``params``.
    blocks : iterable of dict
        ``{"name", "type", "params"}`` tables appended to ``[[blocks]]``.
    connections : iterable of dict
        ``{"from", "to"}`` tables appended to ``[[connections]]``.

    Returns
    -------
    dict
        ``name``/``description``/``sample_time``/``t_final`` as loaded, ``blocks``,
        ``connections`` and ``analysis``.

    Raises
    ------
    TopologyError
        The diagram was not loaded from a topology, or ``params`` names a block it lacks.
    """
    if diagram.origin is None:
        raise TopologyError("this diagram keeps no loaded document (it was not loaded from a topology), so it "
                            "cannot be written back", file=diagram.source)
    doc = diagram.origin.explicit()
    out = {k: doc[k] for k in HEADER_KEYS if k in doc}
    out["blocks"] = [dict(b) for b in doc.get("blocks", [])]
    for name, changed in (params or {}).items():
        entry = next((b for b in out["blocks"] if b.get("name") == name), None)
        if entry is None:
            raise TopologyError(f"no block {name!r} in the diagram to change parameters of", file=diagram.source,
                                block=name)
        entry["params"] = dict(entry.get("params", {}), **changed)
    out["blocks"] += [dict(b) for b in blocks]
    out["connections"] = [dict(c) for c in doc.get("connections", [])] + [dict(c) for c in connections]
    table = diagram.analysis.as_table()
    if table:
        out["analysis"] = table
    return out


def toml_text(doc: dict, comments: Iterable[str] = ()) -> str:
    """TOML text of an explicit document from :func:`closed_document`.

    Parameters
    ----------
    doc : dict
        Top-level keys, ``blocks``, ``connections`` and optionally ``analysis``.
    comments : iterable of str
        Lines written first, each as a ``#`` comment.

    Returns
    -------
    str
        Ending in a newline; :func:`meshflight.topologies.load` reads it back.
    """
    lines = [f"# {c}" for c in comments]
    if lines:
        lines.append("")
    lines += [f"{k} = {toml_value(doc[k])}" for k in HEADER_KEYS if k in doc]
    for b in doc.get("blocks", []):
        lines += ["", "[[blocks]]", f"name = {toml_value(b['name'])}", f"type = {toml_value(b['type'])}"]
        if b.get("params"):
            lines.append(f"params = {toml_value(b['params'])}")
    for x in doc.get("connections", []):
        lines += ["", "[[connections]]", f"from = {toml_value(x['from'])}", f"to = {toml_value(x['to'])}"]
    if doc.get("analysis"):
        lines += ["", "[analysis]"] + [f"{k} = {toml_value(v)}" for k, v in doc["analysis"].items()]
    return "\n".join(lines) + "\n"
