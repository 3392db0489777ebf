"""Build a helper C library once per source digest, into the FMU cache (used by fastgroup and fastme)."""
from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile


def compiled_library(src: str, stem: str, flags: tuple[str, ...] = (), libs: tuple[str, ...] = ()) -> str | None:
    """Path of ``src`` compiled as a shared library, or None (no C compiler, or it failed).

    Parameters
    ----------
    src : str
        The C source.
    stem : str
        File-name stem; the digest of the source is appended, so a changed source is rebuilt.
    flags, libs : tuple of str
        Extra compiler flags (e.g. ``("-I", headers)``) and link libraries (e.g. ``("-lm",)``).

    Returns
    -------
    str or None
    """
    gcc = shutil.which("gcc") or shutil.which("cc")
    if gcc is None:
        return None
    from .export import cache_dir
    with open(src, "rb") as fh:
        digest = hashlib.sha256(fh.read()).hexdigest()[:16]
    path = os.path.join(cache_dir(), f"{stem}_{digest}.so")
    if os.path.isfile(path):
        return path
    fd, tmp = tempfile.mkstemp(suffix=".so", dir=os.path.dirname(path))
    os.close(fd)
    proc = subprocess.run([gcc, "-shared", "-fPIC", "-O2", "-std=c99", *flags, "-o", tmp, src, *libs],
                          capture_output=True)
    if proc.returncode:
        os.unlink(tmp)
        return None
    os.replace(tmp, path)     # atomic: a concurrent build of the same digest is harmless
    return path
