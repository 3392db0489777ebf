"""The step of an all-affine diagram as a few sparse matrix products.

When every batch is affine, time invariant and single-mode (vehicles,
transfer functions, sums, gains) or a tabulated time source, one step of the
master (:mod:`.cosim`: outputs in direct-feedthrough order, then every state
advanced with the signals held) is linear in one vector

    v = [x | 1 | c | r | dr | s],

the block states x (block after block: xc then xd), the constant 1, the
defaults c of unconnected inputs, the source values r(t_k), their slopes
dr = (r(t_{k+1}) − r(t_k))/h (exact method only) and the other signals s.
The signals are computed stage by stage: stage 0 from the states alone
(y = C x + y0), stage i reading, through D, signals of earlier stages — each
stage one matrix product with the sums of the batched evaluation, so results
agree to rounding (an equilibrium such as a zero spacing error stays exactly
zero).  Outputs that are a state (a vehicle's position) are not computed but
read from x.  Then x_{k+1} is one more product: each block's zero-order-hold
update (blockwise), or for the exact method the LTI set's Φ, Γz, Γf0, Γf1
(:class:`~meshflight.solvers._exact_lti.ExactLTI`) beside the held blocks'
updates.  That replaces a dozen small numpy calls per batch by one call per
stage.

Channels and the blocks that read a channel's mode (affine in every mode)
are *switched* rows: each mode has its own rows, evaluated for every run and
picked by the run's mode (the thesis' A_θ(k), Eq 4.3).  With channels, or
when an ensemble of R runs is stepped (:mod:`.ensemble`), ``v`` is a matrix
of R columns, one per realization, and every product is a CSR product: row
by row and column by column the same sums in the same order whatever R is,
so run r of an ensemble is bit for bit the run stepped alone.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp

#: a stage matrix with at most this many entries is kept dense (faster for small diagrams)
_DENSE_ENTRIES = 40_000
#: larger exact LTI sets keep their own dense Φ x: there Φ dominates the step, and as a sparse product it is no faster
_EXACT_STATES = 200


class LinearStep:
    """Stage matrices, the update matrix and the vector (or matrix of runs) v they act on."""

    def __init__(self, v0: np.ndarray, n_x: int, stages: list, update, sig_cols: np.ndarray,
                 record_cols: np.ndarray, r_cols: slice, sources: np.ndarray):
        self.v = v0                       # (n_v,) for one run without channels, else (n_v, R)
        self.n_x = n_x
        self.stages = stages              # [(slice of v, matrix over v, switched rows or None)], in order
        self.update = update              # (x_{k+1} = matrix @ v, switched rows or None)
        self.sig_cols = sig_cols          # engine signal j is v[sig_cols[j]]
        self.record_cols = record_cols
        self.r_cols = r_cols
        self.sources = sources            # [r(t_k) | dr(t_k)] by row k
        self.theta = None                 # (n_channels, R) modes of the current step

    @property
    def runs(self) -> int | None:
        """Number of runs stepped together (None: one run as a vector)."""
        return None if self.v.ndim == 1 else self.v.shape[1]

    def set_modes(self, theta: np.ndarray) -> None:
        """The channels' modes θ(k) of this step, shape (n_channels,) or (n_channels, R)."""
        self.theta = theta.reshape(theta.shape[0], -1)

    def _switched(self, sw, v: np.ndarray) -> np.ndarray:
        rows, chan, mats = sw
        th = self.theta[chan]
        out = mats[0] @ v
        for m in range(1, len(mats)):
            out = np.where(th == m, mats[m] @ v, out)
        return out

    def outputs(self, k: int) -> np.ndarray:
        """Evaluate every signal at t_k; return the recorded ones."""
        v = self.v
        v[self.r_cols] = self.sources[k] if v.ndim == 1 else self.sources[k][:, None]
        for rows, S, sw in self.stages:
            v[rows] = S @ v
            if sw is not None:
                v[sw[0]] = self._switched(sw, v)
        return v[self.record_cols]

    def finite(self) -> bool:
        """True when every signal at t_k is finite (states that are no signal do not count)."""
        return bool(np.isfinite(self.v).all() or np.isfinite(self.signals()).all())

    def signals(self) -> np.ndarray:
        """Every signal at t_k, laid out as the engine's ``sig`` (a column per run for an ensemble)."""
        return self.v[self.sig_cols]

    def advance(self) -> None:
        """Move to x_{k+1}, computed from x_k and the signals at t_k."""
        U, sw = self.update
        x = U @ self.v
        if sw is not None:
            x[sw[0]] = self._switched(sw, self.v)
        self.v[:self.n_x] = x


