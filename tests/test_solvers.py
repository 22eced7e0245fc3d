"""The eigen solvers, against dense linear algebra."""

import re

import numpy as np
import pytest
import scipy.linalg
from conftest import bumpy, icosphere, igl_laplacian, sphere_poses
from sklearn.utils import check_random_state

from skrpca import ConvergenceError, Laplacian, RegularizedPCA, path_laplacian
from skrpca import _solvers


@pytest.fixture(scope="module")
def mesh_laplacian(small_mesh):
    return igl_laplacian(*small_mesh)


@pytest.fixture(scope="module")
def problem(mesh_laplacian, small_mesh):
    V, _ = small_mesh
    rng = np.random.default_rng(0)
    X = np.vstack([V.T * (1 + 0.1 * rng.normal()) for _ in range(3)])
    G = (X * np.sqrt(mesh_laplacian.mass)).T / np.sqrt(len(X) - 1)
    return mesh_laplacian, G


@pytest.fixture(scope="module")
def sphere_problem():
    """A bumpy icosphere of 642 vertices and three poses: room for Krylov bases."""
    _, _, laplacian, X = sphere_poses(3, seed=5, n_poses=3)
    return laplacian, (X * np.sqrt(laplacian.mass)).T / np.sqrt(len(X) - 1)


def dense_operator(laplacian, G, t, forced):
    """``Pi (G G^T + t L^+) Pi`` from numpy's pinv, independently of the package."""
    inv_sqrt = 1 / np.sqrt(laplacian.mass)
    L = laplacian.stiffness.toarray() * inv_sqrt[:, None] * inv_sqrt[None, :]
    M = t * np.linalg.pinv(L, rcond=1e-10, hermitian=True)
    if G is not None:
        M += G @ G.T
    if forced is not None:
        Pi = np.eye(len(M)) - forced @ forced.T
        M = Pi @ M @ Pi
    return M


def leading(M, n, forced=None):
    """The ``n`` leading eigenvalues of ``M`` on the complement of ``forced``."""
    if forced is not None:
        basis = scipy.linalg.qr(forced, mode="full")[0][:, forced.shape[1]:]
        M = basis.T @ M @ basis
    return np.linalg.eigvalsh(M)[::-1][:n]


def assert_eigenpairs(M, values, vectors, reference, rtol=1e-8):
    np.testing.assert_allclose(values, reference, rtol=rtol, atol=1e-12 * reference[0])
    np.testing.assert_allclose(vectors.T @ vectors, np.eye(len(values)), atol=1e-9)
    residual = np.linalg.norm(M @ vectors - vectors * values, axis=0)
    assert np.all(residual <= 1e-8 * values[0])


@pytest.mark.parametrize("use_forced", [True, False])
@pytest.mark.parametrize("t", [0.0, 1e-3, 1.0])
def test_arpack_and_dense_match_numpy(problem, use_forced, t):
    laplacian, G = problem
    forced = laplacian._null_basis() if use_forced else None
    n = 30 if t else 2  # at t = 0 only the data rank is nonzero
    M = dense_operator(laplacian, G, t, forced)
    reference = leading(M, n, forced)
    rng = np.random.RandomState(0)
    values, vectors = _solvers.solve_arpack(laplacian, G, t, n, forced,
                                            v0=rng.uniform(-1, 1, laplacian.n_vertices))
    assert_eigenpairs(M, values, vectors, reference)
    values, vectors = _solvers.solve_dense(laplacian, G, t, n, forced)
    assert_eigenpairs(M, values, vectors, reference)
    if forced is not None:
        assert np.abs(forced.T @ vectors).max() < 1e-10


@pytest.mark.parametrize("use_forced", [True, False])
@pytest.mark.parametrize("t", [0.0, 1e-3, 1.0])
def test_lanczos_matches_numpy(sphere_problem, use_forced, t):
    laplacian, G = sphere_problem
    forced = laplacian._null_basis() if use_forced else None
    n = 30 if t else 2
    M = dense_operator(laplacian, G, t, forced)
    values, vectors = _solvers.solve_lanczos(laplacian, G, t, n, forced,
                                             random_state=np.random.RandomState(0))
    assert_eigenpairs(M, values, vectors, leading(M, n, forced))
    if forced is not None:
        assert np.abs(forced.T @ vectors).max() < 1e-10


