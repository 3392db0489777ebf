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
import shutil
import tempfile
import warnings
import xml.etree.ElementTree as ET
import zipfile

from meshflight.components.errors import FMUError, MeshflightError

from . import archive
from ._fastinfo import fmu_info
from .ssp_units import base_unit, export_definition  # noqa: F401 - base_unit re-exported (it lived here)
from .values import element_units

NS = {"ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
      "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon"}
ANNOTATION = "org.meshflight.topology"

ET.register_namespace("ssd", NS["ssd"])
ET.register_namespace("ssc", NS["ssc"])
ET.register_namespace("ssv", "http://ssp-standard.org/SSP1/SystemStructureParameterValues")


def _schema_validate(root_xml: bytes, source: str) -> None:
    from lxml import etree
    import fmpy.ssp
    xsd = os.path.join(os.path.dirname(fmpy.ssp.__file__), "schema", "SystemStructureDescription.xsd")
    schema = etree.XMLSchema(file=xsd)
    # no DTD, bounded size, syntax errors with their line (of the .ssd itself, or of the archive's member)
    archive.parse_xml(root_xml, source, None if source.lower().endswith(".ssd") else "SystemStructure.ssd")
    doc = etree.fromstring(root_xml, etree.XMLParser(resolve_entities=False, no_network=True, huge_tree=False))
    if not schema.validate(doc):
        errs = "; ".join(f"line {e.line}: {e.message}" for e in list(schema.error_log)[:3])
        raise FMUError(f"SystemStructure.ssd does not validate against the SSP 1.0 schema: {errs}", file=source)


def _connector_types(b, kind: str, port: str, size: int) -> list[tuple[str, dict]]:
    """SSP 1.0 connector type per element of a port: ``Real`` for native blocks; for an FmuBlock its
    variables' types (integers → ``Integer``, ``Boolean``, ``Enumeration`` with its type name, floats → ``Real``)."""
    if not getattr(b, "is_fmu", False):
        # native ports are Real, except a TypeCast's Integer or Boolean side
        from meshflight.components.signal_types import element_types, type_class
        port_of = b.inputs if kind == "input" else b.outputs
        return [({"integer": "Integer", "boolean": "Boolean"}.get(type_class(t), "Real"), {})
                for t, _ in element_types(port_of[port])]
    ports = b.input_ports if kind == "input" else b.output_ports
    out = []
    for v, n in ports[port]["vars"]:
        t = v.type
        if t == "Boolean":
            entry = ("Boolean", {})
        elif t == "Enumeration":
            dt = getattr(v, "declaredType", None)
            entry = ("Enumeration", {"name": dt.name} if dt is not None and getattr(dt, "name", None) else {})
        elif t in ("Real", "Float64", "Float32"):
            entry = ("Real", {})
        else:
            entry = ("Integer", {})
        out.extend([entry] * n)
    return out