def linear_step(eng, steps: int, runs: int | None = None, exact_limit: int | None = _EXACT_STATES) -> LinearStep | None:
    """The step of an engine whose batches are all affine (in every mode) or tabulated sources, else None.

    ``eng`` is a :class:`~meshflight.solvers.cosim._Engine`, its sources tabulated for ``steps + 2``
    instants, its exact LTI set (if any) at most ``exact_limit`` states (None: any).  ``runs``: step that many
    realizations at once (columns of ``v``); a diagram with channels is always stepped as columns
    (``runs`` = 1 when not given), one without channels and ``runs`` None as a vector, as before.
    """
    ex = eng.exact
    if ex is not None and exact_limit is not None and ex.n > exact_limit:
        return None
    if runs is None and eng.channels:
        runs = 1
    affine, sources = [], []
    for g in eng.groups:
        if g.stepper is None and g.table is not None and g.table.shape[0] >= steps + 2:
            sources.append(g)
        elif g.stepper is None and g.affine and (g.n_modes == 1 or g.theta_idx is not None):
            affine.append(g)
        else:
            return None
    mats = {id(g): [_block_matrices(g, m) for m in range(g.n_modes)] for g in affine}

    # columns of v: states, 1, input defaults, source values, then the other signals by stage
    x_cols, k = {}, 0
    for g in affine:
        ns = g.cb.n_cont + g.cb.n_disc
        x_cols[id(g)] = np.arange(k, k + g.nb * ns).reshape(g.nb, ns)
        k += g.nb * ns
    n_x, one = k, k
    n_out = sum(sl.stop - sl.start for sl in eng.port_slice.values())
    sig_cols = np.full(eng.n_sig, -1, np.intp)
    sig_cols[n_out:] = np.arange(one + 1, one + 1 + eng.n_sig - n_out)
    k = one + 1 + eng.n_sig - n_out
    r0 = k
    for g in sources:
        sig_cols[g.out_idx] = k + np.arange(g.cb.n_y)      # identical sources share their values
        k += g.cb.n_y
    r_cols = slice(r0, k)
    dr_cols = slice(k, k + (k - r0 if ex is not None and ex.f_idx.size else 0))   # (r_{k+1} - r_k)/h
    k = dr_cols.stop

    found = _assign_stages(eng, affine, mats, sig_cols, x_cols, k)
    if found is None:
        return None
    staged, computed, n_v = found

    v0 = np.zeros(n_v)
    for g in affine:
        v0[x_cols[id(g)]] = np.hstack([g.Xc, g.Xd])
    v0[one] = 1.0
    v0[one + 1:r0] = eng.sig0[n_out:]
    zero = np.zeros(n_v, bool)
    zero[one + 1:r0] = v0[one + 1:r0] == 0.0          # inputs left at a zero default add nothing
    ctx = _Ctx(n_v, zero, runs is not None, max((g.n_modes for g in affine), default=1))

    stages = []
    for s in sorted({s for s, _ in staged}):
        groups = [affine[i] for t, i in staged if t == s]
        parts = [p for g in groups for p in _output_parts(g, mats[id(g)], computed[id(g)], sig_cols, x_cols, one)]
        lo = min(sig_cols[g.out_idx[:, computed[id(g)]]].min() for g in groups)
        hi = max(sig_cols[g.out_idx[:, computed[id(g)]]].max() for g in groups) + 1
        S, sw = ctx.matrices(parts, slice(lo, hi))
        stages.append((slice(lo, hi), S, sw))
    update = ctx.matrices(_update_parts(ex, affine, mats, x_cols, sig_cols, one, r0, dr_cols), slice(0, n_x))

    R = np.hstack([g.table[:steps + 2] for g in sources]) if sources else np.zeros((steps + 2, 0))
    if dr_cols.stop > dr_cols.start:
        R = np.hstack([R[:-1], (R[1:] - R[:-1]) / eng.h])
    if runs is not None:
        v0 = np.repeat(v0[:, None], runs, axis=1)
    plan = LinearStep(v0, n_x, stages, update, sig_cols, sig_cols[eng.record_idx], slice(r0, dr_cols.stop), R)
    plan.dr_cols = dr_cols
    return plan


