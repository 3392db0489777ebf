"""Topology files, the Diagram they describe, and the pattern generators.

The shipped topologies (``thesis/*.toml``, ``examples/*.toml``) are package
data; :func:`path` finds one by its relative name.
"""
from __future__ import annotations

import os

from .diagram import Diagram, Formation
from .loader import load, parse_overrides, apply_overrides
# Importing the package registers every pattern generator, as importing meshflight.components
# registers every block: the mesh (Chapter 3) and UAV (Chapter 6) patterns build on the helpers
# of patterns.py, which therefore cannot import them itself without an import cycle.
from . import patterns_mesh, patterns_uav  # noqa: F401

HERE = os.path.dirname(os.path.abspath(__file__))


def path(rel: str) -> str:
    """Absolute path of a shipped topology, e.g. ``path("thesis/ch2_predecessor.toml")``."""
    p = os.path.join(HERE, rel)
    if not os.path.exists(p):
        from meshflight.components.errors import TopologyError
        raise TopologyError(f"no shipped topology {rel!r}", file=p)
    return p


__all__ = ["Diagram", "Formation", "load", "parse_overrides", "apply_overrides", "path", "HERE"]
