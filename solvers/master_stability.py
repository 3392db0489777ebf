"""Is a co-simulation master's coupling stable at step H?  The one-step map from the linearized blocks.

Every block is linearized at the operating point (:func:`.linearize.block_models`;
channels in their most probable mode) and advanced alone over the step H with
its inputs held (zero-order hold): z_b⁺ = P_b z_b + G_b u_b, with
z_b = (x_c, x_d), P_b = [[e^{A_cc H}, Γ_cd], [A_dc, A_dd]], G_b = [Γ_u; B_d].
An output read right after a block's step is ŷ_b = C_b z_b⁺ + D_b u_b (the
input it was stepped with).  Connections are u = M y.

* **jacobi** (libcosim, fmpy.ssp): every block steps with the inputs
  transferred after the previous step, u_k = M ŷ(k), so an output that feeds
  through arrives one step late.  With w = u_{k−1} the map on (z, w) is
  u = M (C z + D w), z⁺ = P z + G u, w⁺ = u.
* **gauss-seidel** (sequential, in an order): block i steps with the outputs
  of the blocks before it already stepped (ŷ_new = C(P z + G u) + D u) and
  the others from the previous step: u = M_L ŷ_new + M_U (C z + D w), solved
  for u (M_L holds the connections from earlier to later blocks).
* **direct** (meshflight's own master, coupling ``"direct"``): outputs at t_k
  are solved with the inputs of t_k, y = (I − D M)⁻¹ C z, and every block
  steps with u = M y: z⁺ = (P + G M (I − D M)⁻¹ C) z.

The master is stable at H when the spectral radius ρ of its map is below 1.
ρ = 1 (within 1e-6) is *marginal*: eigenvalues on the unit circle, e.g. the
integrators of a leader's position, which no master removes.  The largest
stable step is the end of the interval (0, H*] of steps at which the master
is not unstable (ρ ≤ 1 + 1e-6), bracketed by halving or doubling H and
refined by bisection to 1e-4 relative.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from meshflight.components.discretize import zoh_matrices
from meshflight.components.errors import AnalysisError

from .interconnect import layout, routing
from .linearize import block_models

MASTERS = ("jacobi", "gauss-seidel", "direct")
MARGIN = 1e-6


@dataclass
class MasterStability:
    """The verdict for one master at one step.

    Attributes
    ----------
    master : str
    step : float
    spectral_radius : float
        ρ of the master's one-step map at ``step``.
    verdict : {"stable", "marginal", "unstable"}
    largest_stable_step : float
        H*: the master is not unstable at every step in (0, H*] (``inf`` if stable up to 1e4·step).
    order : list of str
        The block order (Gauss–Seidel).
    """

    master: str
    step: float
    spectral_radius: float
    verdict: str
    largest_stable_step: float
    order: list


def _verdict(rho: float) -> str:
    return "unstable" if rho > 1 + MARGIN else "stable" if rho < 1 - MARGIN else "marginal"


class _Maps:
    """The linearized blocks, stacked, ready to build the one-step map at any step."""

    def __init__(self, diagram, order=None):
        self.d = diagram
        modes = {}
        for c in diagram.channels:
            P = np.asarray(c.mode_transition(), float)
            w, v = np.linalg.eig(P.T)
            pi = np.abs(np.real(v[:, np.argmin(np.abs(w - 1))]))
            modes[c.name] = int(np.argmax(pi))
        self.mats, _ = block_models(diagram, modes)
        self.blocks = list(diagram.blocks.values())
        self.lay = layout(diagram, self.blocks)
        self.M = routing(diagram, self.lay)[0].toarray()
        names = [b.name for b in self.blocks]
        if order is None:
            order = names
        unknown = [n for n in order if n not in diagram.blocks]
        if unknown:
            raise AnalysisError(f"--order names no block {unknown[0]!r} (blocks: {', '.join(names)})",
                                file=diagram.source, block=unknown[0])
        missing = [n for n in names if n not in order]
        self.order = list(order) + missing
        rank = {n: k for k, n in enumerate(self.order)}
        self.lower = np.zeros_like(self.M, bool)      # connection from a block earlier in the order
        for dst in self.blocks:
            for src in self.blocks:
                if rank[src.name] < rank[dst.name]:
                    self.lower[np.ix_(np.arange(self.lay.u[dst.name].start, self.lay.u[dst.name].stop),
                                      np.arange(self.lay.y[src.name].start, self.lay.y[src.name].stop))] = True

    def blocks_at(self, h: float):
        """Stacked P, G, C, D for step h, over z = (xc, xd) per block in layout order."""
        nz = sum(b.n_cont + b.n_disc for b in self.blocks)
        P, G = np.zeros((nz, nz)), np.zeros((nz, self.lay.n_u))
        C, D = np.zeros((self.lay.n_y, nz)), np.zeros((self.lay.n_y, self.lay.n_u))
        k = 0
        for b in self.blocks:
            m, nc, nd = self.mats[b.name], b.n_cont, b.n_disc
            us, ys = self.lay.u[b.name], self.lay.y[b.name]
            nu = us.stop - us.start
            z = slice(k, k + nc + nd)
            Pb, Gb = np.zeros((nc + nd, nc + nd)), np.zeros((nc + nd, nu))
            if nc:
                Phi, Gam = zoh_matrices(np.asarray(m["Acc"], float).reshape(nc, nc),
                                        np.hstack([np.asarray(m["Acd"], float).reshape(nc, nd),
                                                   np.asarray(m["Bc"], float).reshape(nc, nu)]), h)
                Pb[:nc, :nc], Pb[:nc, nc:], Gb[:nc] = Phi, Gam[:, :nd], Gam[:, nd:]
            if nd:
                Pb[nc:, :nc] = np.asarray(m["Adc"], float).reshape(nd, nc)
                Pb[nc:, nc:] = np.asarray(m["Add"], float).reshape(nd, nd)
                Gb[nc:] = np.asarray(m["Bd"], float).reshape(nd, nu)
            P[z, z], G[z, us] = Pb, Gb
            ny = ys.stop - ys.start
            C[ys, z] = np.hstack([np.asarray(m["Cc"], float).reshape(ny, nc), np.asarray(m["Cd"], float).reshape(ny, nd)])
            D[ys, us] = np.asarray(m["D"], float).reshape(ny, nu)
            k += nc + nd
        return P, G, C, D

    def one_step(self, master: str, h: float) -> np.ndarray:
        P, G, C, D = self.blocks_at(h)
        M = self.M
        nz, nu = P.shape[0], M.shape[0]
        if master == "direct":
            K = np.eye(D.shape[0]) - D @ M
            return P + G @ M @ np.linalg.solve(K, C)
        # w_j = u_j(k-1) matters only through a feedthrough (D[:, j] ≠ 0); the other columns of the map
        # are zero, so those w_j only add eigenvalues 0 and are left out exactly
        keep = np.flatnonzero(np.any(D != 0.0, axis=0))
        Dk = D[:, keep]
        if master == "gauss-seidel":
            ML = np.where(self.lower, M, 0.0)
            MU = M - ML
            # (I − M_L (C G + D)) u = (M_L C P + M_U C) z + M_U D w
            K = np.eye(nu) - ML @ (C @ G + D)
            Uz = np.linalg.solve(K, ML @ C @ P + MU @ C)
            Uw = np.linalg.solve(K, MU @ Dk)
        else:
            Uz, Uw = M @ C, M @ Dk
        nk = keep.size
        T = np.zeros((nz + nk, nz + nk))
        T[:nz, :nz] = P + G @ Uz
        T[:nz, nz:] = G @ Uw
        T[nz:, :nz] = Uz[keep]
        T[nz:, nz:] = Uw[keep]
        return T

    def radius(self, master: str, h: float) -> float:
        T = self.one_step(master, h)
        return float(np.max(np.abs(sla.eigvals(T)))) if T.size else 0.0


def master_stability(diagram, master: str = "jacobi", step: float | None = None,
                     order: list[str] | None = None) -> MasterStability:
    """Spectral radius of a co-simulation master's one-step map, its verdict and the largest stable step.

    Parameters
    ----------
    diagram : Diagram
        A built diagram (linearized at its initial condition).
    master : {"jacobi", "gauss-seidel", "direct"}
    step : float, optional
        Communication step H (default: the diagram's ``sample_time``).
    order : list of str, optional
        Gauss–Seidel block order (default: the diagram's block order; blocks left out follow).

    Raises
    ------
    AnalysisError
        For an unknown master, a step that is not a positive finite number, or an unknown block in ``order``.
    """
    if master not in MASTERS:
        raise AnalysisError(f"unknown master {master!r} (masters: {', '.join(MASTERS)})", file=diagram.source)
    h = diagram.sample_time if step is None else step
    if isinstance(h, bool) or not isinstance(h, (int, float)) or not np.isfinite(h) or h <= 0:
        raise AnalysisError(f"the master's step must be a positive number of seconds, got {h!r}", file=diagram.source)
    maps = _Maps(diagram, order)
    rho = maps.radius(master, float(h))
    return MasterStability(master, float(h), rho, _verdict(rho), _largest_stable_step(maps, master, float(h), rho),
                           maps.order if master == "gauss-seidel" else [])


def one_step_map(diagram, master: str, step: float, order: list[str] | None = None) -> np.ndarray:
    """The master's one-step map T at ``step``: on (z, w) for jacobi / gauss-seidel, on z for direct.

    z stacks every block's (x_c, x_d) in diagram order; w holds u(k−1) of the inputs that feed
    through somewhere (D[:, j] ≠ 0), in input order.

    Parameters
    ----------
    diagram : Diagram
        A built diagram (linearized at its initial condition).
    master : {"jacobi", "gauss-seidel", "direct"}
    step : float
        Communication step H in seconds.
    order : list of str, optional
        Gauss–Seidel block order (default: the diagram's block order).

    Returns
    -------
    numpy.ndarray
        The square matrix T (its spectral radius decides stability).
    """
    if master not in MASTERS:
        raise AnalysisError(f"unknown master {master!r} (masters: {', '.join(MASTERS)})", file=diagram.source)
    return _Maps(diagram, order).one_step(master, float(step))


def _largest_stable_step(maps: _Maps, master: str, h: float, rho_h: float) -> float:
    """End of the interval (0, H*] of steps at which the master is not unstable.

    Halving from H while unstable (or doubling while not, up to 1e4·H) brackets H*, then bisection
    narrows it to 1e-4 relative.  Assumes the unstable steps lie above H* (one crossing), as for a
    delay introduced by the master; the bracket's lower end was checked, not only assumed.
    """
    bad = lambda s: maps.radius(master, s) > 1 + MARGIN  # noqa: E731
    if rho_h > 1 + MARGIN:
        lo, hi = h / 2, h
        while bad(lo):
            lo, hi = lo / 2, lo
            if lo < h * 1e-6:
                return 0.0
    else:
        lo, hi = h, 2 * h
        while not bad(hi):
            lo, hi = hi, 2 * hi
            if hi > h * 1e4:
                return float("inf")
    while hi - lo > 1e-4 * lo:
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if bad(mid) else (mid, hi)
    return float(lo)