def _assign_stages(eng, affine, mats, sig_cols, x_cols, k):
    """Stage of each pass (one after the latest stage it reads through D, in any mode) and the columns
    of the signals it computes; ``(staged, computed, n_v)``, or None when the passes are no composition of stages.
    """
    stage_of_sig = np.full(eng.n_sig, -1)
    stage = {}
    for g in eng.passes:
        if id(g) not in mats or g.cb.n_y == 0:
            continue
        feeds = np.any([np.any(m["D"], axis=0) for m in mats[id(g)]], axis=0) if g.cb.n_u else np.zeros(0, bool)
        reads = g.in_idx[:, feeds] if g.cb.n_u else np.zeros((g.nb, 0), np.intp)
        if (sig_cols[reads] == -1).any():
            return None    # reads a later pass through D: not a composition of stages
        stage[id(g)] = 1 + int(stage_of_sig[reads].max(initial=-1))
        stage_of_sig[g.out_idx] = stage[id(g)]
        sig_cols[g.out_idx] = -2                               # defined; column assigned below
    if (sig_cols == -1).any():
        return None
    staged = sorted((stage[id(g)], i) for i, g in enumerate(affine) if id(g) in stage)
    computed = {}
    for _, i in staged:
        g = affine[i]
        copies = _state_copies(mats[id(g)][0]) if g.n_modes == 1 else {}
        for j, c in copies.items():           # outputs that are a state read its column (vehicle position …)
            sig_cols[g.out_idx[:, j]] = x_cols[id(g)][:, c]
        rest = [j for j in range(g.cb.n_y) if j not in copies]
        if rest:
            computed[id(g)] = rest
            sig_cols[g.out_idx[:, rest]] = k + np.arange(g.nb * len(rest)).reshape(g.nb, len(rest))
            k += g.nb * len(rest)
    return [(t, i) for t, i in staged if id(affine[i]) in computed], computed, k


def _output_parts(g, mats, rest, sig_cols, x_cols, one) -> list:
    """(group, mode, rows, pieces) of the computed outputs ``rest`` of one batch, for every mode."""
    out = sig_cols[g.out_idx[:, rest]]
    parts = []
    for m, M in enumerate(mats):
        pm = [(out, M["C"][rest], x_cols[id(g)]), (out, M["y0"][rest, None], np.full((g.nb, 1), one))]
        if g.cb.n_u:
            pm.append((out, M["D"][rest], sig_cols[g.in_idx]))
        parts.append((g, m, out, pm))
    return parts


def _update_parts(ex, affine, mats, x_cols, sig_cols, one, r0, dr_cols) -> list:
    """(group, mode, rows, pieces) of x_{k+1}: the exact LTI set as one system, the other batches' updates."""
    parts = []
    exact = set(map(id, ex.groups)) if ex is not None else set()
    if ex is not None:                       # the LTI set as one system, sources first-order held
        lti = np.empty(ex.n, np.intp)
        for g, idx in zip(ex.groups, ex.x_idx):
            lti[idx] = x_cols[id(g)].ravel()
        lti = lti[None, :]
        parts.append((None, 0, lti, [
            (lti, ex.Phi, lti), (lti, ex.g_const[:, None], np.array([[one]])),
            (lti, ex.Gz_held, sig_cols[ex.z_idx][None, :]), (lti, ex.Gf0, sig_cols[ex.f_idx][None, :]),
            (lti, ex.Gf1, (sig_cols[ex.f_idx] - r0 + dr_cols.start)[None, :])]))
    for g in affine:
        rows = x_cols[id(g)]
        if rows.size and id(g) not in exact:
            for m, M in enumerate(mats[id(g)]):
                pm = [(rows, M["W"], rows), (rows, M["w0"][:, None], np.full((g.nb, 1), one))]
                if g.cb.n_u:
                    pm.append((rows, M["Wu"], sig_cols[g.in_idx]))
                parts.append((g, m, rows, pm))
    return parts


