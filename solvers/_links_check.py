"""The Theorem 5.3 matrix Λ of a large moment form in twice double precision, through its sparsity.

:func:`._links_hinf.check_upper` decides Λ ≻ 0 from Λ assembled in long
double with an entrywise rounding bound.  Below LONG_DOUBLE_SIZE it forms the
products densely.  Above, neither float64 nor long double is enough near the
norm: on the 10×10 UAV mesh at γ = γ_lo(1 + 5e-4) the worst-case closed loop
has ρ(L_K) ≈ 1 − 2e-7, a strict certificate's margin is ~1e-8 (scaled λmin of
Λ) while G has entries up to 2e4, and the a-priori bound of a long double
assembly (entrywise chain counts, Perron value of the scaled bound) is 2e-6
(measured: 1.9e-6 against 1.2e-8).

Here M̄ᵀ diag(G, I) M̄ — the term that cancels against diag(G, γ²I) — is
formed in double-double: every product by Dekker's TwoProd (exact), every
sum by Knuth's TwoSum in a pairwise tree (exact) with the low parts summed
in float64, so the error is ≤ 2d(d+1)u² of the sum of absolute terms at tree
depth d (u = 2⁻⁵³; Ogita, Rump & Oishi, SIAM J. Sci. Comput. 26 (2005) for
the method); M̄ = M₀ + Σ q_i L_i R_i itself the same way, q_i = 1 − p_i
exactly.  Only the structural nonzeros enter a sum (Ā is 1.7 % filled, B̄
has 39 nonzeros, each link touches 19 rows and 7 columns), so the cost is
n·nnz(M̄) products.  The subtraction from diag(G, γ²I) is a TwoSum, so what
is rounded to long double at the end is Λ itself, not its large terms; the
link terms (k blocks of 7×7) are added in long double with their bound.  The
bound passed on is 64 (s_ij + 8)² u² T_ij (s_ij ≥ the terms of the sums,
:func:`chain_lengths`) + c ε_ld |link terms| + 4 ε_ld |Λ|: at the point above
1.6e-10 to 3e-10 against the margin (measured).  Nothing here is public API.
"""
from __future__ import annotations

import numpy as np

__all__ = ["abs_mean", "chain_lengths", "dd_mean", "dd_quadratic", "dd_lambda", "check_parts"]


def _cols(M):
    """Row indices of the nonzeros of each column of M."""
    nz = M != 0
    return [np.flatnonzero(nz[:, j]) for j in range(M.shape[1])]


def abs_mean(mf):
    """N̄ = |M₀| + Σ q_i |L_i||R_i| ≥ |M̄| entrywise (double, through each link's index sets)."""
    N = np.abs(np.block([[mf.A0, mf.B0], [mf.C0, mf.D0]])).astype(float)
    for t in mf.links:
        L, R = np.asarray(t.L, float), np.asarray(t.R, float)
        rows, cols = np.flatnonzero(np.any(L != 0, axis=1)), np.flatnonzero(np.any(R != 0, axis=0))
        N[np.ix_(rows, cols)] += (1 - float(t.p)) * (np.abs(L[rows]) @ np.abs(R[:, cols]))
    return N


def chain_lengths(mf, Mh):
    """Entrywise bound s_ij on the number of terms behind (M̄ᵀ diag(G, I) M̄)_ij, (n+m)×(n+m).

    a_i + a_j (nonzeros of M̄'s columns i, j above row n: the two nested sums
    of G M̄ and M̄ᵀ(G M̄)) + b_i + b_j below it, + 2 (r + 1)·h + 16 with h the
    most links adding to one entry of M̄ (each an r-term product).
    """
    n = mf.n_states
    top, bot = Mh[:n] != 0, Mh[n:] != 0
    a, b = top.sum(axis=0).astype(float), bot.sum(axis=0).astype(float)
    hits = np.zeros(Mh.shape, dtype=np.int64)
    r = 1
    for t in mf.links:
        L, R = np.asarray(t.L), np.asarray(t.R)
        rows, cols = np.flatnonzero(np.any(L != 0, axis=1)), np.flatnonzero(np.any(R != 0, axis=0))
        hits[np.ix_(rows, cols)] += 1
        r = max(r, L.shape[1])
    return a[:, None] + a[None, :] + b[:, None] + b[None, :] + 2.0 * (r + 1) * float(hits.max()) + 16