def test_lanczos_removes_a_forced_data_span(sphere_problem):
    laplacian, G = sphere_problem
    null = laplacian._null_basis()
    U, singular, _ = np.linalg.svd(G, full_matrices=False)
    U = U[:, singular > 1e-10 * singular[0]]
    forced = np.hstack([U, np.linalg.qr(null - U @ (U.T @ null))[0]])
    values, vectors = _solvers.solve_lanczos(laplacian, None, 1.0, 10, forced,
                                             random_state=np.random.RandomState(1))
    M = dense_operator(laplacian, None, 1.0, forced)
    assert_eigenpairs(M, values, vectors, leading(M, 10, forced))
    assert np.abs(forced.T @ vectors).max() < 1e-10


@pytest.mark.parametrize("n_pairs, capacities", [(15, range(24, 200, 8)),
                                                  (40, range(60, 260, 16))])
def test_accepted_lanczos_pairs_meet_the_tolerance_on_their_true_residual(
        sphere_problem, n_pairs, capacities):
    # 15 pairs: one vector at a time; 40 pairs: 4-column blocks in rounds of chains.
    laplacian, G = sphere_problem
    null = laplacian._null_basis()
    M = dense_operator(laplacian, G, 0.5, null)
    outcomes = []
    for capacity in capacities:
        result = _solvers.solve_lanczos(laplacian, G, 0.5, n_pairs, null, tol=1e-9,
                                        random_state=np.random.RandomState(2),
                                        capacity=capacity)
        outcomes.append(result is not None)
        if result is not None:
            values, vectors = result
            residual = np.linalg.norm(M @ vectors - vectors * values, axis=0)
            assert np.all(residual <= 1e-9 * values + 1e-13 * values[0])
    # Rejected while the basis was small, accepted once it holds the pairs.
    assert not outcomes[0] and outcomes[-1]


def lanczos_rounds(capsys):
    """The rounds of blocks the last verbose solve reported, as {chain length: count}."""
    line = [row for row in capsys.readouterr().out.splitlines() if "rounds of blocks" in row][-1]
    chains = re.search(r"rounds of blocks: ([^)]*)\)", line).group(1)
    return {int(b): int(a) for a, b in re.findall(r"(\d+) of (\d+)", chains)}


@pytest.mark.parametrize("t", [1e-3, 1e-2, 1.0])
def test_rounds_of_chained_blocks_match_numpy(sphere_problem, t, capsys):
    # 40 pairs: 4-column blocks in rounds of up to 4. At t = 1e-3 the data's pairs stand
    # far above the rest, the chains lose orthogonality fastest and the rounds shorten.
    laplacian, G = sphere_problem
    null = laplacian._null_basis()
    M = dense_operator(laplacian, G, t, null)
    values, vectors = _solvers.solve_lanczos(laplacian, G, t, 40, null,
                                             random_state=np.random.RandomState(4), verbose=2)
    assert_eigenpairs(M, values, vectors, leading(M, 40, null), rtol=1e-10)
    assert max(lanczos_rounds(capsys)) > 1


def test_discarded_rounds_leave_the_blocks_to_single_steps(sphere_problem, monkeypatch, capsys):
    # A chain that lost more than _LAG_DISCARD is thrown away; here every chain is.
    monkeypatch.setattr(_solvers, "_LAG_DISCARD", 0.0)
    laplacian, G = sphere_problem
    null = laplacian._null_basis()
    M = dense_operator(laplacian, G, 1.0, null)
    values, vectors = _solvers.solve_lanczos(laplacian, G, 1.0, 30, null,
                                             random_state=np.random.RandomState(6), verbose=2)
    assert_eigenpairs(M, values, vectors, leading(M, 30, null), rtol=1e-10)
    assert set(lanczos_rounds(capsys)) == {1}


def test_a_round_that_exhausts_the_space_hands_over_to_single_steps(sphere_problem, capsys):
    # Without the prior the operator has the data's rank, 3: the chain's QR fails, and the
    # block-by-block steps fill the basis with random columns.
    laplacian, G = sphere_problem
    null = laplacian._null_basis()
    M = dense_operator(laplacian, G, 0.0, null)
    values, vectors = _solvers.solve_lanczos(laplacian, G, 0.0, 2, null, block=4,
                                             random_state=np.random.RandomState(7), verbose=2)
    assert_eigenpairs(M, values, vectors, leading(M, 2, null))
    assert set(lanczos_rounds(capsys)) == {1}


