"""The ARPACK solver, against dense linear algebra."""

import numpy as np
import pytest
from conftest import assert_eigenpairs, dense_operator, leading

from skrpca import ConvergenceError, path_laplacian
from skrpca._solvers import arpack


@pytest.mark.parametrize("use_forced", [True, False])
@pytest.mark.parametrize("t", [0.0, 1e-3, 1.0])
def test_arpack_matches_numpy(problem, use_forced, t):
    laplacian, G = problem
    forced = laplacian._null_basis() if use_forced else None
    n = 30 if t else 2  # at t = 0 only the data rank is nonzero
    M = dense_operator(laplacian, G, t, forced)
    reference = leading(M, n, forced)
    rng = np.random.RandomState(0)
    values, vectors = arpack.solve_arpack(laplacian, G, t, n, forced,
                                            v0=rng.uniform(-1, 1, laplacian.n_vertices))
    assert_eigenpairs(M, values, vectors, reference)
    if forced is not None:
        assert np.abs(forced.T @ vectors).max() < 1e-10


def test_arpack_rejects_too_many_components(problem):
    laplacian, G = problem
    with pytest.raises(ValueError, match="solver='arpack' needs n_components <"):
        arpack.solve_arpack(laplacian, G, 1.0, laplacian.n_vertices, None)


def test_arpack_failures_raise_convergence_error(problem, monkeypatch):
    from scipy.sparse.linalg import ArpackNoConvergence

    from skrpca import _laplacian

    laplacian, G = problem

    def no_convergence(*args, **kwargs):
        raise ArpackNoConvergence("no convergence", np.zeros(2), np.zeros((3, 2)))

    monkeypatch.setattr(arpack, "eigsh", no_convergence)
    monkeypatch.setattr(_laplacian, "eigsh", no_convergence)
    monkeypatch.setattr(_laplacian, "solve_lanczos", lambda *args, **kwargs: None)
    with pytest.raises(ConvergenceError, match=r"ARPACK did not converge for 5 eigenpairs "
                                               r"\(2 converged\)"):
        arpack.solve_arpack(laplacian, G, 1.0, 5, None)
    big = path_laplacian(1200)
    with pytest.raises(ConvergenceError, match="1 Laplacian eigenpairs"):
        big._lambda_1()


def test_a_copy_of_a_repeated_eigenvalue_arpack_missed_is_reported(round_sphere,
                                                                    monkeypatch):
    # The round sphere's L^+ has eigenvalues of multiplicity 3, 5, 7, ...: ARPACK's
    # answer less one copy of the triple (the next pair in its place) is refused.
    null = round_sphere._null_basis()
    real = arpack.eigsh

    def one_copy_short(operator, k, **kwargs):
        values, vectors = real(operator, k=k + 1, **kwargs)
        order = np.argsort(values)[::-1]
        kept = np.sort(np.delete(order, 1))  # the second of the leading triple
        return values[kept], vectors[:, kept]

    complete = arpack.solve_arpack(round_sphere, None, 1.0, 6, null, random_state=0)
    M = dense_operator(round_sphere, None, 1.0, null)
    assert_eigenpairs(M, *complete, leading(M, 6, null))
    monkeypatch.setattr(arpack, "eigsh", one_copy_short)
    with pytest.raises(ConvergenceError, match="ARPACK missed one of the 6 leading pairs: a copy"):
        arpack.solve_arpack(round_sphere, None, 1.0, 6, null, random_state=0)


def test_arpack_of_the_zero_operator_gives_orthonormal_functions_beside_the_forced():
    # No data and no prior (a Laplacian without edges at mu = 0): every function is an
    # eigenfunction of eigenvalue 0, where ARPACK itself has no Krylov space.
    laplacian = path_laplacian(12)
    forced = np.linalg.qr(np.random.default_rng(1).normal(size=(12, 3)))[0]
    values, vectors = arpack.solve_arpack(laplacian, None, 0.0, 4, forced)
    np.testing.assert_array_equal(values, np.zeros(4))
    np.testing.assert_allclose(vectors.T @ vectors, np.eye(4), atol=1e-12)
    assert np.abs(forced.T @ vectors).max() < 1e-12
