"""``meshflight trim TOPO``: the operating point of a whole diagram (:func:`meshflight.solvers.trim.trim`)."""
from __future__ import annotations

import json

import numpy as np

from meshflight.errors import MeshflightError


def add_arguments(s) -> None:
    """The options of ``meshflight trim`` (the topology and --set come from the CLI's common helper)."""
    s.add_argument("--motion", choices=["hover", "straight", "turn"], default="hover",
                   help="hover (default), straight flight at --speed, or a coordinated turn at --yaw-rate")
    s.add_argument("--speed", type=float, default=0.0, help="straight flight: speed along --direction")
    s.add_argument("--direction", default="1,0,0", metavar="X,Y,Z",
                   help="straight flight: earth-frame direction (default 1,0,0: north)")
    s.add_argument("--yaw-rate", type=float, default=0.0, metavar="RAD_S",
                   help="turn: yaw rate of the turning frame (needs YamahaR50Nonlinear vehicles)")
    s.add_argument("--time", type=float, default=0.0, help="time at which commands are evaluated (default 0)")
    s.add_argument("--fix", action="append", default=[], metavar="BLOCK.NAME=VALUE",
                   help="hold a state, input or output at a TOML value, e.g. v_1_1.heading=0.1")
    s.add_argument("--free", action="append", default=[], metavar="BLOCK.PORT",
                   help="solve for this output signal too (e.g. cmd.y: the command that holds the motion)")
    s.add_argument("--json", action="store_true", help="print the trim as one JSON document")


def _direction(text: str) -> list[float]:
    try:
        v = [float(x) for x in text.split(",")]
    except ValueError:
        v = []
    if len(v) != 3 or not all(np.isfinite(v)):
        raise MeshflightError(f"--direction {text!r}: expected three numbers X,Y,Z")
    return v


def trim_command(diagram, args) -> int:
    """Trim the diagram and print the operating point (vehicles first), its residuals and the solver status."""
    from meshflight.solvers.trim import trim
    from meshflight.topologies import parse_overrides
    for name, v in (("--speed", args.speed), ("--yaw-rate", args.yaw_rate), ("--time", args.time)):
        if not np.isfinite(v):
            raise MeshflightError(f"{name} must be a finite number, got {v}")
    t = trim(diagram, args.motion, speed=args.speed, direction=_direction(args.direction), yaw_rate=args.yaw_rate,
             time=args.time, fix=parse_overrides(args.fix), free=args.free)
    vehicles = [n for n, b in diagram.blocks.items() if b.type_name.startswith("YamahaR50")]
    if args.json:
        doc = t.summary()
        doc["vehicles"] = {n: _vehicle(t, n) for n in vehicles}
        print(json.dumps(doc))
        return 0
    print(f"{diagram.name}: {t.motion} trim, largest residual {t.residual:.3g}, steady residual "
          f"{t.steady_residual:.3g} (IPOPT: {t.solver})")
    for n in vehicles:
        v = _vehicle(t, n)
        print(f"  {n:>8}: speed {v['speed']:.4g}  phi {v['phi']:+.4g}  theta {v['theta']:+.4g}  psi {v['psi']:+.4g}"
              f"  delta [{', '.join(f'{x:+.4g}' for x in v['delta'])}]")
    if not vehicles:
        for n, (xc, xd, u) in t.items():
            if xc.size or xd.size:
                print(f"  {n:>8}: xc {np.array2string(xc, precision=4)}  xd {np.array2string(xd, precision=4)}")
    return 0


def _vehicle(t, name: str) -> dict:
    xc, _xd, u = t[name]
    return {"speed": float(np.linalg.norm(xc[[0, 1, 8]])), "phi": float(xc[4]), "theta": float(xc[5]),
            "psi": float(xc[14]), "position": xc[11:14].tolist(), "delta": u[:4].tolist()}