@pytest.mark.parametrize("t, data", [(0.7, True), (0.7, False), (0.0, True)])
@pytest.mark.parametrize("forced", ["constants", "data", None])
def test_block_operator_applies_the_projected_operator(sphere_problem, forced, t, data):
    laplacian, G = sphere_problem
    null = laplacian._null_basis()
    F = {"constants": null, "data": np.linalg.qr(np.hstack([G, null]))[0], None: None}[forced]
    G = G if data else None
    M = dense_operator(laplacian, G, t, F)
    Q = _solvers.project_out(F, np.random.default_rng(8).standard_normal((len(M), 4)))
    operator = _solvers._BlockOperator(laplacian, G, t, F, 4)
    assert operator.in_range == (forced is not None and t > 0)
    scale = np.abs(dense_operator(laplacian, G, t, None)).max()  # M is 0 for G in F, t 0
    for _ in range(2):  # the buffers are reused from call to call
        np.testing.assert_allclose(operator(Q), M @ Q, atol=1e-12 * scale)


@pytest.mark.parametrize("kind, near_orthogonal", [
    ("orthogonal columns of unequal norms", True),
    ("condition number 1e4", False),
])
@pytest.mark.parametrize("in_place", [False, True])
def test_cholesky_qr_matches_householder_qr(kind, near_orthogonal, in_place):
    rng = np.random.default_rng(3)
    U = np.linalg.qr(rng.standard_normal((500, 4)))[0]
    if near_orthogonal:  # one pass: the scaled Gram matrix is the identity to rounding
        W = U * np.array([1.0, 10.0, 0.1, 3.0])
    else:
        V = np.linalg.qr(rng.standard_normal((4, 4)))[0]
        W = U @ np.diag(np.geomspace(1.0, 1e-4, 4)) @ V.T
    W = np.asfortranarray(W)
    assert _solvers._near_orthogonal(W.T @ W) == near_orthogonal
    out = W.copy(order="F") if in_place else np.empty_like(W, order="F")
    R = _solvers._cholesky_qr(out if in_place else W, out, np.empty_like(W, order="F"))
    np.testing.assert_allclose(out.T @ out, np.eye(4), atol=1e-14)
    np.testing.assert_allclose(out @ R, W, atol=1e-14 * np.abs(W).max())
    householder = np.linalg.qr(W)[1]
    signs = np.sign(np.diag(householder))[:, None]
    np.testing.assert_allclose(R, signs * householder, rtol=1e-10, atol=1e-14)


def test_lanczos_reaches_the_modes_symmetric_data_miss():
    laplacian, G = symmetric_problem()
    null = laplacian._null_basis()
    M = dense_operator(laplacian, G, 50.0, null)
    values, vectors = _solvers.solve_lanczos(laplacian, G, 50.0, 8, null,
                                             random_state=np.random.RandomState(3))
    assert_eigenpairs(M, values, vectors, leading(M, 8, null))


@pytest.fixture(scope="module")
def round_sphere():
    """A round icosphere of 642 vertices: eigenvalues of multiplicity 3, 5 and 7 (4 + 3)."""
    return igl_laplacian(*icosphere(3))


@pytest.mark.parametrize("t", [1e-3, 1.0])
def test_lanczos_finds_every_copy_of_a_repeated_eigenvalue(round_sphere, t):
    # One vector at a time (the block width for 10 pairs) spans one direction of each
    # eigenspace the data leave repeated; the check for missed pairs brings in the others.
    V, _ = icosphere(3)
    X = np.vstack([V.T * (1 + 0.1 * i) for i in range(3)])
    G = (X * np.sqrt(round_sphere.mass)).T / np.sqrt(len(X) - 1)
    null = round_sphere._null_basis()
    M = dense_operator(round_sphere, G, t, null)
    reference = leading(M, 10, null)
    assert np.sum(np.isclose(reference, reference[3], rtol=1e-9)) == 5
    values, vectors = _solvers.solve_lanczos(round_sphere, G, t, 10, null,
                                             random_state=np.random.RandomState(0))
    assert_eigenpairs(M, values, vectors, reference)


