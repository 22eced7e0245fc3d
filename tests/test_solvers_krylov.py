"""The shared Krylov basis of a grid, against dense linear algebra."""

import numpy as np
import pytest
from conftest import (
    assert_eigenpairs,
    bumpy,
    dense_operator,
    icosphere,
    igl_laplacian,
    krylov_basis,
    leading,
    symmetric_problem,
)

from skrpca import RegularizedPCA
from skrpca._solvers import krylov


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
            selected, in_basis = basis.solve(krylov.RowSelection(train, True), t, 12,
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
                         capacity=krylov.krylov_capacity(laplacian.n_vertices, 100))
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


def test_an_ill_conditioned_block_stays_orthogonal_to_the_basis():
    # Poses of a bumpy sphere made from its 40 smoothest eigenfunctions, not centred:
    # a block of L^+ B whose part beside the basis has a condition number near 1e7.
    # Its QR multiplies what is left of the basis in it by that number (1e-9 of
    # orthogonality lost, then the data seemed to stand outside the basis and the
    # residual bounds stalled at 7 times the tolerance up to 793 vectors, before
    # lanczos took over). Made orthogonal once more, the basis stays orthonormal
    # and krylov converges within 91 vectors.
    from skrpca import cotangent_laplacian, poses_to_samples
    from skrpca.datasets import make_icosphere

    V, F = make_icosphere(4, bumps=0.1, random_state=0)
    laplacian = cotangent_laplacian((V, F))
    _, modes = laplacian.eigenbasis(40)
    modes = modes / np.abs(modes).max(axis=0)
    rng = np.random.default_rng(1)
    poses = [V + modes @ (rng.normal(scale=0.1, size=(40, 3)) / (1 + np.arange(40))[:, None])
             for _ in range(6)][3:]
    X = poses_to_samples(np.array(poses))
    model = RegularizedPCA(8, mu=0.1, laplacian=laplacian, center=False, solver="krylov",
                           random_state=0).fit(X)
    dense = RegularizedPCA(8, mu=0.1, laplacian=laplacian, center=False,
                           solver="dense").fit(X)
    assert model.solver_ == "krylov"
    np.testing.assert_allclose(model.explained_variance_, dense.explained_variance_,
                               rtol=1e-10)
    G = (X * np.sqrt(laplacian.mass)).T
    basis = krylov_basis(laplacian, G, constants=True)
    basis.extend(12)
    B = basis.B[:, :basis.size]
    np.testing.assert_allclose(B.T @ B, np.eye(basis.size), rtol=0, atol=1e-13)