# ---------------------------------------------------------------------------
# double-double (twice float64) assembly: the error-free transformations of
# Dekker (1971) and Knuth (TwoSum), summed pairwise (Ogita, Rump & Oishi 2005)
_SPLIT = 134217729.0          # 2^27 + 1
U = 2.0 ** -53                # unit roundoff of float64


def _two_sum(a, b):
    s = a + b
    bb = s - a
    return s, (a - (s - bb)) + (b - bb)


def _split(a):
    c = _SPLIT * a
    h = c - (c - a)
    return h, a - h


def _two_prod(a, b):
    p = a * b
    ah, al = _split(a)
    bh, bl = _split(b)
    return p, ((ah * bh - p) + ah * bl + al * bh) + al * bl


def _dd_sum(h, lo, axis):
    """Σ along ``axis`` of the terms h + lo (hi parts summed by TwoSum, pairwise; lows in float64)."""
    h, lo = np.moveaxis(h, axis, 0), np.moveaxis(lo, axis, 0)
    while h.shape[0] > 1:
        if h.shape[0] % 2:
            z = np.zeros((1,) + h.shape[1:])
            h, lo = np.concatenate([h, z]), np.concatenate([lo, z])
        s, e = _two_sum(h[0::2], h[1::2])
        h, lo = s, lo[0::2] + lo[1::2] + e
    return h[0], lo[0]


def dd_mean(mf):
    """M̄ = M₀ + Σ q_i L_i R_i as a double-double pair (Mh, Ml), q_i = 1 − p_i exactly (TwoSum)."""
    Mh = np.block([[mf.A0, mf.B0], [mf.C0, mf.D0]]).astype(float)
    Ml = np.zeros_like(Mh)
    for t in mf.links:
        L, R = np.asarray(t.L, float), np.asarray(t.R, float)
        rows, cols = np.flatnonzero(np.any(L != 0, axis=1)), np.flatnonzero(np.any(R != 0, axis=0))
        ph, pl = _two_prod(L[rows][:, :, None], R[:, cols][None, :, :])     # rows × r × cols, exact
        bh, bl = _dd_sum(ph, pl, 1)
        qh, ql = _two_sum(1.0, -float(t.p))
        th, tl = _two_prod(bh, qh)
        tl = tl + (bh * ql + bl * qh)
        ix = np.ix_(rows, cols)
        sh, se = _two_sum(Mh[ix], th)
        Mh[ix], Ml[ix] = sh, Ml[ix] + tl + se
    return Mh, Ml


def dd_quadratic(G, Mh, Ml, n):
    """M̄ᵀ diag(G, I) M̄ (M̄ = Mh + Ml) as a double-double pair, through the zero pattern of M̄."""
    top_h, top_l, bot_h, bot_l = Mh[:n], Ml[:n], Mh[n:], Ml[n:]
    c = Mh.shape[1]
    cols_t = _cols((top_h != 0) | (top_l != 0))
    GMh, GMl = np.empty((n, c)), np.empty((n, c))
    for j, idx in enumerate(cols_t):
        if not idx.size:
            GMh[:, j] = GMl[:, j] = 0.0
            continue
        ph, pl = _two_prod(G[:, idx], top_h[idx, j][None, :])
        GMh[:, j], lo = _dd_sum(ph, pl, 1)
        GMl[:, j] = lo + G[:, idx] @ top_l[idx, j]
    Hh, Hl = np.empty((c, c)), np.empty((c, c))
    for i, idx in enumerate(cols_t):
        if not idx.size:
            Hh[i] = Hl[i] = 0.0
            continue
        ph, pl = _two_prod(top_h[idx, i][:, None], GMh[idx])
        Hh[i], Hl[i] = _dd_sum(ph, pl + top_h[idx, i][:, None] * GMl[idx], 0)
    for i, idx in enumerate(_cols((bot_h != 0) | (bot_l != 0))):
        if not idx.size:
            continue
        ph, pl = _two_prod(bot_h[idx, i][:, None], bot_h[idx])
        zh, zl = _dd_sum(ph, pl + bot_h[idx, i][:, None] * bot_l[idx], 0)
        sh, se = _two_sum(Hh[i], zh)
        Hh[i], Hl[i] = sh, Hl[i] + zl + se
    # the low parts of M̄ on the left: terms of size u·T, in float64 (error u²·T)
    Hl += top_l.T @ (GMh + GMl) + bot_l.T @ (bot_h + bot_l)
    return Hh, Hl


