"""SSP 1.0: export a topology with its FMUs as an ``.ssp`` archive, import ``.ssp``/``.ssd`` as a Diagram.

Export writes ``SystemStructure.ssd`` (validated against the SSP 1.0 schema
shipped with fmpy) and one FMI 2.0 co-simulation FMU per block under
``resources/``.  The communication step, final time, formation and analysis
settings travel in an ``org.meshflight.topology`` annotation.

Import builds a :class:`~meshflight.topologies.diagram.Diagram`.  A component
whose FMU meshflight exported (it carries ``resources/meshflight.json``) is
rebuilt as its native block by default (``native=True``): the diagram is then
the topology it came from, simulated and linearized exactly.  Every other
component — or all of them with ``native=False`` (``--set ssp.native=false``)
— becomes an :class:`~.block.FmuBlock` stepped through fmpy.
"""
from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import tempfile
import xml.etree.ElementTree as ET
import zipfile

from meshflight.components.errors import FMUError, MeshflightError

NS = {"ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
      "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon"}
ANNOTATION = "org.meshflight.topology"
_BASE = {"m": {"m": 1}, "s": {"s": 1}, "kg": {"kg": 1}, "A": {"A": 1}, "K": {"K": 1}, "mol": {"mol": 1},
         "cd": {"cd": 1}, "rad": {"rad": 1}, "N": {"kg": 1, "m": 1, "s": -2}, "Hz": {"s": -1},
         "W": {"kg": 1, "m": 2, "s": -3}, "V": {"kg": 1, "m": 2, "s": -3, "A": -1}, "1": {}}

ET.register_namespace("ssd", NS["ssd"])
ET.register_namespace("ssc", NS["ssc"])


def base_unit(unit: str) -> dict[str, int] | None:
    """SI exponents of a unit string such as ``m/s2`` or ``kg*m/s2``; None if unknown."""
    if not unit:
        return None
    num, *den = unit.replace(" ", "").split("/")
    out: dict[str, int] = {}
    for sign, part in [(1, num)] + [(-1, d) for d in den]:
        for tok in re.split(r"[*.]", part):
            m = re.fullmatch(r"([A-Za-z]+|1)(-?\d+)?", tok)
            if not m or m.group(1) not in _BASE:
                return None
            k = int(m.group(2) or 1) * sign
            for b, e in _BASE[m.group(1)].items():
                out[b] = out.get(b, 0) + e * k
    return {b: e for b, e in out.items() if e}


def _schema_validate(root_xml: bytes, source: str) -> None:
    from lxml import etree
    import fmpy.ssp
    xsd = os.path.join(os.path.dirname(fmpy.ssp.__file__), "schema", "SystemStructureDescription.xsd")
    schema = etree.XMLSchema(file=xsd)
    doc = etree.fromstring(root_xml)
    if not schema.validate(doc):
        errs = "; ".join(f"line {e.line}: {e.message}" for e in list(schema.error_log)[:3])
        raise FMUError(f"SystemStructure.ssd does not validate against the SSP 1.0 schema: {errs}", file=source)


