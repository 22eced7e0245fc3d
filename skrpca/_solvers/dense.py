"""The dense solver: a symmetric eigendecomposition of the whole operator, for
small problems and as the reference the iterative solvers are tested against."""

import numpy as np
import scipy.linalg

from .._operators import dense_pinv


def _descending(values, vectors):
    order = np.argsort(values)[::-1]
    return values[order], vectors[:, order]


def solve_dense(laplacian, G, t, n_components, forced=None):
    """Leading eigenpairs by a dense symmetric eigendecomposition.

    Parameters
    ----------
    laplacian : Laplacian
    G : ndarray of shape (n_vertices, k) or None
        Data factor, ``G G^T = A^(1/2) C A^(1/2)``.
    t : float
        Weight of the prior ``L^+`` (``mu * prior_scale``); 0 drops it.
    n_components : int
        Number of eigenpairs wanted.
    forced : ndarray of shape (n_vertices, f) or None
        Orthonormal columns whose span is excluded.

    Returns
    -------
    values : ndarray of shape (n_components,), descending
    vectors : ndarray of shape (n_vertices, n_components), orthonormal
    """
    n_vertices = laplacian.n_vertices
    matrix = t * dense_pinv(laplacian) if t > 0 else np.zeros((n_vertices, n_vertices))
    if G is not None:
        matrix += G @ G.T
    n_forced = 0 if forced is None else forced.shape[1]
    if n_forced:
        full, _ = scipy.linalg.qr(forced, mode="full")
        basis = full[:, n_forced:]
        matrix = basis.T @ matrix @ basis
    size = matrix.shape[0]
    values, vectors = scipy.linalg.eigh(matrix, subset_by_index=[size - n_components, size - 1])
    if n_forced:
        vectors = basis @ vectors
    return _descending(values, vectors)
