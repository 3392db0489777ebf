"""Certified H∞ norm of a moment form (independent Bernoulli links) without the 2k-mode equivalent.

The route of :func:`meshflight.solvers.hinf.hinf_norm` — SMS test, γ search
by Newton tests of the Riccati equation C.16, then a certificate both ways —
with every expectation over the flags taken in moment form
(:mod:`._links_game`): k + 1 terms, k of them low rank, instead of 2k dense
modes.

Upper certificate (Theorem 5.3, i.i.d.): G ≻ 0 with

    Λ = diag(G, γ²I) − M̄ᵀ diag(G, I) M̄ − Σ v_i R_iᵀ (L_iᵀ diag(G, I) L_i) R_i ≻ 0,

which is exactly Σ_θ Pr(θ) M(θ)ᵀ diag(G, I) M(θ) over the 2^k flag vectors,
i.e. the enumerated MJLS's inequality.  The check (:func:`check_upper`)
reads only M₀, the factors L_i, R_i and p_i: it forms M̄ itself, assembles Λ
in long double (double above LONG_DOUBLE_SIZE), and bounds the rounding of
every entry by c·ε·T with T the same expression in absolute values
(|M₀| + Σ q_i |L_i||R_i| for M̄) and c counting the longest chain of
operations (Higham, Accuracy and Stability, §3.5: |fl(AB) − AB| ≤ γ_k |A||B|
for any summation order).  Positive definiteness is then decided as in
:func:`._hinf_certificate._scaled_margin`.

Lower certificate: the disturbance w(0) = w₀, then the recorded gains, then
w = Kx forever, with its energies from exact Stein solutions and the
residual bound of :func:`._hinf_certificate.check_lower`, all in moment form.

:func:`lyapunov_bracket` certifies a loose bracket without the γ search
(two Stein solves), for systems where the search does not fit a budget.
"""
from __future__ import annotations

import math
import time

import numpy as np

from . import _hinf_certificate as _cert
from . import _hinf_sinusoid as _sin
from . import _links_check as _chk
from . import _links_upper as _up
from . import _mjls_riccati as _ric
from ._links_game import MomentGame, MomentStein, Moments, d_bound, mean_lower_bound

#: Λ up to this size is assembled in long double (non-BLAS products: ~0.5 s at 400)
LONG_DOUBLE_SIZE = 400
#: above LONG_DOUBLE_SIZE, Λ is still assembled in long double (:mod:`._links_check`) when M₀ is this sparse
SPARSE_FILL = 0.1
#: the moment route is taken when the 2k-mode equivalent stores more than this many numbers
EQUIVALENT_NUMBERS = 2_000_000


def moment_route(mf) -> bool:
    """Whether :func:`hinf_norm` should take the moment route for ``mf`` (the faster one).

    The equivalent MJLS stores and multiplies 2k' dense (n + q) × (n + m)
    matrices per Hamiltonian; the moment form one, plus Σ r_i (2n + q + m)
    numbers.  Measured (benchmarks/bench_links.py, same run): the moment
    route ×1.1 on the 5-link platoon and ×2.4 on the 9-UAV mesh (k = 8,
    n = 139), the same γ.  Below EQUIVALENT_NUMBERS (which both shipped
    examples are) the equivalent is kept anyway: its certificates are the
    ones the documented brackets and the link-importance derivatives were
    computed with.  Above, the equivalent's 2k' dense modes grow out of
    memory (198 modes × 1504² at the 10×10 mesh: 3.6 GB).
    """
    k = sum(1 for t in mf.links if t.variance > 0)
    return k >= 2 and 2 * k * (mf.n_states + mf.n_outputs) * (mf.n_states + mf.n_inputs) > EQUIVALENT_NUMBERS


# ---------------------------------------------------------------------------
# upper certificate
def _exact_parts(mf, dtype):
    """M̄ (formed from M₀ and the factors in ``dtype``), its absolute bound, and the varying links."""
    n = mf.n_states
    M0 = np.block([[mf.A0, mf.B0], [mf.C0, mf.D0]]).astype(dtype)
    Mbar, Nbar = M0.copy(), np.abs(M0).astype(float)
    var = []
    for t in mf.links:
        q = dtype(1) - dtype(t.p)
        L, R = t.L.astype(dtype), t.R.astype(dtype)
        Mbar += q * (L @ R)
        Nbar += float(q) * (np.abs(t.L) @ np.abs(t.R))
        v = q * (dtype(1) - q)
        if v > 0:
            var.append((v, L, R))
    return Mbar, Nbar, var, n


