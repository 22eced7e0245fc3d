"""The dense solver, against numpy's pseudo-inverse and eigendecomposition."""

import numpy as np
import pytest
from conftest import assert_eigenpairs, dense_operator, leading

from skrpca._solvers import dense


@pytest.mark.parametrize("use_forced", [True, False])
@pytest.mark.parametrize("t", [0.0, 1e-3, 1.0])
def test_dense_matches_numpy(problem, use_forced, t):
    laplacian, G = problem
    forced = laplacian._null_basis() if use_forced else None
    n = 30 if t else 2  # at t = 0 only the data rank is nonzero
    M = dense_operator(laplacian, G, t, forced)
    reference = leading(M, n, forced)
    values, vectors = dense.solve_dense(laplacian, G, t, n, forced)
    assert_eigenpairs(M, values, vectors, reference)
    if forced is not None:
        assert np.abs(forced.T @ vectors).max() < 1e-10