def test_missed_pair_check_finds_a_left_out_copy(round_sphere):
    null = round_sphere._null_basis()
    M = dense_operator(round_sphere, None, 1.0, null)
    basis = scipy.linalg.qr(null, mode="full")[0][:, null.shape[1]:]
    values, vectors = np.linalg.eigh(basis.T @ M @ basis)
    values, vectors = values[::-1][:9], (basis @ vectors)[:, ::-1][:, :9]
    rng = np.random.RandomState(1)
    # The leading 8 pairs (the first 3 and 5 copies) and one of the 7 copies that follow.
    assert not _solvers._missed_pair(round_sphere, None, 1.0, null, values, vectors, 1, rng, 0)
    # Without the second of the leading 3 copies, the 8 others are not the leading 8.
    kept = np.delete(np.arange(9), 1)
    assert _solvers._missed_pair(round_sphere, None, 1.0, null, values[kept],
                                 vectors[:, kept], 1, rng, 0)


def test_arpack_rejects_too_many_components(problem):
    laplacian, G = problem
    with pytest.raises(ValueError, match="solver='arpack' needs n_components <"):
        _solvers.solve_arpack(laplacian, G, 1.0, laplacian.n_vertices, None)


def test_arpack_failures_raise_convergence_error(problem, monkeypatch):
    from scipy.sparse.linalg import ArpackNoConvergence

    from skrpca import _laplacian

    laplacian, G = problem

    def no_convergence(*args, **kwargs):
        raise ArpackNoConvergence("no convergence", np.zeros(2), np.zeros((3, 2)))

    monkeypatch.setattr(_solvers, "eigsh", no_convergence)
    monkeypatch.setattr(_laplacian, "eigsh", no_convergence)
    monkeypatch.setattr(_laplacian, "solve_lanczos", lambda *args, **kwargs: None)
    with pytest.raises(ConvergenceError, match=r"ARPACK did not converge for 5 eigenpairs "
                                               r"\(2 converged\)"):
        _solvers.solve_arpack(laplacian, G, 1.0, 5, None)
    big = path_laplacian(1200)
    with pytest.raises(ConvergenceError, match="1 Laplacian eigenpairs"):
        big._lambda_1()


def test_choose_solver_reads_the_shape_alone():
    assert _solvers.choose_solver(1000, 10, "auto") == "dense"
    assert _solvers.choose_solver(1001, 10, "auto") == "lanczos"
    assert _solvers.choose_solver(3000, 1000, "auto") == "dense"
    assert _solvers.choose_solver(10, 3, "krylov") == "krylov"


def krylov_basis(laplacian, data, *, constants, n_random=_solvers.N_RANDOM, capacity=400,
                 rows=None):
    start = _solvers.krylov_start(laplacian, data, n_random, check_random_state(0))
    return _solvers.KrylovBasis(laplacian, start, constants=constants, capacity=capacity,
                                rows=rows)


@pytest.mark.parametrize("constants", [True, False])
def test_one_krylov_basis_serves_every_t_and_every_fold(sphere_problem, constants):
    laplacian, _ = sphere_problem
    rng = np.random.default_rng(1)
    rows = rng.normal(size=(laplacian.n_vertices, 6))
    forced = laplacian._null_basis() if constants else None
    basis = krylov_basis(laplacian, rows, constants=constants, rows=rows)
    for t in [1e-3, 1.0, 30.0]:
        for train in [np.arange(4), np.arange(2, 6)]:
            fold = rows[:, train]
            G = (fold - fold.mean(axis=1, keepdims=True)) / np.sqrt(len(train) - 1)
            M = dense_operator(laplacian, G, t, forced)
            reference = leading(M, 12, forced)
            values, vectors = basis.solve(G, t, 12, forced)
            assert_eigenpairs(M, values, vectors, reference)
            # The same problem given by its rows: no product with the basis.
            selected, in_basis = basis.solve(_solvers.RowSelection(train, True), t, 12,
                                             forced, dense=False)
            np.testing.assert_allclose(selected, values, rtol=1e-12, atol=1e-13 * values[0])
            np.testing.assert_allclose(np.abs(np.sum(in_basis.dense() * vectors, axis=0)), 1,
                                       atol=1e-8)