def _wquad(X, M, n, Iz):
    """Mᵀ diag(X, Iz·I) M."""
    top = M[:n]
    return top.T @ (X @ top) + Iz * (M[n:].T @ M[n:])


def _lambda(mf, G, gamma, dtype, sparse=False):
    """(Λ in ``dtype``, its absolute bound T (double), the chain count c); ``sparse``: (Λ, its error bound), :mod:`._links_check`."""
    n, m, q = mf.n_states, mf.n_inputs, mf.n_outputs
    aG = np.abs(np.asarray(G, float))
    if sparse:
        Nbar = _chk.abs_mean(mf)
        var = [(float(t.variance), np.asarray(t.L, float), np.asarray(t.R, float)) for t in mf.links
               if t.variance > 0]
    else:
        Mbar, Nbar, var, n = _exact_parts(mf, dtype)
        Gd = np.asarray(G, dtype=dtype)
        Lam = -_wquad(Gd, Mbar, n, dtype(1))
        Lam[:n, :n] += Gd
        Lam[n:, n:] += dtype(gamma) ** 2 * np.eye(m, dtype=dtype)
        for v, L, R in var:
            S = L[:n].T @ Gd @ L[:n] + L[n:].T @ L[n:]
            Lam -= v * (R.T @ (S @ R))
        Lam = 0.5 * (Lam + Lam.T)
    T = _wquad(aG, Nbar, n, 1.0)
    T[:n, :n] += aG
    T[n:, n:] += float(gamma) ** 2 * np.eye(m)
    for v, L, R in var:
        aL, aR = np.abs(L.astype(float)), np.abs(R.astype(float))
        T += float(v) * (aR.T @ ((aL[:n].T @ aG @ aL[:n] + aL[n:].T @ aL[n:]) @ aR))
    # the longest chains: M̄ (every link's r-term product, k sums) then two products of inner size n or q,
    # a link term's five factors, k + 3 final sums
    if sparse:
        return _chk.check_parts(mf, G, gamma, T)
    r = max([t.L.shape[1] for t in mf.links], default=0)
    c = 1.01 * (2 * (n + q) + 2 * (sum(t.L.shape[1] for t in mf.links) + 2) + 4 * r + 2 * len(mf.links) + 16)
    return Lam, T, c


def _sparse_enough(mf) -> bool:
    """M̄ = [[Ā, B̄], [C̄, D̄]] under SPARSE_FILL filled: Λ in long double through its zero pattern."""
    M0 = np.block([[mf.A0, mf.B0], [mf.C0, mf.D0]])
    return np.count_nonzero(M0) < SPARSE_FILL * M0.size


def check_upper(mf, G, gamma, eps=0.0) -> _cert.UpperCertificate:
    """Verify ‖S‖∞ < γ from G alone for the moment form (module docstring); kind ``"moment"``.

    Λ in long double (dense, n + m + q ≤ LONG_DOUBLE_SIZE), else in
    double-double through M₀'s zero pattern (:mod:`._links_check`) when M₀ is
    sparse, else float64.  A sparse system whose dense long double test fails
    is tested again in double-double (its bound is ~1e4 times smaller; both are
    rigorous, so this only turns undecided margins into passes).
    """
    n = mf.n_states
    G = _ric.sym(np.asarray(G, dtype=float))
    if G.shape != (n, n) or not np.all(np.isfinite(G)):
        return _cert.UpperCertificate(float(gamma), (G,), eps, -math.inf, 0.0, False, "moment")
    small = n + mf.n_inputs + mf.n_outputs <= LONG_DOUBLE_SIZE
    sparse = _sparse_enough(mf)
    if small:
        Lam, T, c = _lambda(mf, G, gamma, np.longdouble)
        out = _decide(G, gamma, eps, Lam, c * _LD_EPS * T, c * _LD_EPS * np.abs(G))
        if out.passed or not sparse:
            return out
    elif not sparse:
        Lam, T, c = _lambda(mf, G, gamma, np.float64)
        e = float(np.finfo(float).eps)
        return _decide(G, gamma, eps, Lam, c * e * T, c * e * np.abs(G))
    Lam, bound = _lambda(mf, G, gamma, np.longdouble, True)
    return _decide(G, gamma, eps, Lam, bound, 16 * _LD_EPS * np.abs(G))


