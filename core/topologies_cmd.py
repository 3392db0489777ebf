"""``meshflight topologies`` (list the shipped topologies) and ``meshflight init NAME --from TOPO``.

The shipped files live in the installed package (``meshflight/topologies/thesis``,
``.../examples``); :func:`meshflight.topologies.resolve` lets every command take
their names (``thesis/ch2_predecessor``) where it takes a path.
"""
from __future__ import annotations

import argparse
import os
import re
import sys

from meshflight.errors import MeshflightError


def topologies_command(args: argparse.Namespace) -> int:
    """Print one line per shipped topology: its name (what TOPO accepts) and its description."""
    import json
    from meshflight.topologies import shipped
    rows = shipped()
    if getattr(args, "json", False):
        print(json.dumps([{"name": n, "description": d} for n, d in rows]))
        return 0
    width = max(len(n) for n, _ in rows)
    for n, d in rows:
        print(f"{n:<{width}}  {d}")
    print(f"\n{len(rows)} shipped topologies; use a name as TOPO (`meshflight check {rows[0][0]}`) or copy one "
          f"to edit with `meshflight init NAME --from {rows[0][0]}`")
    return 0


def init_file_name(name: str) -> str:
    """``NAME`` → ``NAME.toml`` in the working folder (a name ending in .toml is kept)."""
    if not name.strip() or name.strip() in (".", "..") or name.endswith(("/", os.sep)):
        raise MeshflightError(f"init {name!r}: give a file name, e.g. `meshflight init follow --from ...`")
    return name if name.endswith(".toml") else name + ".toml"


def init_command(args: argparse.Namespace) -> int:
    """Copy a shipped topology (or any topology file) to ``NAME.toml``; never overwrite.

    The copy's top-level ``name = ...`` becomes ``NAME``, so reports and logs carry the new name;
    everything else, comments included, is copied as it is.
    """
    from meshflight.topologies import resolve
    src = resolve(args.source)
    dst = init_file_name(args.name)
    if not src.endswith(".toml"):
        raise MeshflightError("init copies a .toml topology; an SSP archive is not a text file to edit", file=src)
    check_dir = os.path.dirname(os.path.abspath(dst))
    if not os.path.isdir(check_dir):
        raise MeshflightError("the folder to write into does not exist", file=dst)
    with open(src, encoding="utf-8") as fh:
        text = fh.read()
    stem = os.path.splitext(os.path.basename(dst))[0]
    text = re.sub(r'(?m)^name\s*=\s*"[^"\n]*"', lambda m: f'name = "{stem}"', text, count=1)
    try:
        with open(dst, "x", encoding="utf-8") as fh:   # 'x': refuses an existing file, even one made just now
            fh.write(text)
    except FileExistsError:
        raise MeshflightError("already exists; init never overwrites (choose another NAME or remove it)",
                              file=dst) from None
    except OSError as e:
        raise MeshflightError(f"cannot write: {e.strerror or e}", file=dst) from None
    print(f"{dst}: copied from {args.source} ({os.path.basename(src)}); edit it, then "
          f"`meshflight check {dst}`", file=sys.stdout)
    return 0
