"""From a native block to compiled C: the symbolic model, its variables, casadi code, gcc.

An exported FMU carries one block.  :class:`BlockModel` re-derives the
block's dynamics with its scalar parameters as casadi symbols (so they stay
parameters of the FMU), lays out the value references shared by the FMI 2
and FMI 3 wrappers (``fmus/c/mf_core.h``), and writes

* ``mf_casadi.c`` — casadi's code generator on four functions of
  ``(t, xc, xd, u, p)``: outputs, state derivatives, discrete update and the
  dense Jacobian ``∂(ẋc, y)/∂(xc, u)`` behind the directional derivatives;
* ``mf_model.h`` — sizes, offsets, start values, and for LTI blocks the exact
  zero-order-hold matrices Φ = e^{A h}, Γ = ∫₀ʰ e^{As} ds [B, A_d, f0]
  for the communication step h (the master's own discretization,
  :func:`meshflight.components.discretize.zoh_matrices`).

:func:`compile_library` builds the shared library with the system C compiler.
"""
from __future__ import annotations

import os
import platform
import shutil
import subprocess
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from meshflight.components.errors import FMUError
from meshflight.components.parameter_data import data_parameters

from .values import element_units

C_DIR = os.path.join(os.path.dirname(os.path.abspath(__file__)), "c")


@dataclass
class Variable:
    """One scalar FMI variable of an exported block.

    ``kind`` is one of ``time, input, output, parameter, state, derivative,
    discrete``; ``state_vr`` is set for derivatives.
    """

    name: str
    vr: int
    kind: str
    start: float | None = None
    unit: str = ""
    description: str = ""
    state_vr: int | None = None
    ftype: str = "Real"        # FMI 2 type of an input or output: Real, Integer or Boolean (a TypeCast)