@pytest.mark.parametrize("round_", [True, False])
def test_krylov_residual_bound_holds_over_many_blocks(round_):
    # Many blocks on a 2,562-vertex sphere: the rounding each step leaves behind
    # (and any drift of the basis into the constants) must be inside the bound.
    V, F = icosphere(4)
    V = V if round_ else bumpy(V)
    laplacian = igl_laplacian(V, F)
    X = np.vstack([V.T * (1 + 0.1 * i) for i in range(3)])
    null = laplacian._null_basis()
    t = 1.0
    G = ((X - X.mean(axis=0)) * np.sqrt(laplacian.mass)).T / np.sqrt(len(X) - 1)
    basis = krylov_basis(laplacian, G, constants=True,
                         capacity=_solvers.krylov_capacity(laplacian.n_vertices, 100))
    values, vectors = basis.solve(G, t, 100)
    M = dense_operator(laplacian, G, t, null)
    residual = np.linalg.norm(M @ vectors - vectors * values, axis=0)
    assert np.all(residual <= 1e-10 * values + 1e-13 * values[0])
    assert_eigenpairs(M, values, vectors, leading(M, 100, null))


def test_krylov_gives_up_on_a_pair_its_random_columns_miss(round_sphere):
    # One random column, data on the first eigenspace only: the Krylov space holds
    # one direction of each later eigenspace, and the check for missed pairs sees it.
    V, _ = icosphere(3)
    X = np.vstack([V.T * (1 + 0.1 * i) for i in range(3)])
    G = ((X - X.mean(axis=0)) * np.sqrt(round_sphere.mass)).T / np.sqrt(len(X) - 1)
    null = round_sphere._null_basis()
    reference = leading(dense_operator(round_sphere, G, 1.0, null), 20, null)
    basis = krylov_basis(round_sphere, G, constants=True, n_random=1)
    assert basis.solve(G, 1.0, 20) is None
    # With the default random columns every pair is there.
    values, _ = krylov_basis(round_sphere, G, constants=True).solve(G, 1.0, 20)
    np.testing.assert_allclose(values, reference, rtol=1e-10)


def test_krylov_removes_a_forced_data_span(sphere_problem):
    # The mu = 0 completion: the prior on the complement of the data and the constants.
    laplacian, G = sphere_problem
    null = laplacian._null_basis()
    U, singular, _ = np.linalg.svd(G, full_matrices=False)
    U = U[:, singular > 1e-10 * singular[0]]  # the data span (rank 3)
    remainder = np.linalg.qr(null - U @ (U.T @ null))[0]
    forced = np.hstack([U, remainder])
    basis = krylov_basis(laplacian, G, constants=True)
    values, vectors = basis.solve(None, 1.0, 10, forced)
    M = dense_operator(laplacian, None, 1.0, forced)
    assert_eigenpairs(M, values, vectors, leading(M, 10, forced))
    assert np.abs(forced.T @ vectors).max() < 1e-10


def test_accepted_krylov_pairs_meet_the_tolerance_on_their_true_residual(sphere_problem):
    laplacian, G = sphere_problem
    basis = krylov_basis(laplacian, G, constants=True, capacity=300)
    M = dense_operator(laplacian, G, 0.5, laplacian._null_basis())
    outcomes = []
    while not basis.exhausted and len(outcomes) < 40:
        result = basis.ritz(G, 0.5, 15, laplacian._null_basis())
        outcomes.append(result is not None)
        if result is not None:
            values, coefficients = result
            vectors = basis.B[:, :basis.size] @ coefficients
            residual = np.linalg.norm(M @ vectors - vectors * values, axis=0)
            assert np.all(residual <= 1e-10 * values + 1e-13 * values[0])
        basis.extend(1)
    # Rejected while the basis was small, accepted once it holds the pairs.
    assert not outcomes[0] and outcomes[-1]


