"""FmuBlock: any FMI 2.0 / 3.0 FMU, co-simulation or model exchange, as a meshflight block.

Ports come from the modelDescription (causality input/output; ``y[1]``…
``y[n]`` scalars or FMI 3 arrays form one port of size n; units carried
over), direct feedthrough from ModelStructure/Outputs (no dependency list
means "all inputs", the conservative default).  The co-simulation master
steps a group of FmuBlocks through :meth:`FmuBlock.numeric_group` (see
:mod:`.stepping`), the linearizer calls :meth:`FmuBlock.linearize_block`.

In a topology file::

    [[blocks]]
    name = "v1"
    type = "FMU"
    params = { path = "v1.fmu", "x.position" = -5.0, tau = 0.1 }

``params`` holds ``path`` (relative to the topology file), optionally
``interface`` (``"auto"``, ``"cs"``, ``"me"``) and ``coupling``, and
start values by FMI variable name.  For FMUs exported by meshflight the
block's initial-condition parameters (``x0``, ``v0`` of a LagVehicle) are
accepted too and set the state they start.
"""
from __future__ import annotations

import json
import os
import re
import zipfile
from collections import OrderedDict
from typing import Any

import numpy as np

from meshflight.components.base import Block, Parameter, REQUIRED
from meshflight.components.errors import FMUError

from . import archive
from .values import FLOATS, INT_RANGE, ValueTypeError, check_signal_type, start_value, to_fmi

_INDEXED = re.compile(r"^(.*)\[(\d+)\]$")


class FmuInfo:
    """What an FMU file declares, read once: version, interfaces, variables, structure.

    Parameters
    ----------
    path : str
        The ``.fmu`` file.
    """

    def __init__(self, path: str):
        from fmpy import read_model_description
        if not os.path.isfile(path):
            raise FMUError("FMU file not found", file=path)
        if not zipfile.is_zipfile(path):
            raise FMUError("not an FMU (the file is not a zip archive)", file=path)
        # entries and XML checked here, before fmpy reads or extracts anything (zip bombs, traversal, entities)
        root = archive.parse_xml(archive.read_member(path, "modelDescription.xml"), path, "modelDescription.xml")
        version = root.get("fmiVersion", "?")
        if version != "2.0" and not version.startswith("3."):
            raise FMUError(f"FMI version {version} is not supported (FMI 2.0 and 3.0 are)", file=path)
        try:
            md = read_model_description(path, validate=False)
        except Exception as e:  # noqa: BLE001 - fmpy raises many kinds for a bad archive
            raise FMUError(f"cannot read modelDescription.xml: {e}", file=path) from None
        if md.fmiVersion not in ("2.0",) and not str(md.fmiVersion).startswith("3."):
            raise FMUError(f"FMI version {md.fmiVersion} is not supported (FMI 2.0 and 3.0 are)", file=path)
        self.path, self.md = path, md
        self.version = 2 if md.fmiVersion == "2.0" else 3
        self.by_name = {v.name: v for v in md.modelVariables}
        self.meta = {}
        self._directional, self._get_set = {}, {}
        with zipfile.ZipFile(path) as zf:
            if "resources/meshflight.json" in zf.namelist():
                try:
                    self.meta = json.loads(archive.read_member(path, "resources/meshflight.json", 1024 ** 2))
                except ValueError as e:
                    raise FMUError(f"resources/meshflight.json is not valid JSON ({e})", file=path) from None
                if not isinstance(self.meta, dict):
                    raise FMUError("resources/meshflight.json must hold a JSON object", file=path)
            # fmpy does not read FMI 3's providesDirectionalDerivatives; take it from the XML
            for tag, key in (("CoSimulation", "cs"), ("ModelExchange", "me")):
                el = root.find(tag)
                if el is not None:
                    flag = el.get("providesDirectionalDerivative") or el.get("providesDirectionalDerivatives")
                    self._directional[key] = flag in ("true", "1")
                    flag = el.get("canGetAndSetFMUstate") or el.get("canGetAndSetFMUState")
                    self._get_set[key] = flag in ("true", "1")
        self.states = []
        for d in md.derivatives:
            s = d.variable.derivative
            if s is not None:
                self.states.append((s, d.variable))

    def interfaces(self) -> list[str]:
        out = []
        if self.md.coSimulation is not None:
            out.append("cs")
        if self.md.modelExchange is not None:
            out.append("me")
        return out

    def provides_directional(self, interface: str) -> bool:
        return self._directional.get(interface, False)

    def can_get_set_state(self, interface: str) -> bool:
        """``canGetAndSetFMUstate`` of one interface (FMI 2 spelling, or FMI 3's ``canGetAndSetFMUState``)."""
        return self._get_set.get(interface, False)


