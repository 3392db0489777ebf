"""Archives and XML read safely: zip entries checked before extraction, XML without entities, temp dirs by pid.

An FMU or SSP archive is input from a stranger: before a byte is extracted
every entry is checked (:func:`check_zip`): no absolute paths, drive letters,
backslashes or ``..`` components, no symbolic links, a bounded number of
entries, a bounded total size and a bounded compression ratio (zip bombs).
XML (``modelDescription.xml``, ``.ssd``, ``.ssv``, ``.ssm``) is parsed by
:func:`parse_xml`: a document with a DTD is refused before parsing (no
entity can then be defined, so neither XXE nor billion laughs can happen),
its size is bounded, and a syntax error is one :class:`FMUError` with the
file, the member and the line.

FMUs are unzipped into ``<tmp>/meshflight-fmu-<pid>-*``: when a run is killed
(SIGKILL) its directories stay behind, and the next run removes those of
processes that no longer exist (:func:`remove_stale`).
"""
from __future__ import annotations

import atexit
import glob
import os
import re
import shutil
import stat
import tempfile
import xml.etree.ElementTree as ET
import zipfile

from meshflight.components.errors import FMUError

MAX_ENTRIES = 20_000                  # members of one archive
MAX_TOTAL_BYTES = 2 * 1024 ** 3       # uncompressed size of one archive
MAX_RATIO = 200                       # uncompressed / compressed of one member above 1 MB
MAX_XML_BYTES = 64 * 1024 ** 2        # one XML document (modelDescription.xml, .ssd, .ssv, .ssm)
PREFIX = "meshflight-fmu-"
_DTD = re.compile(rb"<!\s*(DOCTYPE|ENTITY)", re.IGNORECASE)


def check_zip(path: str) -> list[zipfile.ZipInfo]:
    """Validate every entry of a zip archive before anything is extracted; return the entries.

    Parameters
    ----------
    path : str
        The ``.fmu`` or ``.ssp`` file.

    Raises
    ------
    FMUError
        Naming the archive and the entry: an unsafe path, a symbolic link, too many entries,
        an uncompressed size above ``MAX_TOTAL_BYTES`` or a member compressed more than
        ``MAX_RATIO`` times (a zip bomb).
    """
    try:
        with zipfile.ZipFile(path) as zf:
            infos = zf.infolist()
    except (zipfile.BadZipFile, OSError, ValueError) as e:
        raise FMUError(f"not a valid zip archive ({e})", file=path) from None
    return _checked(infos, path)


def _checked(infos: list[zipfile.ZipInfo], path: str) -> list[zipfile.ZipInfo]:
    """The entries of :func:`check_zip`, checked (its errors)."""
    if len(infos) > MAX_ENTRIES:
        raise FMUError(f"the archive has {len(infos)} entries (limit {MAX_ENTRIES})", file=path)
    total = 0
    for zi in infos:
        name = zi.filename
        parts = name.split("/")
        if ("\\" in name or name.startswith("/") or ":" in name or ".." in parts or "\0" in name):
            raise FMUError(f"unsafe entry {name!r} in the archive (absolute path, drive letter, backslash or '..')",
                           file=path)
        if stat.S_ISLNK(zi.external_attr >> 16):
            raise FMUError(f"entry {name!r} is a symbolic link; links are not extracted", file=path)
        total += zi.file_size
        if total > MAX_TOTAL_BYTES:
            raise FMUError(f"the archive unpacks to more than {MAX_TOTAL_BYTES // 1024 ** 2} MB", file=path)
        if zi.file_size > 1024 ** 2 and zi.file_size > MAX_RATIO * max(zi.compress_size, 1):
            raise FMUError(f"entry {name!r} expands {zi.file_size / max(zi.compress_size, 1):.0f} times "
                           f"(limit {MAX_RATIO}): refused as a zip bomb", file=path)
    return infos


def read_member(path: str, member: str, limit: int | None = None) -> bytes:
    """One member of a checked archive, refused above ``limit`` bytes (default ``MAX_XML_BYTES``), before reading."""
    return read_members(path, {member: limit})[member]