class _Ctx:
    """How the matrices of one plan are stored: dense when small (one run), CSR for columns of runs."""

    def __init__(self, n_v: int, zero: np.ndarray, columns: bool, n_modes: int):
        self.n_v, self.zero, self.columns, self.n_modes = n_v, zero, columns, n_modes

    def _store(self, M):
        if not self.columns and M.shape[0] * M.shape[1] <= _DENSE_ENTRIES:
            return M.toarray()
        return M

    def matrices(self, parts, rows: slice):
        """(fixed matrix, switched rows or None) of the rows ``rows`` from ``(group, mode, out rows, pieces)``.

        Single-mode groups (and the exact set, group None) go into the fixed matrix; a group with modes
        gets one matrix per mode over its rows, picked per run by its channel's mode.
        """
        n = rows.stop - rows.start
        fixed = [p for g, m, _, pm in parts if g is None or g.n_modes == 1 for p in pm]
        S = self._store(_assemble(fixed, rows.start, n, self.n_v, self.zero))
        switched = [(g, m, out, pm) for g, m, out, pm in parts if g is not None and g.n_modes > 1]
        if not switched:
            return S, None
        first = [(g, out) for g, m, out, _ in switched if m == 0]
        idx = np.concatenate([out.ravel() for _, out in first]) - rows.start
        chan = np.concatenate([np.broadcast_to(g.theta_idx[:, None], out.shape).ravel() for g, out in first])
        per_mode = []
        for m in range(self.n_modes):
            # a group with fewer modes than m keeps its last mode's rows (never picked)
            pm = [p for g, mm, _, ps in switched if mm == min(m, g.n_modes - 1) for p in ps]
            per_mode.append(_assemble(pm, rows.start, n, self.n_v, self.zero)[idx])
        return S, (idx + rows.start, chan, per_mode)


def _assemble(parts, row0: int, n_rows: int, n_cols: int, skip: np.ndarray) -> sp.csr_matrix:
    """Sparse rows from per-block pieces: block b's row ``rows[b, i]`` gets ``mat[i, j]`` at column ``cols[b, j]``.

    Entries in the columns flagged by ``skip`` (constant zeros) are left out.
    """
    R, C, V = [], [], []
    for rows, mat, cols in parts:
        i, j = np.nonzero(mat)
        r, c = rows[:, i].ravel() - row0, cols[:, j].ravel()
        keep = ~skip[c]
        R.append(r[keep])
        C.append(c[keep])
        V.append(np.tile(mat[i, j], rows.shape[0])[keep])
    cat = lambda xs, t: np.concatenate(xs).astype(t) if xs else np.zeros(0, t)
    return sp.csr_matrix((cat(V, float), (cat(R, np.intp), cat(C, np.intp))), shape=(n_rows, n_cols))


def _state_copies(m: dict) -> dict[int, int]:
    """Outputs j that are exactly state c of the block (y_j = x_c): {j: c}."""
    out = {}
    for j in range(m["C"].shape[0]):
        nz = np.flatnonzero(m["C"][j])
        if len(nz) == 1 and m["C"][j, nz[0]] == 1.0 and m["y0"][j] == 0.0 and not np.any(m["D"][j]):
            out[j] = int(nz[0])
    return out


def _block_matrices(g, mode: int = 0) -> dict:
    """One block's output map and zero-order-hold update over its state [xc; xd] in one mode."""
    cb, M = g.cb, g.mats[mode]
    nc, nd, nu, ny = cb.n_cont, cb.n_disc, cb.n_u, cb.n_y
    shaped = lambda a, r, c: np.asarray(a, float).reshape(r, c)
    C = np.hstack([shaped(M["CcT"], nc, ny).T, shaped(M["CdT"], nd, ny).T])
    W = np.block([[shaped(M["PhiT"], nc, nc).T, shaped(M["GdT"], nd, nc).T],
                  [shaped(M["AdcT"], nc, nd).T, shaped(M["AddT"], nd, nd).T]])
    Wu = np.vstack([shaped(M["GuT"], nu, nc).T, shaped(M["BdT"], nu, nd).T])
    w0 = np.concatenate([np.reshape(M["g0"], nc), np.reshape(M["d0"], nd)])
    return dict(C=C, D=shaped(M["DT"], nu, ny).T, y0=np.reshape(M["y0"], ny), W=W, Wu=Wu, w0=w0)
