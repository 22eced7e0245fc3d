"""The Laplacian type and the path Laplacian."""

import pickle

import numpy as np
import pytest
import scipy.linalg
import scipy.sparse as sp
from sklearn.base import clone

from skrpca import Laplacian, RegularizedPCA, path_laplacian


def test_path_laplacian_spectrum_is_the_dct():
    n = 12
    lap = path_laplacian(n)
    values = scipy.linalg.eigh(lap.stiffness.toarray(), eigvals_only=True)
    expected = 4 * np.sin(np.pi * np.arange(n) / (2 * n)) ** 2
    np.testing.assert_allclose(values, expected, atol=1e-12)
    np.testing.assert_array_equal(lap.mass, np.ones(n))
    assert lap.n_connected_components == 1


def test_path_laplacian_of_one_vertex_is_zero():
    lap = path_laplacian(1)
    assert lap.stiffness.shape == (1, 1) and lap.stiffness.nnz == 0
    assert lap.n_connected_components == 1


@pytest.mark.parametrize("n, error, match", [(0, ValueError, "n_vertices must be >= 1"),
                                             (2.0, TypeError, "n_vertices must be an integer")])
def test_path_laplacian_rejects(n, error, match):
    with pytest.raises(error, match=match):
        path_laplacian(n)


def test_components_and_constant_functions():
    W = sp.block_diag([path_laplacian(3).stiffness, sp.csr_matrix((1, 1)),
                       path_laplacian(2).stiffness]).tocsr()
    # Put the isolated vertex first to check the labels follow first appearance.
    order = np.array([3, 0, 1, 2, 4, 5])
    W = W[order][:, order]
    mass = np.array([4.0, 1.0, 2.0, 1.0, 0.5, 0.5])
    lap = Laplacian(W, mass)
    assert lap.n_connected_components == 3
    np.testing.assert_array_equal(lap.component_labels, [0, 1, 1, 1, 2, 2])
    constants = lap.constant_functions()
    np.testing.assert_allclose(constants.T @ (mass[:, None] * constants), np.eye(3))
    np.testing.assert_allclose(lap.stiffness @ constants, 0.0, atol=1e-14)
    np.testing.assert_allclose(constants[:, 1], [0, 0.5, 0.5, 0.5, 0, 0])


def test_clone_shares_and_pickle_drops_the_cache():
    lap = path_laplacian(30)
    X = np.random.default_rng(0).normal(size=(5, 30))
    RegularizedPCA(5, laplacian=lap).fit(X)
    assert lap._cache  # something was cached by the fit
    assert clone(RegularizedPCA(laplacian=lap)).laplacian is lap
    assert lap.__sklearn_clone__() is lap
    again = pickle.loads(pickle.dumps(lap))
    assert again._cache == {}
    assert (again.stiffness != lap.stiffness).nnz == 0
    np.testing.assert_array_equal(again.mass, lap.mass)
    lap.clear_cache()
    assert lap._cache == {}


def test_accepts_libigl_style_input():
    W = -path_laplacian(4).stiffness  # libigl's negative semidefinite sign
    with pytest.raises(ValueError, match="positive semidefinite"):
        Laplacian(W, np.ones(4))
    lap = Laplacian(-W, sp.diags(np.full(4, 0.25)))
    np.testing.assert_array_equal(lap.mass, np.full(4, 0.25))
    assert "n_vertices=4" in repr(lap) and "area=1" in repr(lap)