def system_structure(diagram, fmu_names: dict[str, str], notes: dict | None = None,
                     parameters: dict[str, dict[str, float]] | None = None, blocks: dict | None = None) -> bytes:
    """The ``SystemStructure.ssd`` text of a built diagram whose blocks are ``resources/<name>.fmu``.

    ``parameters`` gives, per native block, the FMU parameters to bind (their values): the SSD
    then holds the block's parameters, so an SSP tool can change them where the archive says.
    ``blocks``: the blocks as packed (a model-exchange meshflight FmuBlock is packed as its native block).
    """
    d = diagram
    q = lambda ns, tag: f"{{{NS[ns]}}}{tag}"
    root = ET.Element(q("ssd", "SystemStructureDescription"), version="1.0", name=d.name)
    system = ET.SubElement(root, q("ssd", "System"), name=d.name)
    elements = ET.SubElement(system, q("ssd", "Elements"))
    units: set[str] = set()
    for name, b in (blocks or d.blocks).items():
        comp = ET.SubElement(elements, q("ssd", "Component"), name=name, type="application/x-fmu-sharedlibrary",
                             source=f"resources/{fmu_names[name]}")
        conns = ET.SubElement(comp, q("ssd", "Connectors"))
        # unconnected inputs get no connector: they keep the FMU's start value (fmpy.ssp <= 0.3.x would
        # otherwise wire them to the previous input's source, a loop variable left over in get_connections)
        connected = {n: p for n, p in b.inputs.items() if (name, n) in d.connections}
        for kind, ports in (("input", connected), ("output", b.outputs)):
            for pn, p in ports.items():
                types = _connector_types(b, kind, pn, p.size)
                for s, (ctype, extra), eu in zip([pn] if p.size == 1 else [f"{pn}[{i + 1}]" for i in range(p.size)],
                                                 types, element_units(p.unit, p.size)):
                    c = ET.SubElement(conns, q("ssd", "Connector"), name=s, kind=kind)
                    attrs = dict(extra)
                    if ctype == "Real" and export_definition(eu) is not None:
                        attrs["unit"] = eu
                        units.add(eu)
                    ET.SubElement(c, q("ssc", ctype), attrs)
        is_fmu = getattr(b, "is_fmu", False)
        starts = getattr(b, "start_values", None) if is_fmu else (parameters or {}).get(name)
        if starts:
            # an FmuBlock's start values are not in its FMU file: bind them, or the archive would lose them;
            # a native block's FMU parameters are bound with their values (issue 13: parameters in the SSD)
            local = sorted(v for v in starts if b.info.by_name[v].causality not in ("parameter", "input")) \
                if is_fmu else []
            if local:
                warnings.warn(f"block {name!r}: start values of {', '.join(local)} (not parameters) are written as "
                              "a ParameterBinding; meshflight applies it, but libcosim and fmpy.ssp were measured "
                              "to ignore such bindings (see docs/fmi.md)", stacklevel=3)
            ssv = "http://ssp-standard.org/SSP1/SystemStructureParameterValues"
            pb = ET.SubElement(ET.SubElement(comp, q("ssd", "ParameterBindings")), q("ssd", "ParameterBinding"))
            ps = ET.SubElement(ET.SubElement(pb, q("ssd", "ParameterValues")), f"{{{ssv}}}ParameterSet",
                               version="1.0", name=f"{name}_start_values" if is_fmu else f"{name}_parameters")
            params = ET.SubElement(ps, f"{{{ssv}}}Parameters")
            for var, val in starts.items():
                vt = b.info.by_name[var].type if is_fmu else "Real"
                par = ET.SubElement(params, f"{{{ssv}}}Parameter", name=var)
                if vt == "Boolean":
                    ET.SubElement(par, f"{{{ssv}}}Boolean", value="true" if val else "false")
                elif vt in ("Real", "Float64", "Float32"):
                    ET.SubElement(par, f"{{{ssv}}}Real", value=repr(float(val)))
                else:       # integers and enumerations (an enumeration's item value)
                    ET.SubElement(par, f"{{{ssv}}}Integer", value=str(int(val)))
    # the schema wants at least one Connection in a Connections element: none for a diagram without any
    connections = ET.SubElement(system, q("ssd", "Connections")) if d.connections else None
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
            ET.SubElement(unit, q("ssc", "BaseUnit"), export_definition(u))
    ET.SubElement(root, q("ssd", "DefaultExperiment"), startTime="0.0", stopTime=repr(float(d.t_final or 10.0)))
    ann = ET.SubElement(ET.SubElement(root, q("ssd", "Annotations")), q("ssc", "Annotation"), type=ANNOTATION)
    f = d.formation
    info = {"sample_time": d.sample_time, "t_final": d.t_final, "analysis": d.analysis.as_table(),
            "formation": {"kind": f.kind, "pattern": f.pattern, "leader": f.leader, "followers": f.followers,
                          "info": f.info}}
    info.update(notes or {})
    ET.SubElement(ann, "{urn:meshflight}Topology").text = json.dumps(info, default=float)
    ET.indent(root)
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True)