@dataclass
class BlockModel:
    """Symbolic model and FMI variable layout of one native block.

    Parameters
    ----------
    block : Block
        A native meshflight block (single mode, no algebraic outputs of θ).
    sample_time : float
        Communication step h for which the CS step matrices are computed.
    """

    block: object
    sample_time: float
    variables: list[Variable] = field(default_factory=list)

    def __post_init__(self):
        b = self.block
        self.n_modes = int(getattr(b, "n_modes", 1))
        if self.n_modes > 1 and not (hasattr(b, "received") and hasattr(b, "mode_transition")):
            raise FMUError(f"block {b.name!r} ({b.type_name}) has {b.n_modes} modes but is not a lossy channel; "
                           "only Bernoulli and Gilbert–Elliott channels export their mode process", block=b.name)
        if not (self.sample_time > 0 and np.isfinite(self.sample_time)):
            raise FMUError(f"export step must be a positive number, got {self.sample_time}", block=b.name)
        self.nx, self.nxd = b.n_cont, b.n_disc
        self.nu = sum(p.size for p in b.inputs.values())
        self.ny = sum(p.size for p in b.outputs.values())
        self._symbolic()
        self._layout()
        self._step_matrices()

    # -- symbolic dynamics with parameters as symbols -------------------------------
    def _symbolic(self):
        b = self.block
        t = ca.SX.sym("t")
        xc, xd, uvec = ca.SX.sym("xc", self.nx), ca.SX.sym("xd", self.nxd), ca.SX.sym("u", self.nu)
        u, k = {}, 0
        for n, p in b.inputs.items():
            u[n] = uvec[k:k + p.size]
            k += p.size
        # the data parameters (components.parameter_data) become symbols, so they stay parameters of the FMU;
        # the block is not changed: its dynamics are evaluated on a view reading the symbols
        data = set(data_parameters(b))
        candidates = [p for p in b.parameters if p.name in data]
        syms = {p.name: ca.SX.sym(p.name) for p in candidates}
        # a channel's mode θ is the last casadi parameter; the C core draws it (mf_core.c, mf_draw)
        theta = ca.SX.sym("theta") if self.n_modes > 1 else 0
        exprs = self._expressions(b.bound(syms) if syms else b, t, xc, xd, u, theta)
        dx, y, xn = exprs
        # an output of discrete states alone (no time, continuous state or input: a DiscreteStateSpace with
        # D = 0) changes only when they update, once per step: declared variability="discrete"
        cont = ca.vertcat(t, xc, uvec)
        self.discrete_outputs = {j for j in range(self.ny)
                                 if self.nxd and ca.depends_on(y[j], xd) and not ca.depends_on(y[j], cont)}
        allx = ca.vertcat(dx, y, xn)
        self.params = [p for p in candidates if ca.depends_on(allx, syms[p.name])]
        plist = [syms[p.name] for p in self.params] + ([theta] if self.n_modes > 1 else [])
        pvec = ca.vertcat(*plist) if plist else ca.SX(0, 1)
        self.np_ = len(self.params)
        args, names = [t, xc, xd, uvec, pvec], ["t", "xc", "xd", "u", "p"]
        self.fn_out = ca.Function("mf_out", args, [ca.densify(y)], names, ["y"])
        self.fn_deriv = ca.Function("mf_deriv", args, [ca.densify(dx)], names, ["dxc"])
        self.fn_update = ca.Function("mf_update", args, [ca.densify(xn)], names, ["xd_next"])
        J = ca.jacobian(ca.vertcat(dx, y), ca.vertcat(xc, uvec))
        self.fn_jac = ca.Function("mf_jac", args, [ca.densify(J)], names, ["jac"])
        # structure: which outputs / derivatives depend on which states and inputs
        z = ca.vertcat(xc, uvec)
        self.dep_y = np.array(ca.DM(ca.jacobian(y, z).sparsity(), 1)).astype(bool).reshape(self.ny, self.nx + self.nu)
        self.dep_dx = np.array(ca.DM(ca.jacobian(dx, z).sparsity(), 1)).astype(bool).reshape(self.nx, self.nx + self.nu)
        cb = b.compiled()
        self.lti = bool(cb.is_affine and not cb.time_varying)
        self.p0 = np.array([b.params[p.name] for p in self.params] + ([0.0] if self.n_modes > 1 else []), float)

    def _expressions(self, b, t, xc, xd, u, theta=0):
        yd = b.output(t, xc, xd, u, theta)
        parts = []
        for n, p in b.outputs.items():
            e = ca.SX(yd[n]) if not isinstance(yd[n], ca.SX) else yd[n]
            parts.append(ca.reshape(e, p.size, 1))
        y = ca.vertcat(*parts) if parts else ca.SX(0, 1)
        dx = ca.reshape(ca.SX(b.derivatives(t, xc, xd, u, theta)), self.nx, 1)
        xn = ca.reshape(ca.SX(b.update(t, xc, xd, u, theta)), self.nxd, 1)
        return dx, y, xn

    # -- value references ------------------------------------------------------------------
    def _layout(self):
        b = self.block
        V = self.variables
        V.append(Variable("time", 0, "time", unit="s", description="simulation time"))
        taken = {"time"}

        def scalar_names(base, size):
            return [base] if size == 1 else [f"{base}[{i + 1}]" for i in range(size)]

        def add(name, kind, start=None, unit="", description="", state_vr=None):
            if name in taken:
                raise FMUError(f"block {b.name!r} ({b.type_name}): two FMU variables would be called {name!r}",
                               block=b.name)
            taken.add(name)
            V.append(Variable(name, len(V), kind, start, unit, description, state_vr))
            return V[-1]

        self.vr_u = len(V)
        for n, p in b.inputs.items():
            for s, u, ft in zip(scalar_names(n, p.size), element_units(p.unit, p.size), _fmi2_types(b, p)):
                add(s, "input", p.default, u, f"input {n}").ftype = ft
        self.vr_y = len(V)
        for n, p in b.outputs.items():
            for s, u, ft in zip(scalar_names(n, p.size), element_units(p.unit, p.size), _fmi2_types(b, p)):
                add(s, "output", None, u, f"output {n}").ftype = ft
        self.vr_p = len(V)
        for p in self.params:
            add(p.name, "parameter", float(b.params[p.name]), p.unit, p.doc)
        self.vr_theta = self.vr_seed = len(V)
        if self.n_modes > 1:
            # right after the parameters: the casadi functions read θ as their last parameter
            add("theta", "mode", None, "1", f"channel mode (0 … {self.n_modes - 1}, drawn by the FMU each step)")
            self.vr_seed = len(V)
            add("seed", "parameter", 1.0, "1", "seed of the FMU's mode process (an integer)")
        self.vr_x = len(V)
        x0 = b.initial_continuous
        self.state_names = []
        for n, st in b.continuous_states.items():
            for i, (s, u) in enumerate(zip(scalar_names(f"x.{n}", st.size), element_units(st.unit, st.size))):
                add(s, "state", float(x0[st.offset + i]), u, f"continuous state {n}")
                self.state_names.append(s)
        self.vr_dx = len(V)
        for n, st in b.continuous_states.items():
            for i, (s, u) in enumerate(zip(scalar_names(f"x.{n}", st.size), element_units(st.unit, st.size))):
                # the derivative's unit is the state's per second ("m" -> "m/s"; dimensionless -> "1/s")
                du = "" if not u else ("1/s" if u == "1" else f"{u}/s")
                add(f"der({s})", "derivative", None, du, f"derivative of {n}",
                    state_vr=self.vr_x + st.offset + i)
        self.vr_xd = len(V)
        xd0 = b.initial_discrete
        for n, st in b.discrete_states.items():
            for i, (s, u) in enumerate(zip(scalar_names(f"xd.{n}", st.size), element_units(st.unit, st.size))):
                add(s, "discrete", float(xd0[st.offset + i]), u, f"discrete state {n}")
        self.nv = len(V)
        self.initial_map = _initial_parameter_map(b, self.state_names)

    def output_dependencies(self, j: int) -> list[int]:
        """Value references (states, inputs) output ``j`` depends on."""
        return [self._col_vr(c) for c in np.flatnonzero(self.dep_y[j])]

    def derivative_dependencies(self, i: int) -> list[int]:
        """Value references (states, inputs) derivative ``i`` depends on."""
        return [self._col_vr(c) for c in np.flatnonzero(self.dep_dx[i])]

    def _col_vr(self, c: int) -> int:
        return self.vr_x + c if c < self.nx else self.vr_u + (c - self.nx)

    # -- the exact ZOH step of an LTI block -----------------------------------------------------
    def _step_matrices(self):
        from meshflight.components.discretize import zoh_matrices
        nx, nu, nxd = self.nx, self.nu, self.nxd
        self.Phi = np.zeros((nx, nx))
        self.Gu, self.Gd, self.g0 = np.zeros((nx, nu)), np.zeros((nx, nxd)), np.zeros(nx)
        if not (self.lti and nx):
            return
        args = [0.0, np.zeros(nx), np.zeros(nxd), np.zeros(nu), self.p0]
        J = np.asarray(self.fn_jac(*args), float)
        A, B = J[:nx, :nx], J[:nx, nx:]
        t, xc, xd, u, p = (ca.SX.sym(s, n) for s, n in (("t", 1), ("xc", nx), ("xd", nxd), ("u", nu), ("p", self.np_)))
        Ad = np.asarray(ca.Function("ad", [t, xc, xd, u, p],
                                    [ca.densify(ca.jacobian(self.fn_deriv(t, xc, xd, u, p), xd))])(*args), float)
        f0 = np.asarray(self.fn_deriv(*args), float).reshape(-1)
        Bin = np.hstack([B, Ad.reshape(nx, nxd), f0.reshape(-1, 1)])
        Phi, Gam = zoh_matrices(A, Bin, self.sample_time)
        self.Phi, self.Gu, self.Gd, self.g0 = Phi, Gam[:, :nu], Gam[:, nu:nu + nxd], Gam[:, -1]

    # -- C sources --------------------------------------------------------------------------------
    def model_header(self, guid: str, model_id: str, has_me: bool, has_cs: bool, rk4_substeps: int) -> str:
        """Text of ``mf_model.h`` for this block."""
        start = np.zeros(self.nv)
        for v in self.variables:
            start[v.vr] = 0.0 if v.start is None else v.start
        al = lambda n: max(n, 1)

        def arr(name, M, n):
            vals = np.zeros(n)
            flat = np.asarray(M, float).reshape(-1)
            vals[:flat.size] = flat
            return f"static const double {name}[{n}] = {{{', '.join(repr(float(x)) for x in vals)}}};\n"

        def padded(M, rows, cols):
            out = np.zeros((al(rows), al(cols)))
            out[:M.shape[0], :M.shape[1]] = M
            return out

        lines = [
            "/* generated by meshflight.fmus.codegen — do not edit */",
            "#ifndef MF_MODEL_H", "#define MF_MODEL_H",
            f'#define MF_GUID "{guid}"', f'#define MF_MODEL_ID "{model_id}"',
            f"#define MF_NX {self.nx}", f"#define MF_NXD {self.nxd}", f"#define MF_NU {self.nu}",
            f"#define MF_NY {self.ny}", f"#define MF_NP {self.np_ + (self.n_modes > 1)}", f"#define MF_NV {self.nv}",
            f"#define MF_NMODES {self.n_modes}", f"#define MF_VR_THETA {self.vr_theta}",
            f"#define MF_VR_SEED {self.vr_seed}",
            f"#define MF_NX_ALLOC {al(self.nx)}", f"#define MF_NXD_ALLOC {al(self.nxd)}",
            f"#define MF_NU_ALLOC {al(self.nu)}",
            f"#define MF_NJAC_ALLOC {al((self.nx + self.ny) * (self.nx + self.nu))}",
            f"#define MF_VR_U {self.vr_u}", f"#define MF_VR_Y {self.vr_y}", f"#define MF_VR_P {self.vr_p}",
            f"#define MF_VR_X {self.vr_x}", f"#define MF_VR_DX {self.vr_dx}", f"#define MF_VR_XD {self.vr_xd}",
            f"#define MF_H {self.sample_time!r}", f"#define MF_LTI {int(self.lti)}",
            f"#define MF_RK4_SUBSTEPS {int(rk4_substeps)}",
            f"#define MF_HAS_ME {int(has_me)}", f"#define MF_HAS_CS {int(has_cs)}", "",
        ]
        text = "\n".join(lines)
        text += arr("MF_START", start, self.nv)
        text += arr("MF_PHI", padded(self.Phi, self.nx, self.nx), al(self.nx) * al(self.nx))
        text += arr("MF_GU", padded(self.Gu, self.nx, self.nu), al(self.nx) * al(self.nu))
        text += arr("MF_GD", padded(self.Gd, self.nx, self.nxd), al(self.nx) * al(self.nxd))
        text += arr("MF_G0", self.g0, al(self.nx))
        P = np.asarray(self.block.mode_transition(), float) if self.n_modes > 1 else np.ones((1, 1))
        pi0 = np.asarray(self.block.initial_mode_distribution(), float) if self.n_modes > 1 else np.ones(1)
        text += arr("MF_PMODE", P, self.n_modes * self.n_modes)
        text += arr("MF_PI0", pi0, self.n_modes)
        return text + "\n#endif\n"

    def write_casadi(self, directory: str) -> str:
        """Generate ``mf_casadi.c`` (the four casadi functions) in ``directory``."""
        cg = ca.CodeGenerator("mf_casadi.c", {"with_header": False, "casadi_int": "long long int"})
        for f in (self.fn_out, self.fn_deriv, self.fn_update, self.fn_jac):
            cg.add(f)
        cwd = os.getcwd()
        try:
            os.chdir(directory)
            cg.generate()
        finally:
            os.chdir(cwd)
        return os.path.join(directory, "mf_casadi.c")