_LD_EPS = float(np.finfo(np.longdouble).eps)


def _decide(G, gamma, eps, Lam, bound, G_bound) -> _cert.UpperCertificate:
    """Λ ≻ 0 and G ≻ 0 beyond their rounding bounds (:func:`._hinf_certificate._scaled_margin`)."""
    worst, thr, ok = math.inf, 0.0, True
    for L, A in ((Lam, bound), (G.astype(np.longdouble), G_bound)):
        lam, b = _cert._scaled_margin(L, A)
        ok = ok and lam > b
        if lam - b < worst - thr:
            worst, thr = lam, b
    return _cert.UpperCertificate(float(gamma), (G,), float(eps), float(worst), float(thr), bool(ok), "moment")


def upper_certificate(game: MomentGame, mf, gamma):
    """A strict solution at γ (ε ladder of :func:`._hinf_certificate.upper_certificate`), checked; or None."""
    r0 = _ric.newton_test(game, gamma, rtol=1e-14)
    if not r0["feasible"]:
        return None
    last = check_upper(mf, r0["G"][0], gamma, 0.0)
    if last.passed:
        return last
    H = game.hamiltonian(r0["G"])[0]
    s = float(np.diag(r0["G"][0] - H[:game.n, :game.n]).max()) if game.n else 1.0
    s = s if s > 0 else max(1.0, float(np.abs(r0["G"][0]).max()))
    for eps in _cert.EPS_LADDER:
        r = _ric.newton_test(game.perturbed(eps * s * np.eye(game.n)), gamma, rtol=1e-14)
        if not r["feasible"]:
            continue
        c = check_upper(mf, r["G"][0], gamma, eps)
        if c.passed:
            return c
        last = c if c.min_eig - c.threshold > last.min_eig - last.threshold else last
    return last


# ---------------------------------------------------------------------------
# lower certificate
def _policy(mom: Moments, K):
    """(L_K, Qz, Qw) of the policy w = Kx: the value recursion's operator and weights."""
    st = MomentStein(mom, K)
    IK = np.vstack([np.eye(mom.n), K])
    return st, mom.quad(np.zeros((mom.n, mom.n)), IK), K.T @ K


def check_lower(mf, K, schedule=(), mom: Moments | None = None) -> _cert.LowerCertificate:
    """The certified gain of w(0) = w₀, the gains of ``schedule`` (last first), then ``K`` forever."""
    mom = Moments(mf) if mom is None else mom
    n, m = mom.n, mom.m
    K = np.asarray(K[0] if isinstance(K, (list, tuple)) else K, dtype=float)
    fail = _cert.LowerCertificate(0.0, (K,), np.zeros(m), None, math.nan, math.nan, math.inf, False)
    st, Qz, Qw = _policy(mom, K)
    try:
        sols = [st.solve([Q], rtol=1e-11)[0] for Q in (Qz, Qw, np.eye(n))]
    except (np.linalg.LinAlgError, ValueError):
        return fail
    res = [float(np.linalg.norm(_ric.sym(X - st.apply(X) - Q), 2)) for X, Q in zip(sols, (Qz, Qw, np.eye(n)))]
    Z, W, X = sols
    rz, rw, rI = res
    if not (np.all(np.isfinite(X)) and _ric.is_pd(X)) or rI >= 0.5:
        return fail
    X = X / (1.0 - rI)
    amp = float(np.linalg.eigvalsh(X)[-1])
    for Kj in schedule:
        Kj = np.asarray(Kj[0] if isinstance(Kj, (list, tuple)) else Kj, dtype=float)
        pst, pz, pw = _policy(mom, Kj)
        Z, W, X = pst.apply(Z) + pz, pst.apply(W) + pw, pst.apply(X)
    T0 = np.vstack([np.zeros((n, m)), np.eye(m)])
    Az = mom.quad(Z, T0, 1.0)
    Bw = _ric.sym(np.eye(m) + mom.quad(W, T0, 0.0))
    Bx = mom.quad(X, T0, 0.0)
    import scipy.linalg as sla
    lam, vec = sla.eigh(Az, Bw)
    w0 = vec[:, -1] / np.linalg.norm(vec[:, -1])
    ez, ew = float(w0 @ Az @ w0), float(w0 @ Bw @ w0)
    steps = len(schedule) + 1
    err = float(max(rz, rw) * (w0 @ Bx @ w0)) + 64 * steps * n * _cert.EPS * (abs(ez) + abs(ew))
    g2 = (ez - err) / (ew + err)
    if not g2 > 0:
        return fail
    return _cert.LowerCertificate(math.sqrt(g2), (K,), w0, None, ez, ew, err, True,
                                  tuple(tuple(k) for k in schedule), amp)


