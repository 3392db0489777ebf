"""The formation's linearized loop, shared by :mod:`.stability` and :mod:`._disturbance`.

Which signals a formation names (leader input and position, each follower's
spacing error and position), the full linearization of the diagram between
them, the lossless mode analysed, which states are the leader's, the poles of
the followers' closed loop, and the peak refinement used on every frequency
response.  Both the propagation functions (:mod:`.stability`) and the
disturbance analysis (:mod:`._disturbance`) build on these; keeping them here
lets :mod:`.stability` re-export :mod:`._disturbance` without a cycle.
"""
from __future__ import annotations

import numpy as np
from scipy import optimize

from meshflight.components.errors import AnalysisError

from ._freqresp import _fmt_poles
from .mjls_provenance import joint_mode

#: default frequency grid (rad/s): 0.6 % spacing, peaks then refined locally
OMEGA = np.logspace(-2, 2, 1601)


# -- the formation and its linearized loop -------------------------------------------------------------------------------------
def nominal_mode(m) -> int:
    """Index of the mode with every channel delivering (the lossless loop analysed here).

    The channels' own semantics say which mode that is (each channel's
    ``nominal`` mode in :attr:`~meshflight.solvers.mjls_model.MJLS.channel_info`);
    no label is parsed.

    Parameters
    ----------
    m : MJLS
        A linearized diagram.

    Returns
    -------
    int

    Raises
    ------
    AnalysisError
        ``m`` has several modes but no channel description to say which is nominal.
    """
    if m.n_modes == 1:
        return 0
    chans = getattr(m, "channel_info", ())
    if not chans:
        raise AnalysisError(f"a model of {m.n_modes} modes without channel descriptions: which mode is the "
                            "lossless loop is not known", file=getattr(m, "source", None))
    return joint_mode(chans, "nominal")


def _linearize(diagram, inputs, outputs):
    """The full linearization (no pruning of blocks, no reduction), so state names keep their blocks.

    ``[analysis] propagation_model = "continuous"`` analyses a sampled diagram
    through its continuous design model (sampled static gains read as
    continuous ones), as the thesis does for the sampled UAV mesh of
    Chapter 6 (Fig 6.5: T_o(jω) of Eqs 6.1–6.4); the default ``"diagram"``
    uses the diagram as it runs (discrete at z = e^{jωh} when sampled).
    """
    import inspect
    from .linearize import linearize
    kw = {k: False for k in ("prune", "reduce") if k in inspect.signature(linearize).parameters}
    model = diagram.analysis.propagation_model         # checked by the loader (topologies.sections)
    if model not in ("diagram", "continuous"):
        raise diagram.analysis.error(AnalysisError, "propagation_model", "[analysis] propagation_model must be "
                                     f"\"diagram\" or \"continuous\", got {model!r}", file=diagram.source)
    if model == "continuous":
        kw["discrete"] = False
    return linearize(diagram, inputs=inputs, outputs=outputs, **kw)


def _model(diagram, inputs, outputs):
    m = _linearize(diagram, inputs, outputs)
    j = nominal_mode(m)
    return m, (m.A[j], m.B[j], m.C[j], m.D[j]), float(m.dt or 0.0)


def _formation(diagram):
    f = diagram.formation
    if f.kind not in ("string", "mesh") or not f.followers:
        raise AnalysisError("propagation analysis needs a string or mesh formation (a [pattern] topology or a "
                            f"[formation] table); diagram {diagram.name!r} has formation kind {f.kind!r}",
                            file=diagram.source)
    for key in ("input", "position", "name"):
        if key not in f.leader:
            raise AnalysisError(f"formation leader lacks {key!r}", file=diagram.source)
    for fo in f.followers:
        for key in ("spacing_error", "position", "level"):
            if key not in fo:
                raise AnalysisError(f"formation follower {fo.get('name')!r} lacks {key!r}", file=diagram.source)
    for ref in [f.leader["input"], f.leader["position"]] + [x for fo in f.followers
                                                            for x in (fo["spacing_error"], fo["position"])]:
        b, _, p = ref.partition(".")
        if b not in diagram.blocks or p not in {**diagram.blocks[b].outputs, **diagram.blocks[b].inputs}:
            raise AnalysisError(f"formation signal {ref!r} does not exist in the diagram", file=diagram.source,
                                block=b, port=p)
    return f