def symmetric_problem():
    """Mirror-symmetric data on a mirror-symmetric chain of 401 features."""
    laplacian = path_laplacian(401)
    x = np.linspace(-1, 1, 401)
    rng = np.random.default_rng(2)
    X = np.array([np.cos(np.pi * k * x) * rng.normal() + 0.3 * x**2 * rng.normal()
                  for k in range(1, 5)])
    X = 0.5 * (X + X[:, ::-1])  # exactly symmetric
    return laplacian, X.T / np.sqrt(3)


def test_krylov_reaches_the_modes_symmetric_data_miss():
    # Symmetric data span a Krylov space of symmetric functions (in exact arithmetic);
    # at large t the leading pairs include antisymmetric modes of the prior, which the
    # random columns of the start block reach.
    laplacian, G = symmetric_problem()
    null = laplacian._null_basis()
    M = dense_operator(laplacian, G, 50.0, null)
    reference = leading(M, 8, null)
    mixed = krylov_basis(laplacian, G, constants=True)
    values, vectors = mixed.solve(G, 50.0, 8, null)
    assert_eigenpairs(M, values, vectors, reference)


def test_krylov_reaches_a_part_the_data_never_move(two_spheres):
    V, F = two_spheres
    laplacian = igl_laplacian(V, F)
    moving = laplacian.component_labels == 0
    X = np.tile(V[:, 0], (6, 1))
    X[:, moving] += np.random.default_rng(14).normal(size=(6, moving.sum()))
    for mu in [1e-3, 10.0]:
        model = RegularizedPCA(30, mu=mu, laplacian=laplacian, solver="krylov",
                               random_state=0).fit(X)
        dense = RegularizedPCA(30, mu=mu, laplacian=laplacian, solver="dense").fit(X)
        assert model.solver_ == "krylov"
        np.testing.assert_allclose(model.explained_variance_, dense.explained_variance_,
                                   rtol=1e-8, atol=1e-12 * dense.explained_variance_[0])


def test_krylov_gives_up_when_its_basis_is_full(problem):
    laplacian, G = problem
    basis = krylov_basis(laplacian, G, constants=True, capacity=25)
    assert basis.solve(G, 1.0, 20, laplacian._null_basis()) is None
    assert basis.exhausted


@pytest.mark.parametrize("solver, capacity", [("krylov", "krylov_capacity"),
                                              ("lanczos", "lanczos_capacity")])
def test_a_full_basis_hands_over_to_arpack(problem, monkeypatch, solver, capacity):
    laplacian, _ = problem
    X = np.random.default_rng(3).normal(size=(5, laplacian.n_vertices))
    monkeypatch.setattr(_solvers, capacity, lambda n, k, *block: k + 2)
    model = RegularizedPCA(20, mu=1.0, laplacian=laplacian, solver=solver,
                           random_state=0).fit(X)
    monkeypatch.undo()
    assert model.solver_ == "arpack"
    dense = RegularizedPCA(20, mu=1.0, laplacian=laplacian, solver="dense").fit(X)
    np.testing.assert_allclose(model.explained_variance_, dense.explained_variance_,
                               rtol=1e-8)


def test_solve_problem_places_the_kept_constants_first(two_spheres):
    laplacian = igl_laplacian(*two_spheres)
    G = np.random.default_rng(4).normal(size=(laplacian.n_vertices, 3))

    def eig(G, t, n, forced):
        return (*_solvers.solve_dense(laplacian, G, t, n, forced), "dense")

    values, parts, used = _solvers.solve_problem(
        laplacian, G, 1.0, 5, mu_zero=False, keep_constants=True, eig=eig, label="dense")
    Q = _solvers.stack(parts)
    null = laplacian._null_basis()
    # The constants first: the leading eigenvectors of the covariance on their span.
    np.testing.assert_allclose(null @ (null.T @ Q[:, :2]), Q[:, :2], atol=1e-12)
    within = np.linalg.eigvalsh((null.T @ G) @ (null.T @ G).T)[::-1]
    np.testing.assert_allclose(values[:2], within, rtol=1e-12)
    np.testing.assert_allclose(Q[:, :2].T @ G @ G.T @ Q[:, :2], np.diag(within), atol=1e-10)
    M = dense_operator(laplacian, G, 1.0, null)
    np.testing.assert_allclose(values[2:], leading(M, 3, null), rtol=1e-10)
    assert used == "dense"