def system_structure(diagram, fmu_names: dict[str, str]) -> bytes:
    """The ``SystemStructure.ssd`` text of a built diagram whose blocks are ``resources/<name>.fmu``."""
    d = diagram
    q = lambda ns, tag: f"{{{NS[ns]}}}{tag}"
    root = ET.Element(q("ssd", "SystemStructureDescription"), version="1.0", name=d.name)
    system = ET.SubElement(root, q("ssd", "System"), name=d.name)
    elements = ET.SubElement(system, q("ssd", "Elements"))
    units: set[str] = set()
    for name, b in d.blocks.items():
        comp = ET.SubElement(elements, q("ssd", "Component"), name=name, type="application/x-fmu-sharedlibrary",
                             source=f"resources/{fmu_names[name]}")
        conns = ET.SubElement(comp, q("ssd", "Connectors"))
        # unconnected inputs get no connector: they keep the FMU's start value (fmpy.ssp <= 0.3.x would
        # otherwise wire them to the previous input's source, a loop variable left over in get_connections)
        connected = {n: p for n, p in b.inputs.items() if (name, n) in d.connections}
        for kind, ports in (("input", connected), ("output", b.outputs)):
            for pn, p in ports.items():
                for s in ([pn] if p.size == 1 else [f"{pn}[{i + 1}]" for i in range(p.size)]):
                    c = ET.SubElement(conns, q("ssd", "Connector"), name=s, kind=kind)
                    attrs = {}
                    if base_unit(p.unit) is not None:
                        attrs["unit"] = p.unit
                        units.add(p.unit)
                    ET.SubElement(c, q("ssc", "Real"), attrs)
    connections = ET.SubElement(system, q("ssd", "Connections"))
    for (db, dp), (sb, sp) in d.connections.items():
        size = d.blocks[db].inputs[dp].size
        for i in range(size):
            sfx = "" if size == 1 else f"[{i + 1}]"
            ET.SubElement(connections, q("ssd", "Connection"), startElement=sb, startConnector=sp + sfx,
                          endElement=db, endConnector=dp + sfx)
    if units:
        ue = ET.SubElement(root, q("ssd", "Units"))
        for u in sorted(units):
            unit = ET.SubElement(ue, q("ssc", "Unit"), name=u)
            ET.SubElement(unit, q("ssc", "BaseUnit"), {k: str(v) for k, v in base_unit(u).items()})
    ET.SubElement(root, q("ssd", "DefaultExperiment"), startTime="0.0", stopTime=repr(float(d.t_final or 10.0)))
    ann = ET.SubElement(ET.SubElement(root, q("ssd", "Annotations")), q("ssc", "Annotation"), type=ANNOTATION)
    f = d.formation
    info = {"sample_time": d.sample_time, "t_final": d.t_final, "analysis": d.analysis,
            "formation": {"kind": f.kind, "pattern": f.pattern, "leader": f.leader, "followers": f.followers,
                          "info": f.info}}
    ET.SubElement(ann, "{urn:meshflight}Topology").text = json.dumps(info, default=float)
    ET.indent(root)
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True)


def export_ssp(diagram, path: str) -> str:
    """Write a diagram and its blocks (as FMI 2.0 co-simulation FMUs) as an SSP archive.

    Parameters
    ----------
    diagram : Diagram
    path : str
        The ``.ssp`` file to write.

    Returns
    -------
    str
        ``path``.

    Raises
    ------
    FMUError
        If a block cannot be exported (a channel) or the SSD fails the schema.
    """
    from .export import cached_fmu
    d = diagram.build()
    fmus, names = {}, {}
    for name, b in d.blocks.items():
        if getattr(b, "is_fmu", False):
            fmus[name] = b.params["path"]
        else:
            fmus[name] = cached_fmu(b, sample_time=d.sample_time, fmi_version=2, interface="cs")
        names[name] = f"{name}.fmu"
    ssd = system_structure(d, names)
    _schema_validate(ssd, path)
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    tmp = path + ".part"
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("SystemStructure.ssd", ssd)
        for name, f in fmus.items():
            zf.write(f, f"resources/{names[name]}")
    os.replace(tmp, path)
    return path


def _unpack(path: str) -> tuple[str, bytes]:
    """Directory holding the SSD's resources, and the SSD text."""
    if not os.path.isfile(path):
        raise FMUError("SSP file not found", file=path)
    if path.lower().endswith(".ssd"):
        with open(path, "rb") as fh:
            return os.path.dirname(os.path.abspath(path)), fh.read()
    if not zipfile.is_zipfile(path):
        raise FMUError("not an SSP archive (the file is not a zip archive)", file=path)
    with open(path, "rb") as fh:
        digest = hashlib.sha256(fh.read()).hexdigest()[:20]
    from .export import cache_dir
    target = os.path.join(os.path.dirname(cache_dir()), "ssp", digest)
    with zipfile.ZipFile(path) as zf:
        if "SystemStructure.ssd" not in zf.namelist():
            raise FMUError("the archive has no SystemStructure.ssd", file=path)
        if not os.path.isdir(target):
            tmp = tempfile.mkdtemp(dir=os.path.dirname(target) if os.path.isdir(os.path.dirname(target)) else None)
            zf.extractall(tmp)
            os.makedirs(os.path.dirname(target), exist_ok=True)
            try:
                os.replace(tmp, target)
            except OSError:
                shutil.rmtree(tmp, ignore_errors=True)
        return target, zf.read("SystemStructure.ssd")