def _fmi2_types(block, port) -> list[str]:
    """FMI 2 type of each element of a native port: Real, or a TypeCast's Integer / Boolean side."""
    from meshflight.components.signal_types import element_types, type_class
    out = []
    for t, _ in element_types(port):
        k = type_class(t)
        if k == "enumeration":
            raise FMUError(f"block {block.name!r} ({block.type_name}): port {port.name!r} is an Enumeration; an "
                           "exported enumeration needs its items declared, which a TypeCast does not have",
                           block=block.name, port=port.name)
        out.append({"float": "Real", "integer": "Integer", "boolean": "Boolean"}[k])
    return out


def _initial_parameter_map(block, state_names: list[str]) -> dict[str, str]:
    """Initial-condition parameters that set exactly one state's start value (``x0`` → ``x.position``)."""
    out = {}
    base = block.initial_continuous
    for p in block.parameters:
        if not p.initial or p.kind != "float":
            continue
        try:
            params = {k: v for k, v in block.params.items() if v is not None}
            params[p.name] = float(params[p.name]) + 1.0
            other = type(block)(block.name, **params)
        except Exception:  # noqa: BLE001 - a perturbed value may be invalid; then there is no map
            continue
        diff = other.initial_continuous - base
        hit = np.flatnonzero(np.abs(diff) > 1e-12)
        if hit.size == 1 and abs(diff[hit[0]] - 1.0) < 1e-12:
            out[p.name] = state_names[hit[0]]
    return out


