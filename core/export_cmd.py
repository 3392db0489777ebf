"""The ``export-fmu`` and ``export-ssp`` subcommands (wired into ``meshflight.cli`` by the CLI module).

Command-line presentation lives in the face; the FMI layer (:mod:`meshflight.fmus`)
only exports.  (Moved here from ``meshflight.fmus.cli_commands``, issue 12.)

Both take an argparse Namespace and return an exit code; errors are raised
as :class:`~meshflight.errors.MeshflightError`, which the CLI prints as one
line with exit status 2.
"""
from __future__ import annotations

import argparse
import os
import sys

from meshflight.components.errors import FMUError


def _load(args: argparse.Namespace):
    from meshflight import load  # the face's load: SSP and FMU support registered
    from meshflight.topologies import parse_overrides
    return load(args.topology, overrides=parse_overrides(getattr(args, "set", None)))


def export_fmu_command(args: argparse.Namespace) -> int:
    """``meshflight export-fmu TOPO BLOCK -o F.fmu [--fmi-version 3|2] [--interface me|cs] [--set K=V]``.

    Exports block ``BLOCK`` of the topology, with the topology's
    ``sample_time`` as the co-simulation step, and prints the FMU path.
    """
    from meshflight.fmus.export import export_fmu
    d = _load(args)
    if args.block not in d.blocks:
        raise FMUError(f"no block {args.block!r} in the topology (blocks: {', '.join(d.blocks)})",
                       file=args.topology, block=args.block)
    version = int(getattr(args, "fmi_version", 3) or 3)
    interface = getattr(args, "interface", "me") or "me"
    out = args.output or f"{args.block}.fmu"
    export_fmu(d.blocks[args.block], out, fmi_version=version, interface=interface, sample_time=d.sample_time,
               stop_time=d.t_final or 10.0)
    print(os.path.abspath(out), file=sys.stdout)
    return 0


def export_ssp_command(args: argparse.Namespace) -> int:
    """``meshflight export-ssp TOPO -o F.ssp [--set K=V]``: the topology and its FMUs as SSP 1.0."""
    from meshflight.fmus.ssp import export_ssp
    d = _load(args)
    out = args.output or f"{d.name}.ssp"
    note = jacobi_note(d)
    export_ssp(d, out, notes={"jacobi_master": note})
    if note.get("verdict") == "unstable":
        print(f"meshflight: warning: the archive is unstable under a Jacobi master (libcosim, fmpy.ssp) at its step "
              f"{d.sample_time:g} s (spectral radius {note['spectral_radius']:.6g}); `meshflight check "
              f"{args.topology} --master jacobi` gives the largest stable step", file=sys.stderr)
    print(os.path.abspath(out), file=sys.stdout)
    return 0


def jacobi_note(d) -> dict:
    """Stability of the diagram under a Jacobi master at its step, for the SSD annotation.

    The spectral radius at the step only (the largest stable step costs a search: ``check --master``).
    A diagram that cannot be linearized is noted as not checked, with the reason.
    """
    from meshflight.components.errors import MeshflightError
    from meshflight.solvers.master_stability import MARGIN, one_step_map
    import numpy as np
    n = sum(b.n_cont + b.n_disc for b in d.blocks.values())
    if n > 1500:        # a dense eigenvalue solve of that size takes minutes; check --master does it on request
        return {"checked": False, "reason": f"{n} states: too large to check at export (use check --master)"}
    try:
        T = one_step_map(d, "jacobi", d.sample_time)
    except MeshflightError as e:
        return {"checked": False, "reason": e.detail}
    rho = float(np.max(np.abs(np.linalg.eigvals(T)))) if T.size else 0.0
    verdict = "unstable" if rho > 1 + MARGIN else "stable" if rho < 1 - MARGIN else "marginal"
    return {"checked": True, "step": d.sample_time, "spectral_radius": rho, "verdict": verdict}