def export_ssp(diagram, path: str, notes: dict | None = None) -> str:
    """Write a diagram and its blocks (as FMI 2.0 co-simulation FMUs) as an SSP archive.

    Parameters
    ----------
    diagram : Diagram
    path : str
        The ``.ssp`` file to write.
    notes : dict, optional
        Further entries of the ``org.meshflight.topology`` annotation (``export-ssp`` records the
        diagram's stability under a Jacobi master there as ``jacobi_master``).

    Returns
    -------
    str
        ``path``.

    Raises
    ------
    FMUError
        If a block cannot be exported (an FmuBlock without co-simulation that is not a meshflight export: a
        meshflight model-exchange FMU is exported again as co-simulation from its block) or the SSD fails
        the schema.
    """
    from .export import cached_fmu
    d = diagram.build()
    fmus, names, params, packed = {}, {}, {}, {}
    for name, b in d.blocks.items():
        if getattr(b, "is_fmu", False) and "cs" not in b.info.interfaces():
            # SSP masters (libcosim, fmpy.ssp) step co-simulation FMUs only: a meshflight export is exported
            # again as co-simulation from the block it came from; packing any other would give an archive
            # they cannot run
            b = _native_for_cs(name, b)
        packed[name] = b
        if getattr(b, "is_fmu", False):
            fmus[name] = b.params["path"]
        else:
            fmus[name] = cached_fmu(b, sample_time=d.sample_time, fmi_version=2, interface="cs")
            params[name] = _native_parameters(fmus[name])
        names[name] = f"{name}.fmu"
    ssd = system_structure(d, names, notes, params, packed)
    _schema_validate(ssd, path)
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    tmp = path + ".part"
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("SystemStructure.ssd", ssd)
        for name, f in fmus.items():
            zf.write(f, f"resources/{names[name]}")
    os.replace(tmp, path)
    return path


def _native_for_cs(name: str, b):
    """The native block a model-exchange-only meshflight FMU was exported from, with the FmuBlock's start
    values as its parameters (``x.position`` -> ``x0``), to be exported as co-simulation; refused for any
    other model-exchange-only FMU."""
    meta = b.info.meta
    if not meta.get("type"):
        raise FMUError(f"block {name!r}: its FMU is model exchange only; an SSP archive needs co-simulation FMUs "
                       "(export the model as a co-simulation FMU, or wrap it in one)", file=b.params["path"],
                       block=name)
    given = _bound_starts({k: (v, None) for k, v in b.start_values.items()}, b.info, name, b.params["path"], True)
    try:
        return _native_type(meta["type"])(name, **{**dict(meta["params"]), **given})
    except MeshflightError as e:
        raise FMUError(f"block {name!r}: its model-exchange FMU cannot be exported again as co-simulation: "
                       f"{e.detail}", file=b.params["path"], block=name) from None


