"""modelDescription.xml of an exported block, FMI 2.0 and FMI 3.0.

Both versions share the value-reference layout of :class:`~.codegen.BlockModel`.
Choices that keep :func:`fmpy.validation.validate_fmu` silent:

* names follow the *structured* convention: states ``x.position``, their
  derivatives ``der(x.position)``, vector ports ``y[1]``…;
* states start ``exact`` (their start values are the block's initial
  state), so InitialUnknowns lists exactly the outputs and the derivatives;
* Outputs and derivatives list their dependencies from the casadi Jacobian
  sparsity, which is how an importer finds the direct feedthrough;
* every ``<Unit>`` meshflight knows carries its ``<BaseUnit>`` (SI exponents, and
  the factor of scaled units such as ``ft``), so an importer can convert it.
"""
from __future__ import annotations

import xml.etree.ElementTree as ET

from .codegen import BlockModel
from .ssp_units import export_definition

_FMI3_VAR = {
    "time": dict(causality="independent", variability="continuous"),
    "input": dict(causality="input", variability="continuous"),
    "output": dict(causality="output", variability="continuous", initial="calculated"),
    "parameter": dict(causality="parameter", variability="fixed", initial="exact"),
    "state": dict(causality="local", variability="continuous", initial="exact"),
    "derivative": dict(causality="local", variability="continuous", initial="calculated"),
    "discrete": dict(causality="local", variability="discrete", initial="exact"),
    "mode": dict(causality="local", variability="discrete", initial="calculated"),
}



def _variability(model: BlockModel, v, spec: dict) -> str:
    """A variable's variability: outputs of discrete states alone are discrete; the dynamics' parameters are
    tunable (the C core re-checks its exact step every step), a channel's seed is fixed (read at init)."""
    if _discrete_output(model, v):
        return "discrete"
    if v.kind == "parameter" and not (model.n_modes > 1 and v.vr == model.vr_seed):
        return "tunable"
    return spec["variability"]


def _discrete_output(model: BlockModel, v) -> bool:
    """An output that only discrete states drive (see ``BlockModel.discrete_outputs``)."""
    return v.kind == "output" and (v.vr - model.vr_y) in getattr(model, "discrete_outputs", ())


def _units_and_experiment(root, model, stop_time) -> None:
    """UnitDefinitions and DefaultExperiment, the same in FMI 2 and FMI 3 model descriptions."""
    units = _units(model)
    if units:
        ud = ET.SubElement(root, "UnitDefinitions")
        for u in units:
            unit = ET.SubElement(ud, "Unit", name=u)
            base = export_definition(u)
            if base is not None:    # SI exponents, factor and offset: what lets another tool convert it
                ET.SubElement(unit, "BaseUnit", base)
    ET.SubElement(root, "DefaultExperiment", startTime="0.0", stopTime=_fmt(stop_time),
                  stepSize=_fmt(model.sample_time))

def _fmt(x: float) -> str:
    return repr(float(x))


def _units(model: BlockModel) -> list[str]:
    return sorted({v.unit for v in model.variables if v.unit})


def _header(root: ET.Element, model: BlockModel, guid_attr: str, guid: str, description: str) -> None:
    root.set("modelName", model.block.name)
    root.set(guid_attr, guid)
    root.set("description", description)
    root.set("generationTool", "meshflight")
    root.set("variableNamingConvention", "structured")


def fmi3_model_description(model: BlockModel, model_id: str, guid: str, *, me: bool, cs: bool,
                           description: str, stop_time: float) -> bytes:
    """FMI 3.0 modelDescription.xml (model exchange and/or co-simulation)."""
    root = ET.Element("fmiModelDescription", fmiVersion="3.0")
    _header(root, model, "instantiationToken", guid, description)
    if me:
        ET.SubElement(root, "ModelExchange", modelIdentifier=model_id, canGetAndSetFMUState="true",
                      canSerializeFMUState="false", providesDirectionalDerivatives="true",
                      needsCompletedIntegratorStep="false")
    if cs:
        ET.SubElement(root, "CoSimulation", modelIdentifier=model_id, canGetAndSetFMUState="true",
                      canSerializeFMUState="false", providesDirectionalDerivatives="true",
                      canHandleVariableCommunicationStepSize="true", fixedInternalStepSize=_fmt(model.sample_time))
    _units_and_experiment(root, model, stop_time)
    mv = ET.SubElement(root, "ModelVariables")
    for v in model.variables:
        attrs = dict(name=v.name, valueReference=str(v.vr))
        attrs.update(_FMI3_VAR[v.kind])
        attrs["variability"] = _variability(model, v, _FMI3_VAR[v.kind])
        if v.description:
            attrs["description"] = v.description
        if v.unit:
            attrs["unit"] = v.unit
        if v.start is not None and v.kind != "time":
            attrs["start"] = _fmt(v.start)
        if v.state_vr is not None:
            attrs["derivative"] = str(v.state_vr)
        ET.SubElement(mv, "Float64", attrs)
    ms = ET.SubElement(root, "ModelStructure")
    for j in range(model.ny):
        ET.SubElement(ms, "Output", valueReference=str(model.vr_y + j),
                      dependencies=" ".join(map(str, model.output_dependencies(j))))
    for i in range(model.nx):
        ET.SubElement(ms, "ContinuousStateDerivative", valueReference=str(model.vr_dx + i),
                      dependencies=" ".join(map(str, model.derivative_dependencies(i))))
    for j in range(model.ny):
        ET.SubElement(ms, "InitialUnknown", valueReference=str(model.vr_y + j))
    for i in range(model.nx):
        ET.SubElement(ms, "InitialUnknown", valueReference=str(model.vr_dx + i))
    ET.indent(root)
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True)


