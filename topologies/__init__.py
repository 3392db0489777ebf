"""Topology files, the Diagram they describe, and the pattern generators.

The shipped topologies (``thesis/*.toml``, ``examples/*.toml``) are package
data; :func:`path` finds one by its relative name, :func:`shipped` lists them
with their descriptions and :func:`resolve` turns a command-line TOPO (a path
or a bundled name such as ``thesis/ch2_predecessor``) into a file.
"""
from __future__ import annotations

import difflib
import glob
import os

from .diagram import Diagram, Formation
from .loader import load, parse_overrides, apply_overrides
from .specs import AnalysisSpec, OutputSpec, SynthesisSpec
# Importing the package registers every pattern generator, as importing meshflight.components
# registers every block: the mesh (Chapter 3) and UAV (Chapter 6) patterns build on the helpers
# of patterns.py, which therefore cannot import them itself without an import cycle.
from . import patterns_mesh, patterns_uav  # noqa: F401

HERE = os.path.dirname(os.path.abspath(__file__))
#: folders of the package that hold shipped topologies
SHIPPED_FOLDERS = ("thesis", "examples")


def _bundled_file(name: str) -> str | None:
    """The file of a bundled name (``thesis/ch2_predecessor`` or ``...toml``), or None."""
    rel = name.replace("\\", "/").strip()
    if rel.startswith("topologies/"):   # the repository's spelling works from any folder too
        rel = rel[len("topologies/"):]
    if not rel.endswith(".toml"):
        rel += ".toml"
    parts = rel.split("/")
    if len(parts) != 2 or parts[0] not in SHIPPED_FOLDERS or parts[1] in ("", ".toml") \
            or any(p in ("", ".", "..") for p in parts):
        return None
    p = os.path.join(HERE, *parts)
    return p if os.path.isfile(p) else None


def _description(file: str) -> str:
    """The file's ``description`` key, else its title's first comment line."""
    import tomllib
    comment = ""
    with open(file, encoding="utf-8") as fh:
        text = fh.read()
    for line in text.splitlines():
        if line.startswith("#"):
            comment = line.lstrip("#").strip()
            break
    try:
        desc = tomllib.loads(text).get("description")
    except tomllib.TOMLDecodeError:
        desc = None
    return desc.strip() if isinstance(desc, str) and desc.strip() else comment


def shipped() -> list[tuple[str, str]]:
    """The shipped topologies as ``(name, description)``, e.g. ``("thesis/ch2_predecessor", "6 cars ...")``.

    Returns
    -------
    list of (str, str)
        Sorted by folder then file; ``name`` is what every command accepts as TOPO.
    """
    out = []
    for folder in SHIPPED_FOLDERS:
        for f in sorted(glob.glob(os.path.join(HERE, folder, "*.toml"))):
            out.append((f"{folder}/{os.path.splitext(os.path.basename(f))[0]}", _description(f)))
    return out


def resolve(topology: str) -> str:
    """The file a command-line TOPO names: an existing path wins, else a bundled name.

    Parameters
    ----------
    topology : str
        A path (``my/follow.toml``, ``x.ssp``) or a shipped name (``thesis/ch2_predecessor``,
        with or without ``.toml``; ``topologies/thesis/ch2_predecessor.toml`` works too, and so does the
        bare ``ch2_predecessor`` when exactly one shipped folder holds that file).

    Returns
    -------
    str
        The path to load.

    Raises
    ------
    TopologyError
        Neither a file nor a shipped name; the message lists the nearest shipped names.
    """
    if os.path.exists(topology):
        return topology
    found = _bundled_file(topology)
    if found:
        return found
    if "/" not in topology and "\\" not in topology:   # a bare file name that one shipped folder holds
        stem = topology[:-5] if topology.endswith(".toml") else topology
        hits = [f for f in (_bundled_file(f"{d}/{stem}") for d in SHIPPED_FOLDERS) if f]
        if len(hits) == 1:
            return hits[0]
    from meshflight.components.errors import TopologyError
    names = [n for n, _ in shipped()]
    key = topology.replace("\\", "/")
    key = key[len("topologies/"):] if key.startswith("topologies/") else key
    key = key[:-5] if key.endswith(".toml") else key
    near = difflib.get_close_matches(key, names, n=3, cutoff=0.5)
    if not near:   # match the file name alone: 'ch2_predecesor' finds thesis/ch2_predecessor
        base = {n.split("/")[1]: n for n in names}
        near = [base[b] for b in difflib.get_close_matches(key.split("/")[-1], list(base), n=3, cutoff=0.5)]
    hint = (f"; nearest shipped topologies: {', '.join(near)}" if near
            else "; `meshflight topologies` lists the shipped ones")
    raise TopologyError(f"no such file and no shipped topology of that name{hint}", file=topology)


def path(rel: str) -> str:
    """Absolute path of a shipped topology, e.g. ``path("thesis/ch2_predecessor.toml")`` (``.toml`` optional).

    Parameters
    ----------
    rel : str
        Path relative to the topologies folder.

    Returns
    -------
    str
    """
    found = _bundled_file(rel)
    if found is None:
        p = os.path.join(HERE, rel)
        if os.path.exists(p):
            return p
        from meshflight.components.errors import TopologyError
        raise TopologyError(f"no shipped topology {rel!r}", file=p)
    return found


__all__ = ["Diagram", "Formation", "AnalysisSpec", "OutputSpec", "SynthesisSpec", "load", "parse_overrides",
           "apply_overrides", "path", "resolve", "shipped", "HERE"]