def _size(v) -> int:
    dims = getattr(v, "dimensions", None) or []
    n = 1
    for d in dims:
        if d.start is None:
            raise FMUError(f"variable {v.name!r} has a dimension set by a structural parameter; not supported")
        n *= int(d.start)
    return n


def _ports(info: FmuInfo, causality: str) -> "OrderedDict[str, dict]":
    """Group the FMU's real variables of one causality into ports (``y[1]``… form one port)."""
    ports: "OrderedDict[str, dict]" = OrderedDict()
    for v in info.md.modelVariables:
        if v.causality != causality:
            continue
        try:
            check_signal_type(v, causality)
        except ValueTypeError as e:
            raise FMUError(f"{e}; it cannot be connected", file=info.path) from None
        m = _INDEXED.match(v.name)
        base, k = (m.group(1), int(m.group(2))) if m else (v.name, None)
        unit = v.unit or (v.declaredType.unit if v.declaredType is not None else None) or ""
        p = ports.setdefault(base, {"vars": [], "unit": unit, "index": []})
        n = _size(v)
        p["vars"].append((v, n))
        p["index"].append(k if k is not None else 0)
    for name, p in ports.items():
        order = np.argsort(p["index"], kind="stable")
        p["vars"] = [p["vars"][i] for i in order]
        p["size"] = sum(n for _, n in p["vars"])
    return ports


class _FmuCompiled:
    """Stand-in for :class:`~meshflight.components.base.CompiledBlock`: structure only.

    An FMU is a black box: it is neither affine nor batched through casadi;
    the master steps it through :meth:`FmuBlock.numeric_group`.
    """

    is_affine = False
    time_varying = False
    uses_theta = False
    out_fn = deriv_fn = update_fn = jac_fn = None

    def __init__(self, block: "FmuBlock"):
        self.feedthrough = dict(block._feedthrough)
        self.n_u = sum(p.size for p in block.inputs.values())
        self.n_y = sum(p.size for p in block.outputs.values())
        self.n_cont, self.n_disc = block.n_cont, block.n_disc
        self.input_slices, self.output_slices = {}, {}
        k = 0
        for n, p in block.inputs.items():
            self.input_slices[n] = slice(k, k + p.size)
            k += p.size
        k = 0
        for n, p in block.outputs.items():
            self.output_slices[n] = slice(k, k + p.size)
            k += p.size