_FMI2_VAR = dict(_FMI3_VAR)
_FMI2_VAR["output"] = dict(causality="output", variability="continuous", initial="calculated")


def fmi2_model_description(model: BlockModel, model_id: str, guid: str, *, me: bool, cs: bool,
                           description: str, stop_time: float) -> bytes:
    """FMI 2.0 modelDescription.xml (co-simulation and/or model exchange).

    FMI 2 refers to variables by their 1-based position in ModelVariables;
    ``time`` (value reference 0) is not listed.
    """
    root = ET.Element("fmiModelDescription", fmiVersion="2.0")
    _header(root, model, "guid", guid, description)
    root.set("numberOfEventIndicators", "0")
    if me:
        ET.SubElement(root, "ModelExchange", modelIdentifier=model_id, providesDirectionalDerivative="true",
                      canGetAndSetFMUstate="true", canSerializeFMUstate="false")
    if cs:
        ET.SubElement(root, "CoSimulation", modelIdentifier=model_id, canHandleVariableCommunicationStepSize="true",
                      providesDirectionalDerivative="true", canGetAndSetFMUstate="true",
                      canSerializeFMUstate="false")
    _units_and_experiment(root, model, stop_time)
    mv = ET.SubElement(root, "ModelVariables")
    listed = [v for v in model.variables if v.kind != "time"]
    index = {v.vr: k + 1 for k, v in enumerate(listed)}
    for v in listed:
        attrs = dict(name=v.name, valueReference=str(v.vr))
        spec = _FMI2_VAR[v.kind]
        attrs.update({k: spec[k] for k in ("causality", "variability")})
        attrs["variability"] = _variability(model, v, spec)
        if "initial" in spec and v.kind not in ("input",):
            attrs["initial"] = spec["initial"]
        if v.description:
            attrs["description"] = v.description
        if v.ftype != "Real":
            attrs["variability"] = "discrete"     # FMI 2: Integer and Boolean variables are never continuous
        sv = ET.SubElement(mv, "ScalarVariable", attrs)
        real = {}
        if v.start is not None:
            real["start"] = (("true" if v.start else "false") if v.ftype == "Boolean" else
                             str(int(v.start)) if v.ftype == "Integer" else _fmt(v.start))
        if v.unit and v.ftype == "Real":
            real["unit"] = v.unit
        if v.state_vr is not None:
            real["derivative"] = str(index[v.state_vr])
        ET.SubElement(sv, v.ftype, real)
    ms = ET.SubElement(root, "ModelStructure")
    idx = lambda vrs: " ".join(str(index[vr]) for vr in vrs)
    if model.ny:
        outs = ET.SubElement(ms, "Outputs")
        for j in range(model.ny):
            ET.SubElement(outs, "Unknown", index=str(index[model.vr_y + j]),
                          dependencies=idx(model.output_dependencies(j)))
    if model.nx:
        ders = ET.SubElement(ms, "Derivatives")
        for i in range(model.nx):
            ET.SubElement(ders, "Unknown", index=str(index[model.vr_dx + i]),
                          dependencies=idx(model.derivative_dependencies(i)))
    initial = sorted([index[model.vr_y + j] for j in range(model.ny)] + [index[model.vr_dx + i] for i in range(model.nx)])
    if initial:
        iu = ET.SubElement(ms, "InitialUnknowns")
        for k in initial:
            ET.SubElement(iu, "Unknown", index=str(k))
    ET.indent(root)
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True)
