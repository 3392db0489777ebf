"""Export a native block as an FMU: FMI 3.0 or 2.0, model exchange or co-simulation.

The FMU holds generated C only (no Python at load time): casadi's code for
the block's functions plus the meshflight core (``fmus/c``), compiled with
the system gcc into ``binaries/<platform>/<modelIdentifier>.so``.  A
co-simulation FMU steps with a fixed internal step equal to the export
communication step h (the topology's ``sample_time``):

* LTI blocks: the exact zero-order-hold step x⁺ = Φ x + Γ u of the master
  (:func:`meshflight.components.discretize.zoh_matrices`), computed at export time;
  a doStep of m·h takes m such sub-steps;
* other blocks: RK4, ``rk4_substeps`` per h (inputs held);
* a step that is not a multiple of h: ⌈H/h⌉ equal RK4 sub-steps.

``resources/meshflight.json`` records the block type and parameters so that
meshflight can rebuild the native block when it meets its own FMU (SSP
import).  FMUs built for users go to :func:`cache_dir`.
"""
from __future__ import annotations

import hashlib
import json
import os
import tempfile
import uuid
import zipfile

import numpy as np

from meshflight.components.errors import FMUError

from .codegen import C_DIR, BlockModel, compile_library, platform_dirs
from .modeldesc import fmi2_model_description, fmi3_model_description

#: RK4 sub-steps per communication step for blocks that are not LTI
RK4_SUBSTEPS = 10


def cache_dir() -> str:
    """Directory for FMUs built for users: ``$MESHFLIGHT_CACHE/fmus`` or ``~/.cache/meshflight/fmus``."""
    base = os.environ.get("MESHFLIGHT_CACHE") or os.path.join(os.path.expanduser("~"), ".cache", "meshflight")
    d = os.path.join(base, "fmus")
    os.makedirs(d, exist_ok=True)
    return d


def _jsonable(v):
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    return v


def block_record(block) -> dict:
    """What ``resources/meshflight.json`` says about a block (type and parameter values)."""
    return {"type": block.type_name, "name": block.name,
            "params": {k: _jsonable(v) for k, v in block.params.items() if v is not None}}


def _model_id(name: str) -> str:
    ident = "".join(c if (c.isalnum() or c == "_") else "_" for c in name)
    return ident if ident and not ident[0].isdigit() else f"mf_{ident}"


def _sources_digest() -> str:
    # the C core and the Python that writes the model description and the model's C: a cached FMU
    # built by other code (e.g. before outputs could be declared discrete) is not reused
    h = hashlib.sha256()
    here = os.path.dirname(os.path.abspath(__file__))
    files = [os.path.join(C_DIR, f) for f in sorted(os.listdir(C_DIR))]
    # (ssp_units.py: the BaseUnit definitions written into UnitDefinitions)
    for f in files + [os.path.join(here, n) for n in ("codegen.py", "modeldesc.py", "ssp_units.py")]:
        with open(f, "rb") as fh:
            h.update(fh.read())
    return h.hexdigest()[:16]


def export_key(block, sample_time: float, fmi_version: int, interface: str) -> str:
    """Digest identifying an export (block, parameters, step, FMI flavour, C sources)."""
    rec = block_record(block)
    rec.update(sample_time=float(sample_time), fmi_version=int(fmi_version), interface=interface,
               x0=block.initial_continuous.tolist(), xd0=block.initial_discrete.tolist(), c=_sources_digest(),
               rk4=RK4_SUBSTEPS)
    return hashlib.sha256(json.dumps(rec, sort_keys=True).encode()).hexdigest()[:20]