def _native_parameters(fmu: str) -> dict[str, float]:
    """The parameters of a meshflight FMU that are block parameters too (``tau``; not a channel's ``seed``,
    which the native block does not have), with their exported values."""
    from .block import FmuInfo
    from .values import start_value
    info = fmu_info(fmu, FmuInfo)
    native = info.meta.get("params", {})
    return {v.name: start_value(v) for v in info.md.modelVariables
            if v.causality == "parameter" and v.name in native and v.type in ("Real", "Float64")}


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
        infos = archive.check_zip(path)   # entries validated before anything is extracted
        if not os.path.isdir(target):
            tmp = tempfile.mkdtemp(dir=os.path.dirname(target) if os.path.isdir(os.path.dirname(target)) else None)
            zf.extractall(tmp, members=infos)
            os.makedirs(os.path.dirname(target), exist_ok=True)
            try:
                os.replace(tmp, target)
            except OSError:
                shutil.rmtree(tmp, ignore_errors=True)
    return target, archive.read_member(path, "SystemStructure.ssd")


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
    from meshflight.topologies.diagram import Diagram, Formation
    overrides = dict(overrides or {})
    native = bool(overrides.pop("ssp.native", True if native is None else native))
    coupling = str(overrides.pop("ssp.coupling", coupling or "direct"))
    base, text = _unpack(path)
    _schema_validate(text, path)
    archive.parse_xml(text, path, None if path.lower().endswith(".ssd") else "SystemStructure.ssd")
    from .ssp_types import parse_with_lines
    root = parse_with_lines(text)          # the same document (checked just above), with each element's line
    system = root.find("ssd:System", NS)
    meta = {}
    for a in root.findall("ssd:Annotations/ssc:Annotation", NS):
        if a.get("type") == ANNOTATION and len(a):
            meta = json.loads(a[0].text or "{}")
    stop = root.find("ssd:DefaultExperiment", NS)
    t_final = meta.get("t_final") or (float(stop.get("stopTime")) if stop is not None and stop.get("stopTime") else None)
    if stop is not None and float(stop.get("startTime") or 0.0) != 0.0:
        # meshflight's master starts every run at t = 0; shifting the experiment silently would move
        # every time event and source of the archive
        raise FMUError(f"DefaultExperiment startTime = {stop.get('startTime')} s is not supported (meshflight "
                       "simulates from t = 0)", file=path)
    d = Diagram(sample_time=float(meta.get("sample_time", 0.01)), t_final=t_final,
                name=root.get("name") or os.path.splitext(os.path.basename(path))[0], source=path)
    from .ssp_nested import flatten
    flat = flatten(system, path)          # nested systems and their connectors, resolved to components
    comps = flat.components
    per_block: dict[str, dict] = {}
    names = {name for name, _ in comps}
    for k, v in overrides.items():
        b, _, var = k.partition(".")
        if b not in names or not var:
            raise FMUError(f"override {k!r}: no component {b!r} (components: {', '.join(sorted(names))})", file=path)
        per_block.setdefault(b, {})[var] = v
    from .ssp_connections import connect_elements
    # system-level bindings (hierarchical names "component.variable") win over component-level ones
    system_bound = _system_bindings(flat, base, path)
    for name, c in comps:
        d.add(_component_block(name, c, base, path, native, coupling, system_bound.get(name, {}),
                               per_block.get(name, {})))
    connect_elements(d, flat.connections, path)
    fm = meta.get("formation")
    if fm:
        d.formation = Formation(kind=fm.get("kind", "none"), pattern=fm.get("pattern", ""), leader=fm.get("leader", {}),
                                followers=fm.get("followers", []), info=fm.get("info", {}))
    from meshflight.topologies.sections import analysis_spec
    d.analysis = analysis_spec(meta.get("analysis") or {}, d, path)
    d.meta = {"ssp": path, "native": native, "coupling": coupling}
    try:
        return d.build()
    except MeshflightError as e:
        raise e.with_file(path) from None


def _component_block(name: str, c, base: str, path: str, native: bool, coupling: str, system_bound: dict,
                     overrides: dict):
    """The block of one SSD component: its native block (a meshflight FMU, ``native``) or an FmuBlock,
    with the component's bindings, then the enclosing systems', then the user's overrides applied."""
    from .block import FmuBlock, FmuInfo
    from .ssp_bindings import binding_values, resolve_inside
    if c.get("type", "application/x-fmu-sharedlibrary") != "application/x-fmu-sharedlibrary":
        raise FMUError(f"component {name!r} is of type {c.get('type')}; only FMUs are supported", file=path)
    from .ssp_types import check_connectors
    fmu = resolve_inside(base, c.get("source"), f"component {name!r}", path)
    info = fmu_info(fmu, FmuInfo)
    from .ssp_units import check_connector_unit
    check_connectors(name, c, info, path, check_connector_unit)   # kinds, types and units against the FMU
    bound = binding_values(c, base, path, f"component {name!r}")
    bound.update(system_bound)
    use_native = bool(native and info.meta.get("type"))
    given = _bound_starts(bound, info, name, path, use_native)
    given.update(overrides)       # the user's overrides win over the archive's bindings
    try:
        if use_native:
            params = dict(info.meta["params"])
            params.update(given)
            return _native_type(info.meta["type"])(name, **params)
        return FmuBlock(name, path=fmu, coupling=coupling, **given)
    except FMUError:
        raise
    except MeshflightError as e:
        raise FMUError(f"component {name!r}: {e.detail}", file=path, block=name) from None


