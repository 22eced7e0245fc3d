"""The discrete Laplace-Beltrami operator as a (stiffness, mass) pair."""

import threading

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from ._validation import check_int, check_mass, check_stiffness

__all__ = ["Laplacian", "path_laplacian"]


class Laplacian:
    """A discrete Laplace-Beltrami operator in weak form.

    The operator is the pair ``(W, A)`` of a sparse symmetric positive
    semidefinite stiffness matrix ``W`` and a positive lumped mass
    ``A = diag(mass)``; its eigenfunctions solve ``W v = lambda A v`` and are
    ``A``-orthonormal. The null space of ``W`` must be the locally constant
    functions: one constant per connected component of the sparsity graph.

    The object is validated once, at construction. It is immutable by
    convention and is *shared*, never copied, by :func:`sklearn.base.clone`,
    so that work that depends only on the operator (a sparse factorization,
    the connected components, the smallest nonzero eigenvalue) is cached on
    it and reused by every estimator that holds it, across a grid search.
    Pickling keeps the matrices and drops the caches, which are rebuilt on
    first use.

    Parameters
    ----------
    stiffness : {sparse matrix, ndarray} of shape (n_vertices, n_vertices)
        Symmetric positive semidefinite stiffness ``W`` with a positive
        diagonal (the opposite sign of libigl's ``cotmatrix``) and zero row
        sums. Stored as float64 CSR.
    mass : array-like of shape (n_vertices,) or diagonal matrix
        Positive lumped mass (area per vertex). A diagonal matrix, as
        returned by ``igl.massmatrix``, is accepted and its diagonal taken.

    Attributes
    ----------
    stiffness : scipy.sparse.csr_matrix of shape (n_vertices, n_vertices)
        The validated stiffness matrix.
    mass : ndarray of shape (n_vertices,)
        The validated lumped mass.
    n_vertices : int
        Number of vertices (or points, or features).
    n_connected_components : int
        Number of connected components of the sparsity graph of ``W``; the
        dimension of the null space of ``W``.
    component_labels : ndarray of shape (n_vertices,)
        Connected component of each vertex, numbered from 0 in order of
        first appearance.

    See Also
    --------
    path_laplacian : The chain over ordered features.
    cotangent_laplacian : Cotangent stiffness and Voronoi mass of a mesh.
    knn_laplacian : An operator for point clouds.

    Examples
    --------
    >>> import numpy as np
    >>> import scipy.sparse as sp
    >>> from skrpca import Laplacian
    >>> W = sp.csr_matrix(np.array([[1.0, -1.0], [-1.0, 1.0]]))
    >>> lap = Laplacian(W, np.array([0.5, 0.5]))
    >>> lap.n_vertices, lap.n_connected_components
    (2, 1)
    """

    def __init__(self, stiffness, mass):
        self.stiffness = check_stiffness(stiffness)
        self.mass = check_mass(mass, self.stiffness.shape[0])
        self._init_cache()

    def _init_cache(self):
        self._cache = {}
        self._lock = threading.RLock()

    @property
    def n_vertices(self):
        return self.stiffness.shape[0]

    def _cached(self, key, compute):
        """Return ``self._cache[key]``, computing it once with ``compute()``."""
        with self._lock:
            cache = self._cache
            if key not in cache:
                cache[key] = compute()
            return cache[key]

    def clear_cache(self):
        """Drop cached factorizations and spectra (they are rebuilt on demand)."""
        with self._lock:
            self._cache.clear()

    def _components(self):
        def compute():
            count, labels = connected_components(
                self.stiffness, directed=False, return_labels=True
            )
            # Renumber in order of first appearance, so labels are deterministic.
            _, first = np.unique(labels, return_index=True)
            order = np.argsort(first)
            relabel = np.empty(count, dtype=np.intp)
            relabel[order] = np.arange(count)
            return int(count), relabel[labels]

        return self._cached("components", compute)

    @property
    def n_connected_components(self):
        return self._components()[0]

    @property
    def component_labels(self):
        return self._components()[1].copy()

    def constant_functions(self):
        """The ``A``-orthonormal locally constant functions.

        Returns
        -------
        constants : ndarray of shape (n_vertices, n_connected_components)
            Column ``c`` is ``1 / sqrt(area_c)`` on component ``c`` and zero
            elsewhere, so that ``constants.T @ (mass[:, None] * constants)``
            is the identity.
        """
        count, labels = self._components()
        areas = np.bincount(labels, weights=self.mass, minlength=count)
        constants = np.zeros((self.n_vertices, count))
        constants[np.arange(self.n_vertices), labels] = 1.0 / np.sqrt(areas[labels])
        return constants

    # --- sharing and pickling -------------------------------------------------
    def __sklearn_clone__(self):
        return self

    def __getstate__(self):
        return {"stiffness": self.stiffness, "mass": self.mass}

    def __setstate__(self, state):
        self.stiffness = state["stiffness"]
        self.mass = state["mass"]
        self._init_cache()

    def __repr__(self):
        return (
            f"Laplacian(n_vertices={self.n_vertices}, nnz={self.stiffness.nnz}, "
            f"area={self.mass.sum():.6g})"
        )


def path_laplacian(n_vertices):
    """The Laplacian of a chain (path graph) over ordered features.

    The stiffness is the second-difference matrix with free (Neumann) ends,
    ``W = D.T @ D`` for the forward difference ``D``; the mass is one per
    feature. This is the setting of the paper's Section 2: ordered signals
    such as spectra or time series, where neighbouring features are
    neighbouring samples. Its eigenvectors are the DCT-II basis, with
    eigenvalues ``4 sin(pi k / (2 n))**2``.

    Parameters
    ----------
    n_vertices : int
        Number of features (vertices of the chain), at least 1.

    Returns
    -------
    laplacian : Laplacian
        The operator, with ``n_vertices`` vertices and one connected
        component.

    Examples
    --------
    >>> from skrpca import path_laplacian
    >>> lap = path_laplacian(4)
    >>> lap.stiffness.toarray()
    array([[ 1., -1.,  0.,  0.],
           [-1.,  2., -1.,  0.],
           [ 0., -1.,  2., -1.],
           [ 0.,  0., -1.,  1.]])
    """
    n_vertices = check_int(n_vertices, "n_vertices", minimum=1)
    difference = sp.diags(
        [-np.ones(n_vertices - 1), np.ones(n_vertices - 1)],
        [0, 1],
        shape=(n_vertices - 1, n_vertices),
    )
    stiffness = (difference.T @ difference).tocsr()
    if n_vertices == 1:
        stiffness = sp.csr_matrix((1, 1))
    return Laplacian(stiffness, np.ones(n_vertices))