class FmuBlock(Block):
    """A block whose dynamics live in an FMU, stepped through fmpy.

    Parameters
    ----------
    name : str
        Block name.
    path : str
        The FMU file.
    interface : {"auto", "cs", "me"}
        Co-simulation (``doStep``) or model exchange (integrated over each
        communication step with the inputs held); ``auto`` prefers CS.
    coupling : {"direct", "after_step"}
        ``direct``: an output at t_k is read after the inputs of t_k are set
        (meshflight's Gauss–Seidel convention).  ``after_step``: outputs are
        those read right after the last doStep, computed with the inputs of
        t_{k-1} — the convention of Jacobi masters such as libcosim and
        ``fmpy.ssp`` (see docs/fmi.md).
    fmu_timeout : float
        Seconds a ``doStep``, initialization or event-iteration call may take
        before it is abandoned with an :class:`FMUError` (0: no limit).  These
        calls run on a worker thread (:mod:`.watchdog`), so Ctrl-C interrupts
        an FMU stuck in one either way.
    **start_values
        Start values by FMI variable name (or, for meshflight FMUs, by the
        exported block's initial-condition parameter name).

    Attributes
    ----------
    info : FmuInfo
    jacobian_method : str
        ``"directional"`` if the FMU provides directional derivatives, else ``"central"``.
    """

    type_name = "FMU"
    is_fmu = True
    parameters = (
        Parameter("path", REQUIRED, kind="str", doc="FMU file (relative to the topology file)"),
        Parameter("interface", "auto", kind="str", doc="auto, cs (co-simulation) or me (model exchange)"),
        Parameter("coupling", "direct", kind="str", doc="direct (Gauss–Seidel) or after_step (Jacobi masters)"),
        Parameter("fmu_timeout", 0.0, unit="s", doc="seconds a doStep or initialization call may take before it "
                  "is abandoned with an error (0: no limit; Ctrl-C interrupts a stuck call either way)"),
    )

    def __init__(self, name: str, **params: Any):
        known = {p.name for p in self.parameters}
        self._starts_given = {k: v for k, v in params.items() if k not in known}
        super().__init__(name, **{k: v for k, v in params.items() if k in known})

    def setup(self) -> None:
        path = os.path.abspath(self.params["path"])
        self.params["path"] = path
        try:
            info = FmuInfo(path)
        except FMUError as e:
            # the loader puts an error naming parameter 'path' on that key's line; the detail keeps the FMU's name
            raise FMUError(f"block {self.name!r}: parameter 'path': cannot load the FMU {os.path.basename(path)!r}: "
                           f"{e.detail}", file=path, block=self.name) from None
        self.info = info
        have = info.interfaces()
        want = self.params["interface"]
        if want not in ("auto", "cs", "me"):
            raise FMUError(f"block {self.name!r}: interface must be auto, cs or me, got {want!r}", file=path,
                           block=self.name)
        if want == "auto":
            if not have:
                raise FMUError("the FMU declares neither co-simulation nor model exchange", file=path, block=self.name)
            want = have[0]
        elif want not in have:
            full = {"cs": "co-simulation", "me": "model exchange"}
            raise FMUError(f"block {self.name!r}: the FMU (FMI {info.version}) does not provide {full[want]} "
                           f"(it provides: {', '.join(full[h] for h in have) or 'nothing'})", file=path, block=self.name)
        self.interface = want
        if self.params["coupling"] not in ("direct", "after_step"):
            raise FMUError(f"block {self.name!r}: coupling must be 'direct' or 'after_step', got "
                           f"{self.params['coupling']!r}", file=path, block=self.name)
        self.jacobian_method = "directional" if info.provides_directional(want) else "central"
        for v in info.md.modelVariables:
            # clocks tick partitions the master would have to activate; stepping past them would be wrong
            if v.type == "Clock":
                raise FMUError(f"block {self.name!r}: variable {v.name!r} is a Clock; clocked FMUs (FMI 3 clocks) "
                               "are not supported", file=path, block=self.name)
        self.input_ports, self.output_ports = _ports(info, "input"), _ports(info, "output")
        # an FMU input has a start value, so it may stay unconnected, unless meshflight exported
        # the FMU from a block whose input was required
        required = set(info.meta.get("required_inputs", []))
        for n, p in self.input_ports.items():
            try:
                v0 = [start_value(v) for v, _ in p["vars"]]
            except ValueTypeError as e:
                raise FMUError(str(e), file=path, block=self.name) from None
            self.declare_input(n, p["size"], p["unit"], optional=n not in required,
                               default=v0[0] if len(set(v0)) == 1 else 0.0)
        deps = {u.variable.name: u.dependencies for u in info.md.outputs}
        in_var = {v.name: n for n, p in self.input_ports.items() for v, _ in p["vars"]}
        self._feedthrough = {}
        for n, p in self.output_ports.items():
            ft: set[str] = set()
            for v, _ in p["vars"]:
                d = deps.get(v.name)
                ft |= set(self.input_ports) if d is None else {in_var[x.name] for x in d if x.name in in_var}
            self._feedthrough[n] = tuple(i for i in self.input_ports if i in ft)
            self.declare_output(n, p["size"], p["unit"], feedthrough=self._feedthrough[n])
        self.start_values = self._resolve_starts(self._starts_given)
        # states are declared when the FMU lists them (ME, or CS with Derivatives): the linearizer needs them,
        # and a CS FMU linearized without them would pass for a static gain
        x0 = []
        for s, _ in info.states:
            x0.append(float(self.start_values[s.name]) if s.name in self.start_values else start_value(s))
        if info.states:
            self.declare_continuous_state("x", len(info.states), np.array(x0))
        # a meshflight CS export of a sampled block exposes its discrete states as "xd.*" (local, discrete,
        # initial exact): declared, they make the diagram discrete and are linearized through doStep
        self.discrete_vars = []
        if want == "cs" and info.meta:
            self.discrete_vars = [v for v in info.md.modelVariables if v.name.startswith("xd.")
                                  and v.causality == "local" and v.variability == "discrete" and v.initial == "exact"]
        if self.discrete_vars:
            self.declare_discrete_state("xd", len(self.discrete_vars), np.array(
                [float(self.start_values[v.name]) if v.name in self.start_values else start_value(v)
                 for v in self.discrete_vars]))
        de = info.md.defaultExperiment
        self.step_size = float(info.meta.get("sample_time") or (de.stepSize if de is not None and de.stepSize
                                                                 else 0.0) or 0.01)
        self.state_vrs = [s.valueReference for s, _ in info.states][: self.n_cont]
        self.derivative_vrs = [d.valueReference for _, d in info.states][: self.n_cont]

    def _resolve_starts(self, given: dict) -> dict:
        aliases = self.info.meta.get("initial_parameters", {})
        out = {}
        for k, v in given.items():
            name = aliases.get(k, k)
            var = self.info.by_name.get(name)
            if var is None:
                known = ", ".join(sorted(n for n, x in self.info.by_name.items()
                                         if x.causality in ("parameter", "input") or x.initial in ("exact", "approx")))
                raise FMUError(f"block {self.name!r}: the FMU has no variable {k!r} to set "
                               f"(settable: {known or 'none'})", file=self.info.path, block=self.name)
            if var.type not in FLOATS and var.type not in INT_RANGE and var.type not in ("Boolean", "Enumeration"):
                raise FMUError(f"block {self.name!r}: variable {k!r} is a {var.type}; only numeric start values "
                               "(real, integer, Boolean, enumeration) can be set", file=self.info.path,
                               block=self.name)
            if (isinstance(v, bool) and var.type != "Boolean") or not isinstance(v, (int, float)):
                raise FMUError(f"block {self.name!r}: start value of {k!r} ({var.type}) must be a number, got {v!r}",
                               file=self.info.path, block=self.name)
            try:
                to_fmi(var, float(v), self.info.version)
            except ValueTypeError as e:
                raise FMUError(f"block {self.name!r}: start value: {e}", file=self.info.path, block=self.name) from None
            if var.causality == "output" or var.initial == "calculated" or var.variability == "constant":
                raise FMUError(f"block {self.name!r}: variable {k!r} ({var.causality}, initial "
                               f"{var.initial}) has no settable start value", file=self.info.path, block=self.name)
            out[name] = float(v)
        return out

    # -- framework hooks --------------------------------------------------------------
    def signature(self) -> tuple:
        return (type(self), self.params["path"], self.interface, self.params["coupling"])

    def compiled(self) -> _FmuCompiled:
        if self._compiled is None:
            self._compiled = _FmuCompiled(self)
        return self._compiled

    def derivatives(self, t, xc, xd, u, theta):
        raise FMUError(f"block {self.name!r} is an FMU: its dynamics are not symbolic", block=self.name)

    def output(self, t, xc, xd, u, theta):
        raise FMUError(f"block {self.name!r} is an FMU: its outputs are not symbolic", block=self.name)

    def evaluate(self, t: float = 0.0, xc=None, xd=None, u: dict | None = None, theta: int = 0) -> dict:
        """Outputs (and, with states, derivatives) at one point, through a fresh FMU instance."""
        from .stepping import FmuInstance
        inst = FmuInstance(self, instance_name=f"{self.name}_eval")
        try:
            uvec = self._stack_inputs(u)
            inst.set_inputs(uvec)
            if xc is not None and self.n_cont:
                inst.set_states(np.asarray(xc, float), t)
            y = inst.get_outputs(t)
            outs, k = {}, 0
            for n, p in self.outputs.items():
                outs[n] = y[k:k + p.size]
                k += p.size
            dx = inst.get_derivatives(t) if self.n_cont else np.zeros(0)
            return {"y": outs, "dxc": dx, "xd_next": np.zeros(0)}
        finally:
            inst.free()

    def _stack_inputs(self, u: dict | None) -> np.ndarray:
        u = u or {}
        unknown = sorted(set(u) - set(self.inputs))
        if unknown:
            raise FMUError(f"block {self.name!r} has no input {unknown[0]!r} (inputs: {', '.join(self.inputs)})",
                           block=self.name, port=unknown[0])
        parts = [np.broadcast_to(np.asarray(u.get(n, p.default), float), (p.size,)) for n, p in self.inputs.items()]
        return np.concatenate(parts) if parts else np.zeros(0)

    def numeric_group(self, blocks: list["FmuBlock"], h: float, in_idx: np.ndarray, out_idx: np.ndarray):
        """Stepper the co-simulation master uses for a group of FmuBlocks (see :mod:`.stepping`)."""
        from .stepping import FmuGroup
        return FmuGroup(blocks, h, in_idx, out_idx)

    def linearize_block(self, xc, xd, u, theta) -> dict:
        """Jacobians at an operating point, from directional derivatives or central differences.

        Returns the matrices of :meth:`CompiledBlock.affine` (``Acc`` … ``y0``)
        plus ``method`` (``"directional"`` or ``"central"``).
        """
        from .jacobian import linearize_discrete_fmu, linearize_fmu
        if int(self.info.meta.get("n_modes", 1)) > 1:
            raise FMUError(f"block {self.name!r}: the FMU is a channel with its own random mode process; it "
                           "cannot be linearized as a black box (load the SSP archive with ssp.native=true, "
                           "which rebuilds the channel natively, to analyze it)", file=self.info.path,
                           block=self.name)
        if self.n_disc:
            return linearize_discrete_fmu(self, np.asarray(xc, float).reshape(-1), np.asarray(xd, float).reshape(-1),
                                          np.asarray(u, float).reshape(-1) if not isinstance(u, dict)
                                          else self._stack_inputs(u))
        return linearize_fmu(self, np.asarray(xc, float).reshape(-1), np.asarray(u, float).reshape(-1)
                             if not isinstance(u, dict) else self._stack_inputs(u))
