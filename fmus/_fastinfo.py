"""What an FMU file declares, read once per file version: a small memo of :class:`~.block.FmuInfo`.

Reading an FMU's declarations (checking the archive's entries, parsing its
modelDescription.xml twice — once for meshflight's own checks, once by fmpy —
and its meshflight.json) opened each zip six times; ``load_ssp`` then read
every FMU twice (once to check the SSD's connectors, once for the
FmuBlock).  :func:`fmu_info` keeps the last :data:`SIZE` files read, keyed on
the file's identity (absolute path, inode, size, modification time in ns),
so a file changed on disk is read again.  An FmuInfo is not modified after
it is built, so blocks of the same file may share one.
"""
from __future__ import annotations

import os
from collections import OrderedDict

SIZE = 256
"""Files kept (least recently used first out)."""

_MEMO: "OrderedDict[tuple, object]" = OrderedDict()


def _key(path: str) -> tuple | None:
    try:
        st = os.stat(path)
    except OSError:
        return None
    return os.path.abspath(path), st.st_ino, st.st_size, st.st_mtime_ns


def fmu_info(path: str, read):
    """The :class:`~.block.FmuInfo` of ``path``, read again only when the file changed (see module docstring).

    Parameters
    ----------
    path : str
        The ``.fmu`` file.
    read : callable
        ``FmuInfo`` itself (passed by its module, which this one does not import).

    Returns
    -------
    FmuInfo

    Raises
    ------
    FMUError
        As :class:`~.block.FmuInfo` (errors are not kept: a fixed file is read again).
    """
    key = _key(path)
    if key is None:
        return read(path)              # no such file: FmuInfo's own error
    info = _MEMO.get(key)
    if info is None:
        info = read(path)
        _MEMO[key] = info
        while len(_MEMO) > SIZE:
            _MEMO.popitem(last=False)
    else:
        _MEMO.move_to_end(key)
    return info


def clear() -> None:
    """Forget every file read (the benchmark measures a process that has read none)."""
    _MEMO.clear()