def lower_witness(game: MomentGame, mf, gamma, K_start, max_steps):
    """Value iteration from the value of ``K_start`` until V = γ²I − Hww breaks (:func:`._hinf_certificate.lower_witness`)."""
    st, Qz, Qw = _policy(game.mom, K_start[0])
    try:
        G = st.solve([Qz - gamma * gamma * Qw], rtol=1e-11)
    except (np.linalg.LinAlgError, ValueError):
        return None
    schedule = []
    for _ in range(max_steps + 1):
        F, K, ok = game.step(G, gamma)
        if not ok:
            return check_lower(mf, K_start, schedule, game.mom)
        if not all(np.all(np.isfinite(f)) for f in F):
            return None
        schedule.append(K)
        G = F
    return None


def _mean_gain(mom: Moments, w: float) -> float:
    """σ̄ of the mean system's frequency response at ω (one complex solve)."""
    n = mom.n
    M = mom.Mbar
    X = np.linalg.solve(np.exp(1j * w) * np.eye(n) - M[:n, :n], M[:n, n:])
    return float(np.linalg.norm(M[n:, :n] @ X + M[n:, n:], 2))


def mean_witness(mf, mom: Moments | None = None) -> _cert.LowerCertificate:
    """‖S‖∞ ≥ the mean system's gain at its grid peak: E‖z‖² ≥ ‖E z‖², and E z obeys (Ā, B̄, C̄, D̄).

    For a deterministic w, θ(k) is independent of x(k), so E x follows the
    mean system; a sinusoid at ω along the top singular vector has a gain
    tending to σ̄(Ḡ(e^{iω})).  Stored as ``w0 = [ω]`` with no gain K (the form
    of :func:`._hinf_certificate.frequency_witness`); 1e-9 relative is left
    for the re-check's rounding.
    """
    mom = Moments(mf) if mom is None else mom
    n = mom.n
    lam = np.linalg.eigvals(mom.Mbar[:n, :n])
    ws = np.unique(np.concatenate([np.linspace(0.0, np.pi, 33), np.abs(np.angle(lam[np.abs(lam) > 0.5]))[:64]]))
    vals = [_mean_gain(mom, w) for w in ws]
    k = int(np.argmax(vals))
    g = vals[k] * (1 - 1e-9)
    return _cert.LowerCertificate(g, (), np.array([ws[k]]), None, vals[k] ** 2, 1.0, 1e-9, g > 0, (), math.nan)


def open_loop_upper(mf, game: MomentGame, P0, X, tol: float = 1e-3):
    """The upper end of :func:`lyapunov_bracket` from its two open-loop solves P₀, X (checked), or None."""
    mom, n = game.mom, game.n
    H0, H1 = mom.quad(P0), mom.quad(X, Iz=0.0)          # H(P₀ + εX) = H0 + εH1
    best = (math.inf, None)
    scale = max(1.0, float(np.abs(np.diag(P0)).max()))
    for eps in scale * np.logspace(-6, 1, 22):
        Lxx = _ric.sym(P0 + eps * X - H0[:n, :n] - eps * H1[:n, :n])
        try:
            c = np.linalg.cholesky(Lxx)
        except np.linalg.LinAlgError:
            continue
        Hxw = H0[:n, n:] + eps * H1[:n, n:]
        Y = np.linalg.solve(c, Hxw)
        g2 = float(np.linalg.eigvalsh(_ric.sym(H0[n:, n:] + eps * H1[n:, n:] + Y.T @ Y))[-1])
        if g2 < best[0]:
            best = (g2, eps)
    if best[1] is None:
        return None
    return check_upper(mf, P0 + best[1] * X, math.sqrt(best[0]) * (1 + tol), best[1])