def dd_lambda(mf, G, gamma):
    """Λ in long double after a double-double assembly, the pattern of M̄, and the links' absolute terms.

    M̄ᵀdiag(G, I)M̄ in double-double (:func:`dd_quadratic`); diag(G, γ²I)
    minus it by TwoSum, so the cancellation is exact and what is left is
    small; the link terms v_i R_iᵀ(L_iᵀdiag(G, I)L_i)R_i (k small blocks) in
    long double; the sum rounded to long double at the end.
    """
    n, m = mf.n_states, mf.n_inputs
    ld = np.longdouble
    G = np.asarray(G, float)
    Mh, Ml = dd_mean(mf)
    Hh, Hl = dd_quadratic(G, Mh, Ml, n)
    Dh, Dl = np.zeros_like(Hh), np.zeros_like(Hh)
    Dh[:n, :n] = G
    gh, gl = _two_prod(float(gamma), float(gamma))
    Dh[n:, n:], Dl[n:, n:] = gh * np.eye(m), gl * np.eye(m)
    Lh, e = _two_sum(Dh, -Hh)
    Ll = e + Dl - Hl
    links = np.zeros(Hh.shape, dtype=ld)
    Gd = G.astype(ld)
    link_abs = np.zeros(Hh.shape)
    for t in mf.links:
        if not t.variance > 0:
            continue
        q = ld(1) - ld(t.p)
        v = q * (ld(1) - q)
        L, R = np.asarray(t.L, float), np.asarray(t.R, float)
        rows, cols = np.flatnonzero(np.any(L != 0, axis=1)), np.flatnonzero(np.any(R != 0, axis=0))
        rx, rz = rows[rows < n], rows[rows >= n]
        Lx, Lz, Rc = L[rx].astype(ld), L[rz].astype(ld), R[:, cols].astype(ld)
        S = Lx.T @ Gd[np.ix_(rx, rx)] @ Lx + Lz.T @ Lz
        links[np.ix_(cols, cols)] += v * (Rc.T @ (S @ Rc))
        aS = np.abs(L[rx]).T @ np.abs(G[np.ix_(rx, rx)]) @ np.abs(L[rx]) + np.abs(L[rz]).T @ np.abs(L[rz])
        link_abs[np.ix_(cols, cols)] += float(v) * (np.abs(R[:, cols]).T @ aS @ np.abs(R[:, cols]))
    Lam = (Lh.astype(ld) - links) + Ll.astype(ld)
    return ld(0.5) * (Lam + Lam.T), Mh, link_abs


def check_parts(mf, G, gamma, T):
    """(Λ in long double, its entrywise error bound) for :func:`._links_hinf.check_upper`.

    ``T``: the absolute-value expression of Λ's terms (|diag(G, γ²I)| +
    N̄ᵀdiag(|G|, I)N̄ + the links'), computed by the caller in float64.
    """
    Lam, Mh, link_abs = dd_lambda(mf, G, gamma)
    S = chain_lengths(mf, Mh)
    r = max([t.L.shape[1] for t in mf.links], default=1)
    rows = max([int(np.count_nonzero(np.any(np.asarray(t.L) != 0, axis=1))) for t in mf.links], default=0)
    c_link = 2 * rows + 2 * r + 4 + len(mf.links) + 16
    eps_ld = float(np.finfo(np.longdouble).eps)
    bound = 1.01 * (64.0 * (S + 8.0) ** 2 * U * U * T + c_link * eps_ld * link_abs) + 4 * eps_ld * np.abs(
        np.asarray(Lam, float))
    return Lam, bound
