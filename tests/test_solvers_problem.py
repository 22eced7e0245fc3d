"""The problem of a fit (kept constants, mu = 0, fallbacks), against dense linear algebra."""

import numpy as np
import pytest
from conftest import dense_operator, igl_laplacian, leading

from skrpca import RegularizedPCA
from skrpca import _solvers
from skrpca._solvers import lanczos
from skrpca._solvers.dense import solve_dense
from skrpca._solvers.krylov import stack
from skrpca._solvers.problem import choose_solver, solve_problem


def test_choose_solver_reads_the_shape_alone():
    assert choose_solver(1000, 10, "auto") == "dense"
    assert choose_solver(1001, 10, "auto") == "lanczos"
    assert choose_solver(3000, 1000, "auto") == "dense"
    assert choose_solver(10, 3, "krylov") == "krylov"


def test_solve_problem_places_the_kept_constants_first(two_spheres):
    laplacian = igl_laplacian(*two_spheres)
    G = np.random.default_rng(4).normal(size=(laplacian.n_vertices, 3))

    def eig(G, t, n, forced):
        return (*solve_dense(laplacian, G, t, n, forced), "dense")

    values, parts, used = solve_problem(
        laplacian, G, 1.0, 5, mu_zero=False, keep_constants=True, eig=eig, label="dense")
    Q = stack(parts)
    null = laplacian._null_basis()
    # The constants first: the leading eigenvectors of the covariance on their span.
    np.testing.assert_allclose(null @ (null.T @ Q[:, :2]), Q[:, :2], atol=1e-12)
    within = np.linalg.eigvalsh((null.T @ G) @ (null.T @ G).T)[::-1]
    np.testing.assert_allclose(values[:2], within, rtol=1e-12)
    np.testing.assert_allclose(Q[:, :2].T @ G @ G.T @ Q[:, :2], np.diag(within), atol=1e-10)
    M = dense_operator(laplacian, G, 1.0, null)
    np.testing.assert_allclose(values[2:], leading(M, 3, null), rtol=1e-10)
    assert used == "dense"


@pytest.mark.parametrize("solver, module, capacity, next_solver", [
    ("krylov", _solvers, "krylov_capacity", "lanczos"),
    ("lanczos", lanczos, "lanczos_capacity", "arpack")])
def test_a_full_basis_hands_over_to_the_next_solver(problem, monkeypatch, solver, module,
                                                   capacity, next_solver):
    # krylov to lanczos to ARPACK, as the guide says.
    laplacian, _ = problem
    X = np.random.default_rng(3).normal(size=(5, laplacian.n_vertices))
    monkeypatch.setattr(module, capacity, lambda n, k, *block: k + 2)
    model = RegularizedPCA(20, mu=1.0, laplacian=laplacian, solver=solver,
                           random_state=0).fit(X)
    monkeypatch.undo()
    assert model.solver_ == next_solver
    dense = RegularizedPCA(20, mu=1.0, laplacian=laplacian, solver="dense").fit(X)
    np.testing.assert_allclose(model.explained_variance_, dense.explained_variance_,
                               rtol=1e-8)