def lyapunov_bracket(mf, game: MomentGame | None = None, tol: float = 1e-3):
    """A certified bracket from two Stein solves of the open loop (no γ search), for systems too large for it.

    Upper: G = P₀ + εX with P₀ − L(P₀) = E[CᵀC] and X − L(X) = I (L the
    open loop's second-moment operator), so G − Hxx(G) = εI; Λ ≻ 0 then holds
    for γ² > λmax(Hww + Hwx (εI)⁻¹ Hxw), minimized over ε on a grid, and the
    γ found (times 1 + tol) is checked by :func:`check_upper`.  Lower: the
    best deterministic sinusoid (:mod:`._hinf_sinusoid`, from the same two
    solves), or :func:`mean_witness` when that is higher.  Returns a :class:`~._hinf_certificate.HinfCertificate`;
    the bracket is loose (an open-loop G), never claimed as the norm.
    :func:`._links_upper.certify_search_free` tightens the upper end.
    """
    game = MomentGame(mf) if game is None else game
    mom, n, m = game.mom, game.n, game.m
    st = game.stein([np.zeros((m, n))])
    IX = np.vstack([np.eye(n), np.zeros((m, n))])
    P0 = st.solve([mom.quad(np.zeros((n, n)), IX)], rtol=1e-11)[0]
    X = st.solve([np.eye(n)], rtol=1e-11)[0]
    up = open_loop_upper(mf, game, P0, X, tol)
    low = _sin.sinusoid_witness(_sin.Spread.of_moments(mf, game), solved=(P0, X))   # the same two solves
    mean = mean_witness(mf, mom)
    if low is None or not low.passed or low.gamma < mean.gamma:
        low = mean
    return _cert.HinfCertificate(up, low)


def verify(mf, certificate) -> tuple[bool, bool]:
    """Re-run both checks of a moment-route certificate on ``mf`` (see :func:`hinf.verify_certificate`)."""
    up, lo = certificate.upper, certificate.lower
    up_ok = bool(up is not None and check_upper(mf, up.G[0], up.gamma, up.eps).passed)
    lo_ok = False
    if lo is not None and lo.kind == "sinusoid":                 # a deterministic sinusoid, exact mean square
        lo_ok = _sin.check_sinusoid(_up.moment_spread(mf), lo)
    elif lo is not None and not lo.K and lo.w0.size == 1:        # the mean system's frequency witness
        lo_ok = bool(_mean_gain(Moments(mf), float(lo.w0[0])) >= lo.gamma)
    elif lo is not None:
        again = check_lower(mf, lo.K, lo.schedule)
        lo_ok = bool(again.passed and again.gamma >= lo.gamma * (1 - 1e-7))
    return up_ok, lo_ok


# ---------------------------------------------------------------------------
_verdict = _cert.verdict       # the one rule, shared with the other H∞ route


def _certify(mf, game, lo, hi, tol, G_hi, K_hi, witness_steps, approach):
    """Certified bracket around the search's (lo, hi), as :func:`hinf._certify` (moment form).

    ``approach``: :func:`hinf._approach` (passed in: this module is imported by :mod:`.hinf`).
    """
    up = low = None
    for k in (0.1, 0.25, 0.45):
        up = upper_certificate(game, mf, hi * (1 + k * tol))
        if up is not None and up.passed:
            break
    top = up.gamma if up is not None and up.passed else hi
    need, floor = top / (1 + tol), top / (1 + 0.98 * tol)
    low = _sin.sinusoid_witness(_sin.Spread.of_moments(mf, game))       # two Stein solves, no search
    if low is not None and low.passed and low.gamma >= need:
        return _verdict(up, low, tol)
    K_near = approach(game, lo, hi, K_hi, G_hi, tol, max_tests=16 if game.n <= 100 else 6)
    if K_near is not None:
        c = check_lower(mf, K_near, (), game.mom)
        if c.passed and (low is None or not low.passed or c.gamma > low.gamma):
            low = c
    small = game.n <= 100 or witness_steps is not None
    steps = _cert.witness_steps(game) if witness_steps is None else int(witness_steps)
    targets = (0.5 * (lo + hi), lo, 0.5 * (lo + floor), floor) if small else (lo,)
    for target in targets:
        if target <= 0 or (low is not None and low.passed and low.gamma >= need):
            break
        r = _ric.newton_test(game, target)
        if r["feasible"]:
            continue
        for start in (K_hi, r.get("policy")) if small else (r.get("policy"),):
            if start is None:
                continue
            c = lower_witness(game, mf, target, start, steps)
            if c is not None and c.passed and (low is None or c.gamma > low.gamma):
                low = c
            if low is not None and low.gamma >= need:
                break
    return _verdict(up, low, tol)


