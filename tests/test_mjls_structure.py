"""The block-triangular decomposition of the second-moment radius (solvers/_mjls_structure.py).

References: the dense Kronecker radius ρ((Pᵀ ⊗ I_{n²}) blkdiag(A_i ⊗ A_i))
of shared/design.md ("Numerical notes"), computed here independently of
meshflight, and the unstructured kernel ``second_moment_radius(m, False)``.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg as sla

import meshflight as mf
from meshflight.errors import MeshflightError
from meshflight.solvers import _mjls_structure as st
from meshflight.solvers.linearize import with_loss_probability
from meshflight.solvers.mjls import MJLS, second_moment_radius, sms

RTOL = 1e-10     # two eigenvalue computations of the same number (rounding ~1e-14 relative)


def kron_radius(A, P):
    """ρ((Pᵀ ⊗ I_{n²}) blkdiag(A_i ⊗ A_i)), Costa & Fragoso 1993 (design.md, Numerical notes)."""
    n = A[0].shape[0]
    L = np.kron(np.asarray(P).T, np.eye(n * n)) @ sla.block_diag(*[np.kron(a, a) for a in A])
    return float(np.abs(np.linalg.eigvals(L)).max())


def system(A, P):
    N, n = len(A), A[0].shape[0]
    return MJLS(A, [np.zeros((n, 1))] * N, [np.zeros((1, n))] * N, [np.zeros((1, 1))] * N, P)


def random_chain(rng, N, iid):
    if iid:
        return np.tile(rng.dirichlet(np.ones(N)), (N, 1))
    return rng.dirichlet(np.ones(N), size=N)


def block_triangular(rng, sizes, N, scale=0.6):
    """N random matrices, block lower-triangular with diagonal blocks of ``sizes`` (dense inside)."""
    n, cut = sum(sizes), np.cumsum([0, *sizes])
    A = []
    for _ in range(N):
        a = rng.standard_normal((n, n)) * scale / math.sqrt(max(sizes))
        for I in range(len(sizes)):
            a[cut[I]:cut[I + 1], cut[I + 1]:] = 0.0
        A.append(a)
    return A, [np.arange(cut[I], cut[I + 1]) for I in range(len(sizes))]


def assert_triangular(A, blocks):
    """Every A_i has no entry in a block row I, block column J with J after I."""
    assert sorted(np.concatenate(blocks).tolist()) == list(range(A[0].shape[0]))
    for I, rows in enumerate(blocks):
        for cols in blocks[I + 1:]:
            for a in A:
                assert not np.any(a[np.ix_(rows, cols)])


@pytest.mark.parametrize("sizes", [(1, 1), (2, 3), (3, 1, 2), (4, 2, 2, 1), (5, 3)])
@pytest.mark.parametrize("N", [2, 3])
@pytest.mark.parametrize("iid", [True, False])
def test_radius_matches_dense_kronecker(sizes, N, iid):
    rng = np.random.default_rng([*sizes, N, int(iid)])
    A, planted = block_triangular(rng, sizes, N)
    P = random_chain(rng, N, iid)
    blocks = st.triangular_blocks(A)
    assert len(blocks) == len(sizes)      # dense random blocks are strongly connected
    assert [b.tolist() for b in blocks] == [b.tolist() for b in planted]
    m = system(A, P)
    assert m.is_iid == iid
    r = second_moment_radius(m)
    assert r == pytest.approx(kron_radius(A, P), rel=RTOL)
    assert r == pytest.approx(second_moment_radius(m, use_structure=False), rel=RTOL)
    assert sms(m) == (r < 1 - 1e-9, r)


@pytest.mark.parametrize("iid", [True, False])
def test_unstable_block_anywhere_decides(iid):
    """A block with ρ > 1 makes the whole MJLS not SMS, whichever block it is."""
    rng = np.random.default_rng(7)
    A, blocks = block_triangular(rng, (3, 2, 3), 2, scale=0.3)
    P = random_chain(rng, 2, iid)
    for b in blocks:
        B = [a.copy() for a in A]
        c = math.sqrt(2.0 / kron_radius([a[np.ix_(b, b)] for a in A], P))   # L_bb scales with c²: radius 2
        for a in B:
            a[np.ix_(b, b)] *= c
        r = second_moment_radius(system(B, P))
        assert r >= 2 * (1 - RTOL)
        assert r == pytest.approx(kron_radius(B, P), rel=RTOL)
        assert r > 1 and not sms(system(B, P))[0]


@pytest.mark.parametrize("iid", [True, False])
def test_mixed_blocks_are_bounded_by_cauchy_schwarz(iid):
    """ρ(L_IJ) ≤ (ρ_II ρ_JJ)^½ for V_IJ ↦ Σ_i p_ij A_i,II V_i A_i,JJᵀ (module docstring)."""
    rng = np.random.default_rng(11 + iid)
    for trial in range(20):
        N = 2 + trial % 2
        P = random_chain(rng, N, iid)
        AI = [rng.standard_normal((3, 3)) * 0.5 for _ in range(N)]
        AJ = [rng.standard_normal((2, 2)) * 0.8 for _ in range(N)]
        # vec(A V Bᵀ) = (B ⊗ A) vec V (column-major vec)
        mixed = np.kron(P.T, np.eye(6)) @ sla.block_diag(*[np.kron(b, a) for a, b in zip(AI, AJ)])
        rho_IJ = np.abs(np.linalg.eigvals(mixed)).max()
        assert rho_IJ <= math.sqrt(kron_radius(AI, P) * kron_radius(AJ, P)) * (1 + 1e-12)


@pytest.mark.parametrize("iid", [True, False])
def test_permuted_states_structure_is_found(iid):
    """The states of the blocks are shuffled: the structure must be found, not assumed."""
    rng = np.random.default_rng(3)
    A, planted = block_triangular(rng, (3, 2, 4, 1, 2), 2)
    perm = rng.permutation(A[0].shape[0])          # new state s is old state perm[s]
    Ap = [a[np.ix_(perm, perm)] for a in A]
    P = random_chain(rng, 2, iid)
    blocks = st.triangular_blocks(Ap)
    assert_triangular(Ap, blocks)
    where = np.argsort(perm)                       # old state → new index
    assert sorted(map(sorted, (b.tolist() for b in blocks))) == sorted(sorted(where[b].tolist()) for b in planted)
    r = second_moment_radius(system(Ap, P))
    assert r == pytest.approx(kron_radius(Ap, P), rel=RTOL)
    assert r == pytest.approx(kron_radius(A, P), rel=RTOL)


def test_one_big_component_falls_back():
    rng = np.random.default_rng(5)
    A, _ = block_triangular(rng, (3, 3), 2)
    A[1][0, 5] = 0.1                                # one coupling back: one SCC
    assert len(st.triangular_blocks(A)) == 1
    m = system(A, [[0.3, 0.7], [0.6, 0.4]])
    r = second_moment_radius(m)
    assert r == second_moment_radius(m, use_structure=False)   # the same code path, bit for bit
    assert r == pytest.approx(kron_radius(A, m.P), rel=RTOL)


def test_zero_probability_mode_does_not_break_the_structure():
    """An i.i.d. mode with p_j = 0 never occurs, so its coupling does not count."""
    rng = np.random.default_rng(9)
    A, _ = block_triangular(rng, (2, 3, 2), 3)
    A[2] = rng.standard_normal(A[2].shape)         # full matrix, but Pr = 0
    m = system(A, [0.4, 0.6, 0.0])
    assert len(st.triangular_blocks(st.mode_matrices(m))) == 3
    assert len(st.triangular_blocks(A)) == 1
    assert second_moment_radius(m) == pytest.approx(kron_radius(A, m.P), rel=RTOL)


def test_triangular_blocks_order_tol_and_errors():
    # chain 2 → 1 → 0 (x_0 driven by x_1, x_1 by x_2): topological order is 2, 1, 0
    A = np.array([[0.5, 0.1, 0.0], [0.0, 0.4, 0.2], [0.0, 0.0, 0.3]])
    assert [b.tolist() for b in st.triangular_blocks([A])] == [[2], [1], [0]]
    assert [b.tolist() for b in st.triangular_blocks([A.T])] == [[0], [1], [2]]   # kept as it is
    B = A.copy()
    B[2, 0] = 1e-12                                 # closes the loop 0 → 2 → 1 → 0
    assert len(st.triangular_blocks([B])) == 1
    assert len(st.triangular_blocks([B], tol=1e-9)) == 3
    assert len(st.triangular_blocks([np.eye(1)])) == 1
    with pytest.raises(MeshflightError, match=r"A\[1\] has shape \(2, 3\)"):
        st.triangular_blocks([np.eye(2), np.ones((2, 3))])
    with pytest.raises(MeshflightError, match="no matrices"):
        st.triangular_blocks([])


def test_identical_blocks_are_computed_once():
    rng = np.random.default_rng(2)
    a = rng.standard_normal((3, 3)) * 0.4
    A = sla.block_diag(a, a, a)
    A[3, 0] = A[6, 3] = 0.5
    calls = []

    def radius(s):
        calls.append(s.n_states)
        return second_moment_radius(s, False)

    m = system([A, 0.5 * A], [0.5, 0.5])
    pairs = st.block_radii(m, radius)
    assert len(pairs) == 3 and calls == [3]
    r = st.blockwise_radius(m, radius)
    assert r == pytest.approx(kron_radius([a, 0.5 * a], m.P), rel=RTOL)
    # Identical coupled blocks make the full operator defective (Jordan chains of the repeated
    # block eigenvalue), so its dense eigenvalues are only good to ~ε^(1/k): 8.5e-5 measured here.
    assert r == pytest.approx(kron_radius(m.A, m.P), rel=1e-3)


# --- the UAV meshes of thesis Ch. 6 (topologies/thesis/ch6_uav_mesh_leader.toml, docs/uav.md)
# Reference filter F_c(s) = 1/(s + a), a = 0.01 ([reference] pole), sampled at T = 0.1 s
# (sample_time): its mode-independent pole e^{−aT} gives the radius e^{−2aT}.
REFERENCE_RADIUS = math.exp(-2 * 0.01 * 0.1)
P_LOSS = 0.5


def uav_mesh(rows, cols):
    d = mf.load(mf.topologies.path("thesis/ch6_uav_mesh_leader.toml"),
                overrides={"pattern.rows": rows, "pattern.cols": cols})
    return with_loss_probability(mf.linearize(d), P_LOSS)


@pytest.fixture(scope="module")
def mesh3():
    return uav_mesh(3, 3)


def distinct(radii, digits=10):
    return sorted({round(r, digits) for _, r in radii})


def test_uav_3x3_structured_radius_matches_unstructured(mesh3):
    m = mesh3
    assert m.n_modes == 2 and not np.allclose(m.A[0], m.A[1])
    blocks = st.triangular_blocks(st.mode_matrices(m))
    assert_triangular(m.A, blocks)
    # 9 vehicles × (10 + 5 states) + 4 reference-filter states, 139 in all (test_uav.py)
    assert sorted(b.size for b in blocks) == [1] * 4 + [5] * 9 + [10] * 9
    r = second_moment_radius(m)
    assert r == pytest.approx(second_moment_radius(m, use_structure=False), rel=1e-9)   # ARPACK tol 1e-10
    assert r == pytest.approx(REFERENCE_RADIUS, rel=1e-12)
    assert sms(m) == (True, r)


@pytest.mark.slow      # linearizing 1504 states takes ~16 s; the radius itself ~0.1 s
def test_uav_10x10_mesh_sms_is_the_3x3_verdict(mesh3):
    m = uav_mesh(10, 10)
    assert m.n_states == 100 * 15 + 4                 # as in the 3×3 mesh above
    blocks = st.triangular_blocks(st.mode_matrices(m))
    assert max(b.size for b in blocks) == 10 and len(blocks) == 204
    stable, r = sms(m)
    assert stable
    assert r == pytest.approx(second_moment_radius(mesh3, use_structure=False), rel=1e-9)
    # a bigger mesh repeats the 3×3 mesh's vehicle types: same distinct block radii
    unstructured = lambda s: second_moment_radius(s, False)
    assert distinct(st.block_radii(m, unstructured)) == distinct(st.block_radii(mesh3, unstructured))