def read_members(path: str, limits: dict, optional: tuple[str, ...] = ()) -> dict[str, bytes]:
    """Members of a checked archive (:func:`check_zip`), each refused above its limit before reading.

    One opening of the archive checks every entry and reads every member (an FMU's modelDescription.xml
    and resources/meshflight.json were six).

    Parameters
    ----------
    path : str
        The ``.fmu`` or ``.ssp`` file.
    limits : dict
        Member name → byte limit (None: ``MAX_XML_BYTES``).
    optional : tuple of str
        Members that may be missing (then absent from the result); a missing other one is an error.

    Returns
    -------
    dict of str to bytes
    """
    try:
        zf = zipfile.ZipFile(path)
    except (zipfile.BadZipFile, OSError, ValueError) as e:
        raise FMUError(f"not a valid zip archive ({e})", file=path) from None
    out = {}
    with zf:
        infos = {zi.filename: zi for zi in _checked(zf.infolist(), path)}
        for member, limit in limits.items():
            limit = MAX_XML_BYTES if limit is None else limit
            zi = infos.get(member)
            if zi is None:
                if member in optional:
                    continue
                raise FMUError(f"the archive has no {member}", file=path)
            if zi.file_size > limit:
                raise FMUError(f"{member} is {zi.file_size:,} bytes (limit {limit:,})", file=path)
            with zf.open(zi) as fh:
                data = fh.read(limit + 1)
            if len(data) > limit:
                raise FMUError(f"{member} is larger than {limit:,} bytes", file=path)
            out[member] = data
    return out


def parse_xml(data: bytes, file: str, member: str | None = None) -> ET.Element:
    """Parse an XML document with no DTD (hence no entities) and a bounded size.

    Parameters
    ----------
    data : bytes
        The document.
    file : str
        The file it comes from (an archive, or the document itself), for messages.
    member : str, optional
        The document's name inside the archive ``file``; without it the document is ``file``
        itself and the error carries its line (``file:line: …``).

    Raises
    ------
    FMUError
        Naming the file (and archive member) and the line of the offending declaration or syntax error.
    """
    where = f"{member}: " if member else ""

    def fail(msg: str, line):
        if member is None and isinstance(line, int):
            return FMUError(msg, file=file, line=line)
        return FMUError(f"{where}line {line}: {msg}", file=file)

    if len(data) > MAX_XML_BYTES:
        raise FMUError(f"{where}the XML document is {len(data):,} bytes (limit {MAX_XML_BYTES:,})", file=file)
    m = _DTD.search(data)
    if m:
        raise fail(f"a DTD or entity declaration (<!{m.group(1).decode().upper()}) is not allowed: FMI and SSP "
                   "documents have none, and entities can read files or expand without bound",
                   data[:m.start()].count(b"\n") + 1)
    try:
        return ET.fromstring(data)
    except ET.ParseError as e:
        raise fail(f"malformed XML ({str(e).split(':')[0]})",
                   e.position[0] if getattr(e, "position", None) else "?") from None


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:      # exists, owned by someone else
        return True
    return True


def remove_stale(base: str | None = None) -> list[str]:
    """Remove ``meshflight-fmu-<pid>-*`` directories whose process no longer exists; return them."""
    base = base or tempfile.gettempdir()
    removed = []
    for d in glob.glob(os.path.join(base, PREFIX + "*")):
        m = re.match(re.escape(PREFIX) + r"(\d+)-", os.path.basename(d))
        if not m or int(m.group(1)) == os.getpid() or _alive(int(m.group(1))):
            continue
        shutil.rmtree(d, ignore_errors=True)
        removed.append(d)
    return removed


_STALE_DONE = False


def extract(path: str) -> str:
    """Extract a checked archive into a new ``meshflight-fmu-<pid>-*`` directory; return it.

    The first call in a process removes the stale directories of dead processes.

    Parameters
    ----------
    path : str
        The archive (checked with :func:`check_zip` first).
    """
    global _STALE_DONE
    if not _STALE_DONE:
        _STALE_DONE = True
        remove_stale()
    infos = check_zip(path)
    d = tempfile.mkdtemp(prefix=f"{PREFIX}{os.getpid()}-")
    root = os.path.realpath(d)
    try:
        with zipfile.ZipFile(path) as zf:
            for zi in infos:
                target = os.path.realpath(os.path.join(root, zi.filename))
                if target != root and not target.startswith(root + os.sep):
                    raise FMUError(f"entry {zi.filename!r} would be extracted outside the folder", file=path)
                zf.extract(zi, root)
    except FMUError:
        shutil.rmtree(d, ignore_errors=True)
        raise
    except (OSError, zipfile.BadZipFile, EOFError) as e:
        shutil.rmtree(d, ignore_errors=True)
        raise FMUError(f"cannot extract the archive: {e}", file=path) from None
    return d


_UNPACKED: dict[tuple[str, float], str] = {}


def unpacked(path: str) -> str:
    """The folder an FMU is unpacked into, once per process and file version (removed at exit)."""
    key = (path, os.path.getmtime(path))
    d = _UNPACKED.get(key)
    if d is None or not os.path.isdir(d):
        d = _UNPACKED[key] = extract(path)
    return d


@atexit.register
def _cleanup() -> None:
    for d in _UNPACKED.values():
        shutil.rmtree(d, ignore_errors=True)