def export_fmu(block, path: str, *, fmi_version: int = 3, interface: str = "me", sample_time: float = 0.01,
               stop_time: float = 10.0, model_identifier: str | None = None) -> str:
    """Write ``block`` as an FMU file.

    Parameters
    ----------
    block : Block
        A native meshflight block (not an :class:`~.block.FmuBlock`).  A Bernoulli or Gilbert–Elliott
        channel exports as co-simulation only, with its mode process inside: θ(0) drawn from the
        initial distribution, θ(k+1) from row θ(k) of the transition matrix after every step, from a
        generator seeded by the FMU parameter ``seed``; the mode is the variable ``theta``.
    path : str
        The ``.fmu`` file to write (directories are created).
    fmi_version : {3, 2}
    interface : {"me", "cs"}
        Model exchange or co-simulation.  Blocks with discrete states export
        only as co-simulation.
    sample_time : float
        Communication step h the co-simulation step matrices are computed for.
    stop_time : float
        DefaultExperiment stop time.
    model_identifier : str, optional
        Defaults to the block name made a C identifier.

    Returns
    -------
    str
        ``path``.

    Raises
    ------
    FMUError
        For an unsupported block, version or interface, or a failed compilation.
    """
    if fmi_version not in (2, 3):
        raise FMUError(f"FMI version must be 2 or 3, got {fmi_version!r}", block=block.name)
    if interface not in ("me", "cs"):
        raise FMUError(f"interface must be 'me' (model exchange) or 'cs' (co-simulation), got {interface!r}",
                       block=block.name)
    if getattr(block, "is_fmu", False):
        raise FMUError(f"block {block.name!r} is already an FMU ({block.params.get('path')})", block=block.name)
    model = BlockModel(block, float(sample_time))
    _refuse_flavour(block, model, fmi_version, interface)
    me, cs = interface == "me", interface == "cs"
    model_id = model_identifier or _model_id(block.name)
    key = export_key(block, sample_time, fmi_version, interface)
    guid = "{" + str(uuid.uuid5(uuid.NAMESPACE_URL, f"meshflight:{key}")) + "}"
    desc = f"meshflight {block.type_name} block {block.name!r} " + \
           ("co-simulation, fixed internal step %g s" % sample_time if cs else "model exchange")
    if fmi_version == 3:
        xml = fmi3_model_description(model, model_id, guid, me=me, cs=cs, description=desc, stop_time=stop_time)
        wrapper, plat = "fmi3.c", platform_dirs()[1]
    else:
        xml = fmi2_model_description(model, model_id, guid, me=me, cs=cs, description=desc, stop_time=stop_time)
        wrapper, plat = "fmi2.c", platform_dirs()[0]
    sources = [os.path.join(C_DIR, wrapper)] + ([os.path.join(C_DIR, "fmi3_stubs.c")] if fmi_version == 3 else [])
    meta = block_record(block)
    meta.update(fmi_version=fmi_version, interface=interface, sample_time=float(sample_time),
                lti=model.lti, initial_parameters=model.initial_map, rk4_substeps=RK4_SUBSTEPS,
                required_inputs=[n for n, p in block.inputs.items() if not p.optional], n_modes=model.n_modes)
    header = model.model_header(guid, model_id, me, cs, RK4_SUBSTEPS)
    _build_archive(model, path, model_id, header, xml, meta, wrapper, plat, sources)
    return path


def _refuse_flavour(block, model: BlockModel, fmi_version: int, interface: str) -> None:
    """Refuse an FMI version / interface the block's model cannot be exported as (:class:`FMUError`)."""
    if interface == "me" and model.n_modes > 1:
        raise FMUError(f"block {block.name!r} ({block.type_name}) is a channel: its mode process steps once per "
                       "communication step, so it exports as co-simulation only (--interface cs)", block=block.name)
    if any(v.ftype != "Real" for v in model.variables) and (fmi_version != 2 or interface != "cs"):
        # fmi2.c reads and writes Integer and Boolean variables; fmi3.c has Float64 only
        raise FMUError(f"block {block.name!r} ({block.type_name}) has Integer or Boolean ports; it exports as an "
                       "FMI 2 co-simulation FMU only (--fmi-version 2 --interface cs)", block=block.name)


def _build_archive(model: BlockModel, path: str, model_id: str, header: str, xml: str, meta: dict,
                   wrapper: str, plat: str, sources: list[str]) -> None:
    """Compile the model's C with ``sources`` in a temporary directory and zip the FMU into ``path``.

    The archive is written to ``path + ".part"`` and renamed, so ``path`` is never a partial FMU.
    """
    with tempfile.TemporaryDirectory(prefix="meshflight-build-") as build:
        with open(os.path.join(build, "mf_model.h"), "w") as fh:
            fh.write(header)
        csrc = model.write_casadi(build)
        lib = os.path.join(build, model_id + ".so")
        compile_library(build, [csrc, *sources], lib)
        out_dir = os.path.dirname(os.path.abspath(path))
        os.makedirs(out_dir, exist_ok=True)
        tmp = path + ".part"
        with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as zf:
            zf.writestr("modelDescription.xml", xml)
            zf.write(lib, f"binaries/{plat}/{model_id}.so")
            zf.writestr("resources/meshflight.json", json.dumps(meta, indent=1, sort_keys=True))
            zf.write(os.path.join(build, "mf_model.h"), "sources/mf_model.h")
            zf.write(csrc, "sources/mf_casadi.c")
            for f in ("mf_core.h", "mf_core.c", wrapper):
                zf.write(os.path.join(C_DIR, f), f"sources/{f}")
        os.replace(tmp, path)


def cached_fmu(block, *, sample_time: float, fmi_version: int = 2, interface: str = "cs") -> str:
    """Export ``block`` into :func:`cache_dir` unless an identical export is there already."""
    key = export_key(block, sample_time, fmi_version, interface)
    path = os.path.join(cache_dir(), f"{_model_id(block.name)}-{key}.fmu")
    if not os.path.isfile(path):
        export_fmu(block, path, fmi_version=fmi_version, interface=interface, sample_time=sample_time)
    return path