def _native_type(name: str):
    """The class of a block type a meshflight FMU was exported from (registered blocks, or the types the
    loader knows besides them, such as ``TypeCast``)."""
    from meshflight.topologies.loader import _block_class
    return _block_class(name)


def _system_bindings(flat, base: str, path: str) -> dict[str, dict]:
    """Bindings of every (sub)system by block name; inner systems first, so an enclosing system's wins."""
    from .ssp_bindings import binding_values
    from .ssp_nested import component_binding_target
    system_bound: dict[str, dict] = {}
    for prefix, sysel in reversed(flat.systems):
        for k, val in binding_values(sysel, base, path, f"system {sysel.get('name')!r}").items():
            target = component_binding_target(k, prefix, flat.paths)
            if target is None:
                warnings.warn(f"{path}: the parameter binding {prefix + k!r} of system {sysel.get('name')!r} matches "
                              "no component variable; ignored (SSP 1.0)", stacklevel=3)
                continue
            system_bound.setdefault(target[0], {})[target[1]] = val
    return system_bound


def _bound_starts(bound: dict, info, comp: str, path: str, native: bool) -> dict:
    """Start values (or, for a native rebuild, block parameters) from a component's parameter bindings."""
    from .values import FLOATS as _REAL, INT_RANGE
    aliases = {v: k for k, v in info.meta.get("initial_parameters", {}).items()}
    params = info.meta.get("params", {})
    out, ignored = {}, []
    for name, (value, unit) in bound.items():
        var = info.by_name.get(name)
        if var is None:
            ignored.append(name)
            continue
        if isinstance(value, bool) != (var.type == "Boolean"):
            given = "a Boolean value" if isinstance(value, bool) else "a number"
            raise FMUError(f"component {comp!r}: parameter {name!r} is {given} but the variable is {var.type}; "
                           "a binding must have the variable's type", file=path, block=comp)
        if var.type not in _REAL and var.type not in INT_RANGE and var.type not in ("Boolean", "Enumeration"):
            raise FMUError(f"component {comp!r}: parameter binding {name!r} targets a {var.type} variable; only "
                           "numeric variables can be bound", file=path, block=comp)
        var_unit = var.unit or (var.declaredType.unit if var.declaredType is not None else None)
        if unit and var_unit and not isinstance(value, bool) and var.type in _REAL:
            from .ssp_units import binding_value
            value = binding_value(value, unit, var_unit, info, path, f"component {comp!r}: parameter binding {name!r}")
        elif unit and var_unit and unit != var_unit:
            raise FMUError(f"component {comp!r}: parameter binding {name!r} is given in {unit!r} but the variable "
                           f"is in {var_unit!r}; only Real values convert units", file=path, block=comp)
        if not native:
            out[name] = value
        elif name in aliases:
            out[aliases[name]] = value
        elif name in params:
            out[name] = value
        else:
            raise FMUError(f"component {comp!r}: parameter binding {name!r} has no counterpart among the native "
                           f"block's parameters ({', '.join(sorted(params))}); load with ssp.native=false to bind "
                           "it on the FMU", file=path, block=comp)
    if ignored:
        warnings.warn(f"{path}: parameter bindings of component {comp!r} match no variable of its FMU and are "
                      f"ignored (SSP 1.0): {', '.join(sorted(ignored))}", stacklevel=3)
    return out