def _leader_split(m, leader: str):
    """Indices of the leader's states and of the rest, and whether the leader is fed by the rest."""
    names = getattr(m, "state_names", [])
    L = np.array([k for k, s in enumerate(names) if s.split(".")[0] == leader], int)
    F = np.array([k for k in range(len(names)) if k not in set(L.tolist())], int)
    return L, F


def closed_loop_poles(diagram, strict: bool = True) -> np.ndarray:
    """Poles of the followers' closed loop; raise :class:`AnalysisError` naming any unstable one.

    The loop is linearized with the lead input and every follower's input
    disturbance as inputs.  Two kinds of modes are not properties of the
    formation's loop and are set aside:

    * the leader's own states (an open-loop double integrator driven by
      the lead input), when nothing in the formation feeds back into them
      (the spectrum is then block-triangular);
    * modes exactly at s = 0 (z = 1) that no input reaches (PBH test) —
      conserved quantities of a non-minimal realization, e.g. the
      difference of the two controller integrators that both integrate
      e_{i+1} in the bidirectional law of Eq 2.26 with an integrating K.

    Parameters
    ----------
    diagram : Diagram
    strict : bool
        Raise on an unstable pole (default); otherwise return the unstable
        poles (an empty array when the loop is stable).

    Returns
    -------
    ndarray
        With ``strict``: the poles kept (continuous: s-plane; discrete:
        z-plane); without: the unstable ones.
    """
    f = _formation(diagram)
    dist = [fo["disturbance"] for fo in f.followers if "disturbance" in fo
            and fo["disturbance"].partition(".")[2] in diagram.blocks.get(fo["disturbance"].partition(".")[0],
                                                                          None).inputs]
    m = _linearize(diagram, [f.leader["input"]] + dist, [f.leader["position"]])
    j = nominal_mode(m)
    A, B, dt = m.A[j], m.B[j], float(m.dt or 0.0)
    L, F = _leader_split(m, f.leader["name"])
    if L.size and F.size and np.allclose(A[np.ix_(L, F)], 0.0):
        A, B = A[np.ix_(F, F)], B[F]
    poles = np.linalg.eigvals(A) if A.size else np.zeros(0)
    scale = max(1.0, float(np.max(np.abs(poles)))) if poles.size else 1.0
    bad = poles[np.abs(poles) >= 1 - 1e-9] if dt else poles[poles.real >= -1e-9 * scale]
    rigid = 1.0 if dt else 0.0
    real_bad = []
    for lam in bad:
        if abs(lam - rigid) < 1e-7 * scale:
            M = np.hstack([A - lam * np.eye(A.shape[0]), B])
            if np.linalg.svd(M, compute_uv=False)[-1] < 1e-8 * scale:
                continue                               # unreachable conserved quantity, see above
        real_bad.append(lam)
    if real_bad and not strict:
        return np.array(real_bad)
    if real_bad:
        raise AnalysisError(f"the closed loop of {diagram.name!r} is not stable: pole(s) "
                            f"{_fmt_poles(np.array(real_bad))}{' (z-plane)' if dt else ''}; string/mesh "
                            "propagation needs a stabilizing controller", file=diagram.source)
    return poles if strict else np.zeros(0, complex)


def _refine_peak(fun, omega, values):
    """Maximize fun(ω) near the grid maximum (bounded Brent search in log ω)."""
    k = int(np.argmax(values))
    lo, hi = np.log(omega[max(k - 1, 0)]), np.log(omega[min(k + 1, omega.size - 1)])
    if hi <= lo:
        return float(omega[k]), float(values[k])
    r = optimize.minimize_scalar(lambda x: -fun(np.exp(x)), bounds=(lo, hi), method="bounded",
                                 options={"xatol": 1e-7})
    if -r.fun >= values[k]:
        return float(np.exp(r.x)), float(-r.fun)
    return float(omega[k]), float(values[k])