def hinf_norm(mf, tol, bracket=None, gamma0=None, witness_steps=None, progress=None, approach=None) -> dict:
    """:func:`meshflight.solvers.hinf.hinf_norm` by the moment route (arguments already checked).

    Returns the arguments of :class:`~meshflight.solvers.hinf.HinfResult` as a
    dict (gamma, status, method, bracket, certificate, iterations, seconds,
    detail); :mod:`.hinf` builds the result and warns when it is not ``success``.
    """
    from . import mjls_links
    from ._hinf_search import GammaSearch
    t0 = time.perf_counter()

    def result(gamma, status, bracket, cert=None, iterations=0, **detail):
        return dict(gamma=gamma, status=status, method="riccati", bracket=bracket, certificate=cert,
                    iterations=iterations, seconds=time.perf_counter() - t0, detail=dict(detail, route="moment"))
    stable, radius = mjls_links.sms(mf)
    if not stable:
        return result(math.inf, "not_sms", (math.inf, math.inf), reason="not second-moment stable")
    game = MomentGame(mf)
    detail = dict(links=game.mom.k)
    if mf.n_states > _up.SEARCH_FREE_STATES and bracket is None and gamma0 is None:
        return _search_free(mf, game, tol, progress, result, detail)
    try:
        with _ric.blas_threads(_ric.threads_for(mf.n_states)):
            lo = d_bound(game.mom)
            if bracket is None and gamma0 is None:
                lo = max(lo, mean_lower_bound(game.mom) * (1 - 1e-9))
            hints = [] if bracket is None else [float(bracket[1]), float(bracket[0])]
            out = GammaSearch(game, lo, tol, progress=progress).run(hints=hints, guess=gamma0)
            detail.update({k: out[k] for k in ("newton", "inner", "undecided", "conflicts")},
                          riccati_tests=out["tests"])
            t1 = time.perf_counter()
            cert, reason = _certify(mf, game, out["lo"], out["hi"], tol, out["G"], out["K"], witness_steps,
                                    approach)
            detail["certificate_seconds"] = time.perf_counter() - t1
    except (RuntimeError, np.linalg.LinAlgError, FloatingPointError, ValueError) as e:
        return result(math.inf, "numerical_trouble", (0.0, math.inf), reason=str(e), **detail)
    gamma = float(out["hi"])
    lo_c = cert.lower.gamma if cert.lower is not None and cert.lower.passed else 0.0
    hi_c = cert.upper.gamma if cert.upper is not None and cert.upper.passed else math.inf
    if reason is None:
        gamma = gamma if lo_c <= gamma <= hi_c else math.sqrt(lo_c * hi_c)
        return result(gamma, "success", (lo_c, hi_c), cert, out["tests"], **detail)
    best = gamma if lo_c <= gamma <= hi_c else hi_c
    return result(best, "numerical_trouble", (lo_c, hi_c), cert, out["tests"], reason=reason, **detail)



def _search_free(mf, game, tol, progress, result, detail):
    """:func:`hinf_norm` above SEARCH_FREE_STATES: :func:`._links_upper.certify_search_free` (no γ search)."""
    try:
        with _ric.blas_threads(_ric.threads_for(mf.n_states)):
            cert, reason, info = _up.certify_search_free(mf, game, tol, (check_upper, mean_witness, open_loop_upper),
                                                          progress)
    except (RuntimeError, np.linalg.LinAlgError, FloatingPointError, ValueError) as e:
        return result(math.inf, "numerical_trouble", (0.0, math.inf), reason=str(e), **detail)
    detail.update(info)
    lo_c = cert.lower.gamma if cert.lower is not None and cert.lower.passed else 0.0
    hi_c = cert.upper.gamma if cert.upper is not None and cert.upper.passed else math.inf
    if reason is None:
        return result(hi_c, "success", (lo_c, hi_c), cert, 0, **detail)
    return result(hi_c, "numerical_trouble", (lo_c, hi_c), cert, 0, reason=reason, **detail)