def platform_dirs() -> tuple[str, str]:
    """FMI 2 and FMI 3 names of this machine's binaries directory."""
    machine = platform.machine().lower()
    system = platform.system()
    if system != "Linux":
        raise FMUError(f"FMU export builds with gcc on Linux; this is {system}")
    if machine in ("x86_64", "amd64"):
        return "linux64", "x86_64-linux"
    if machine in ("aarch64", "arm64"):
        return "linux64", "aarch64-linux"
    raise FMUError(f"FMU export does not know the FMI platform name of a {machine} machine")


def fmi_headers() -> str:
    """Directory of the FMI 2/3 C headers shipped with the installed fmpy."""
    import fmpy
    d = os.path.join(os.path.dirname(fmpy.__file__), "c-code")
    if not os.path.isfile(os.path.join(d, "fmi3Functions.h")):
        raise FMUError(f"the FMI headers are missing from the fmpy installation ({d})")
    return d


def compile_library(build_dir: str, sources: list[str], out: str) -> None:
    """Compile ``sources`` (plus the core) into the shared library ``out`` with the system gcc."""
    cc = os.environ.get("CC") or shutil.which("gcc") or shutil.which("cc")
    if cc is None:
        raise FMUError("FMU export needs a C compiler (gcc) on PATH")
    cmd = [cc, "-shared", "-fPIC", "-O2", "-std=c99", "-fvisibility=hidden", "-Wl,-Bsymbolic", "-DMF_FMU_STATE_DEFINED",
           "-I", build_dir, "-I", C_DIR, "-I", fmi_headers(),
           "-o", out, os.path.join(C_DIR, "mf_core.c"), *sources, "-lm"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode:
        raise FMUError(f"compiling the FMU library failed ({os.path.basename(cc)} exit {proc.returncode}): "
                       f"{proc.stderr.strip()[-600:]}", file=out)