def load_ssp(path: str, overrides: dict | None = None, *, native: bool | None = None,
             coupling: str | None = None):
    """Load an ``.ssp`` archive or an ``.ssd`` file as a built Diagram.

    Parameters
    ----------
    path : str
    overrides : dict, optional
        ``{"component.variable": value}`` start values (or native block
        parameters); ``ssp.native`` and ``ssp.coupling`` set the two options below.
    native : bool, optional
        Rebuild components exported by meshflight as native blocks (default True).
    coupling : {"direct", "after_step"}, optional
        Coupling of the FmuBlocks (default ``direct``, see :class:`~.block.FmuBlock`).

    Returns
    -------
    Diagram

    Raises
    ------
    FMUError
        For a missing or invalid file, an unknown component or variable, or a unit mismatch.
    """
    from meshflight.components import block_type
    from meshflight.topologies.diagram import Diagram, Formation
    from .block import FmuBlock, FmuInfo
    overrides = dict(overrides or {})
    native = bool(overrides.pop("ssp.native", True if native is None else native))
    coupling = str(overrides.pop("ssp.coupling", coupling or "direct"))
    base, text = _unpack(path)
    _schema_validate(text, path)
    root = ET.fromstring(text)
    system = root.find("ssd:System", NS)
    meta = {}
    for a in root.findall("ssd:Annotations/ssc:Annotation", NS):
        if a.get("type") == ANNOTATION and len(a):
            meta = json.loads(a[0].text or "{}")
    stop = root.find("ssd:DefaultExperiment", NS)
    t_final = meta.get("t_final") or (float(stop.get("stopTime")) if stop is not None and stop.get("stopTime") else None)
    d = Diagram(sample_time=float(meta.get("sample_time", 0.01)), t_final=t_final,
                name=root.get("name") or os.path.splitext(os.path.basename(path))[0], source=path)
    comps = system.findall("ssd:Elements/ssd:Component", NS)
    if system.findall("ssd:Elements/ssd:System", NS):
        raise FMUError("nested systems are not supported", file=path)
    per_block: dict[str, dict] = {}
    names = {c.get("name") for c in comps}
    for k, v in overrides.items():
        b, _, var = k.partition(".")
        if b not in names or not var:
            raise FMUError(f"override {k!r}: no component {b!r} (components: {', '.join(sorted(names))})", file=path)
        per_block.setdefault(b, {})[var] = v
    for c in comps:
        name, src = c.get("name"), c.get("source")
        if c.get("type", "application/x-fmu-sharedlibrary") != "application/x-fmu-sharedlibrary":
            raise FMUError(f"component {name!r} is of type {c.get('type')}; only FMUs are supported", file=path)
        fmu = os.path.join(base, src)
        info = FmuInfo(fmu)
        given = per_block.get(name, {})
        try:
            if native and info.meta.get("type"):
                params = dict(info.meta["params"])
                params.update(given)
                blk = block_type(info.meta["type"])(name, **params)
            else:
                blk = FmuBlock(name, path=fmu, coupling=coupling, **given)
        except FMUError:
            raise
        except MeshflightError as e:
            raise FMUError(f"component {name!r}: {e.detail}", file=path, block=name) from None
        d.add(blk)
    for c in system.findall("ssd:Connections/ssd:Connection", NS):
        sb, sc, db, dc = c.get("startElement"), c.get("startConnector"), c.get("endElement"), c.get("endConnector")
        if sb is None or db is None:
            raise FMUError(f"connection {sc!r} -> {dc!r} uses a system connector; not supported", file=path)
        sp, dp = re.sub(r"\[\d+\]$", "", sc), re.sub(r"\[\d+\]$", "", dc)
        if (db, dp) in d.connections:
            continue  # the other elements of a vector port
        try:
            d.connect(f"{sb}.{sp}", f"{db}.{dp}")
        except MeshflightError as e:
            raise FMUError(e.detail, file=path, block=e.block, port=e.port) from None
    fm = meta.get("formation")
    if fm:
        d.formation = Formation(kind=fm.get("kind", "none"), pattern=fm.get("pattern", ""), leader=fm.get("leader", {}),
                                followers=fm.get("followers", []), info=fm.get("info", {}))
    d.analysis = dict(meta.get("analysis") or {})
    d.meta = {"ssp": path, "native": native, "coupling": coupling}
    try:
        return d.build()
    except MeshflightError as e:
        raise e.with_file(path) from None
