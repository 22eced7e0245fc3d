"""The discrete Laplace-Beltrami operator as a (stiffness, mass) pair."""

import collections
import hashlib
import multiprocessing
import os
import pickle
import threading
import weakref

import numpy as np
import scipy.linalg
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components
from scipy.sparse.linalg import ArpackNoConvergence, eigsh

from ._operators import (
    DENSE_MAX_VERTICES,
    NOT_PSD,
    ConvergenceError,
    PinnedFactor,
    apply_pinv,
    dense_pinv,
    flip_signs,
    one_blas_pool,
    prefers_dense,
    project_out,
    regularized_operator,
)
from ._solvers import solve_lanczos
from ._validation import check_int, check_mass, check_stiffness

__all__ = ["Laplacian", "path_laplacian"]

# Past DENSE_MAX_VERTICES, trace(L^+) is the sum over this many leading eigenvalues
# and a Hutchinson estimate, with this many probes, of the rest.
PINV_TRACE_DEFLATION = 10
PINV_TRACE_PROBES = 64


class Laplacian:
    """A discrete Laplace-Beltrami operator in weak form.

    The operator is the pair ``(W, A)`` of a sparse symmetric positive
    semidefinite stiffness matrix ``W`` and a positive lumped mass
    ``A = diag(mass)``; its eigenfunctions solve ``W v = lambda A v`` and are
    ``A``-orthonormal. The null space of ``W`` must be the locally constant
    functions: one constant per connected component of the sparsity graph.

    The constructor checks that ``W`` is square and symmetric with a
    nonnegative diagonal and zero row sums, and that the masses are
    positive; that ``W`` is semidefinite with no null direction beside the
    constants is checked where it is first factored (a ``ValueError``). The
    object is immutable: its arrays are read-only copies of the input. It
    is *shared*, never copied, by :func:`sklearn.base.clone`, so that what
    depends only on the operator (the connected components, a sparse
    factorization, the smallest nonzero eigenvalue, the leading eigenpairs of
    :meth:`eigenbasis`) is computed once and reused by every estimator that
    holds it, across a grid search.
    Nothing that depends on data is kept on it: a fit is a function of its
    parameters and data alone. ``nbytes`` tells what the cache holds and
    :meth:`clear_cache` drops it. Pickling keeps the matrices and drops the
    cache; unpickled where an equal operator was unpickled before (the tasks
    of a parallel search on one worker), it is that object, with its cache.

    Parameters
    ----------
    stiffness : {sparse matrix, ndarray} of shape (n_vertices, n_vertices)
        Symmetric positive semidefinite stiffness ``W`` with a nonnegative
        diagonal (the opposite sign of libigl's ``cotmatrix``) and zero row
        sums. Stored as float64 CSR.
    mass : array-like of shape (n_vertices,) or diagonal matrix
        Positive lumped mass (area per vertex). A diagonal matrix, as
        returned by ``igl.massmatrix``, is accepted and its diagonal taken.

    Attributes
    ----------
    stiffness : scipy.sparse.csr_matrix of shape (n_vertices, n_vertices)
        The validated stiffness matrix (read-only arrays).
    mass : ndarray of shape (n_vertices,)
        The validated lumped mass (read-only).
    n_vertices : int
        Number of vertices (or points, or features).
    nbytes : int
        Bytes held by the matrices and the cache.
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
        stiffness = check_stiffness(stiffness)
        mass = check_mass(mass, stiffness.shape[0])
        for array in (stiffness.data, stiffness.indices, stiffness.indptr, mass):
            array.setflags(write=False)
        self._stiffness = stiffness
        self._mass = mass
        self._init_cache()

    def _init_cache(self):
        self._cache = {}
        self._lock = threading.RLock()
        _LOCKED[id(self)] = self

    @property
    def stiffness(self):
        # A new matrix over the stored, read-only arrays: resizing it or rebinding its
        # arrays leaves the operator (and what it has cached) as it is.
        W = self._stiffness
        return sp.csr_matrix((W.data, W.indices, W.indptr), shape=W.shape, copy=False)

    @property
    def mass(self):
        return self._mass

    @property
    def n_vertices(self):
        return self._stiffness.shape[0]

    def _cached(self, key, compute):
        """Return ``self._cache[key]``, computing it once with ``compute()``."""
        with self._lock:
            cache = self._cache
            if key not in cache:
                cache[key] = compute()
            return cache[key]

    def clear_cache(self):
        """Drop the cached factorization and spectra (they are rebuilt on demand)."""
        with self._lock:
            self._cache.clear()

    @property
    def nbytes(self):
        """Bytes held: the matrices and what is cached on them.

        The cache holds only what depends on the operator alone: the
        connected components, the null-space basis, the pinned sparse
        factorization (CHOLMOD's own storage estimated from the matrix), the
        smallest nonzero eigenvalue, ``trace(L^+)`` and the eigenpairs of
        :meth:`eigenbasis`.
        """
        total = self._mass.nbytes + sum(
            a.nbytes for a in (self._stiffness.data, self._stiffness.indices,
                               self._stiffness.indptr))
        with self._lock:
            for value in self._cache.values():
                for item in value if isinstance(value, tuple) else (value,):
                    total += int(getattr(item, "nbytes", 0))
        return total

    def _components(self):
        def compute():
            count, labels = connected_components(
                self._stiffness, directed=False, return_labels=True
            )
            # Renumber in order of first appearance, so labels are deterministic.
            _, first = np.unique(labels, return_index=True)
            order = np.argsort(first)
            relabel = np.empty(count, dtype=np.intp)
            relabel[order] = np.arange(count)
            labels = relabel[labels]
            labels.setflags(write=False)
            return int(count), labels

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
        areas = np.bincount(labels, weights=self._mass, minlength=count)
        constants = np.zeros((self.n_vertices, count))
        constants[np.arange(self.n_vertices), labels] = 1.0 / np.sqrt(areas[labels])
        return constants

    # --- operator-only caches --------------------------------------------------------
    def _null_basis(self):
        """Orthonormal basis of the null space of ``L`` in the symmetric frame."""

        def compute():
            basis = np.sqrt(self._mass)[:, None] * self.constant_functions()
            basis.setflags(write=False)
            return basis

        return self._cached("null_basis", compute)

    def _factor(self):
        """The pinned sparse Cholesky factorization of the stiffness (validates it)."""
        return self._cached(
            "factor", lambda: PinnedFactor(self._stiffness, self._components()[1])
        )

    def _lambda_1(self):
        """Smallest nonzero eigenvalue of ``W v = lambda A v``, or None if ``W = 0``.

        Computed densely up to ``DENSE_MAX_VERTICES`` vertices, else by
        Lanczos on ``L^+`` from a fixed start vector: a function of the
        operator alone.
        """

        def compute():
            count = self.n_connected_components
            if count == self.n_vertices:
                return None
            self._factor()  # the one positive-semidefiniteness check
            if prefers_dense(self.n_vertices, 1):
                # 1 / the largest eigenvalue of L^+, from the factorization of W: to
                # rounding relative to it, where the smallest of the dense L (whose
                # entries grow as the masses shrink) is only to rounding relative to
                # its largest (a mesh graded 1e6 times lost 4e-5).
                n = self.n_vertices
                top = scipy.linalg.eigh(dense_pinv(self), eigvals_only=True,
                                        subset_by_index=[n - 1, n - 1])[0]
                value = float(1.0 / top) if top > 0 else -np.inf
            else:
                values, _ = self._pinv_leading(1, return_vectors=False)
                value = float(1.0 / values[0]) if values[0] > 0 else -np.inf
            # Of a W whose null space is larger than the constants, the pinned factor
            # finds the extra direction as a pivot of the size of its rounding, and
            # lambda_1 as that: v^T W v / v^T v, at most lambda_1 max(mass), is then
            # at W's rounding (a bound free of the units of W and of the masses).
            diagonal = float(self._stiffness.diagonal().max())
            if 0 < value and value * float(self._mass.max()) <= (
                    _NULL_RTOL * np.finfo(float).eps * diagonal):
                raise ValueError(
                    f"{NOT_PSD} Its smallest nonzero eigenvalue came out {value:.3g}, at "
                    "the rounding of W: W has another null direction (edge weights that "
                    "cancel on a part).")
            if not value > 0:
                ratio = float(self._mass.max() / self._mass.min())
                raise ValueError(
                    f"the smallest nonzero eigenvalue of W v = lambda A v came out "
                    f"{value:.3g}, where a positive semidefinite W with {count} connected "
                    f"piece(s) has a positive one: the operator is numerically degenerate "
                    f"(its masses span a ratio of {ratio:.3g}). For a point cloud, points "
                    "much closer together than their neighbours (near-duplicates, a "
                    "cloud nearly on a line) cause this: merge or remove them.")
            return value

        return self._cached("lambda_1", compute)

    def _log_mass_sum(self):
        """``sum(log(mass))``, the log-determinant of ``A``."""
        return self._cached("log_mass_sum", lambda: float(np.sum(np.log(self._mass))))

    def _pinv_trace(self):
        """``trace(L^+) = sum_i 1 / lambda_i`` over the nonzero eigenvalues.

        Exact (from ``n_vertices`` solves) up to ``DENSE_MAX_VERTICES``
        vertices; past that, the leading ``PINV_TRACE_DEFLATION`` eigenvalues
        exactly and a Hutchinson estimate of the rest, ``mean_j z_j^T Pi L^+
        Pi z_j`` over ``PINV_TRACE_PROBES`` Rademacher vectors (a fixed seed)
        with ``Pi`` removing the leading eigenfunctions (see the user guide
        for its accuracy).
        """

        def compute():
            count = self.n_connected_components
            if count == self.n_vertices:
                return 0.0
            if self.n_vertices <= DENSE_MAX_VERTICES:
                return float(np.trace(dense_pinv(self)))
            k = min(PINV_TRACE_DEFLATION, self.n_vertices - count - 2)
            # Its own k pairs, not the leading part of a cached eigenbasis: a larger
            # basis cut at k can split a repeated eigenvalue differently, and the
            # estimate would then depend on what was computed before.
            inverse, leading = self._pinv_leading(k)  # symmetric frame
            rng = np.random.default_rng(0)
            probes = rng.choice([-1.0, 1.0], size=(self.n_vertices, PINV_TRACE_PROBES))
            probes = project_out(leading, probes)
            with one_blas_pool("numpy"):
                rest = np.einsum("ij,ij->", probes, apply_pinv(self, probes))
            return float(np.sum(inverse) + rest / PINV_TRACE_PROBES)

        return self._cached("pinv_trace", compute)

    def _pinv_leading(self, k, *, return_vectors=True):
        """The ``k`` largest eigenpairs of ``L^+``, from a fixed start: block Lanczos,
        or ARPACK if that does not converge in its basis."""
        null = self._null_basis()
        if k < self.n_vertices - null.shape[1]:
            result = solve_lanczos(self, None, 1.0, k, null,
                                   random_state=np.random.RandomState(0))
            if result is not None:
                return result[0], (result[1] if return_vectors else None)
        operator = regularized_operator(self, None, 1.0, None)
        v0 = project_out(null, np.random.default_rng(0).uniform(-1, 1, (self.n_vertices, 1)))
        try:
            with one_blas_pool("scipy"):
                result = eigsh(operator, k=k, which="LA", v0=v0[:, 0],
                               ncv=min(self.n_vertices, max(2 * k + 1, 20)),
                               return_eigenvectors=return_vectors)
        except ArpackNoConvergence as exc:
            raise ConvergenceError(
                f"ARPACK did not converge for {k} Laplacian eigenpairs"
            ) from exc
        if not return_vectors:
            return np.sort(result)[::-1], None
        values, vectors = result
        order = np.argsort(values)[::-1]
        return values[order], project_out(null, vectors[:, order])

    def eigenbasis(self, n_eigenpairs):
        """The leading eigenpairs of the Laplace-Beltrami operator.

        Solves ``W v = lambda A v`` for the ``n_eigenpairs`` smallest
        eigenvalues: the locally constant functions first (eigenvalue 0, one
        per connected component, as :meth:`constant_functions`), then the
        others in increasing order. The vectors are ``A``-orthonormal and the
        entry of largest magnitude of each is positive. This is the LBO basis
        that ``RegularizedPCA`` tends to as ``mu`` grows.

        Dense up to ``1000`` vertices (or for a third of them or more),
        otherwise block Lanczos on the pseudo-inverse through the cached
        sparse factorization, from a fixed start (ARPACK if it does not
        converge). The largest set computed is cached; a smaller request
        returns its leading part (equal to a direct computation to the
        solver's tolerance).

        Parameters
        ----------
        n_eigenpairs : int
            Number of eigenpairs, between 1 and ``n_vertices``.

        Returns
        -------
        eigenvalues : ndarray of shape (n_eigenpairs,)
            Increasing; read-only.
        eigenvectors : ndarray of shape (n_vertices, n_eigenpairs)
            One eigenfunction per column; read-only.

        Examples
        --------
        >>> import numpy as np
        >>> from skrpca import path_laplacian
        >>> values, vectors = path_laplacian(50).eigenbasis(4)
        >>> k = np.arange(4)  # the chain's spectrum is 4 sin(pi k / (2 n))^2
        >>> bool(np.allclose(values, 4 * np.sin(np.pi * k / 100) ** 2))
        True
        >>> bool(np.allclose(vectors.T @ vectors, np.eye(4)))  # unit mass
        True
        """
        k = check_int(n_eigenpairs, "n_eigenpairs", minimum=1, maximum=self.n_vertices)
        with self._lock:
            cached = self._cache.get("eigenbasis")
            if cached is None or cached[0].size < k:
                cached = self._compute_eigenbasis(k)
                for array in cached:
                    array.setflags(write=False)
                self._cache["eigenbasis"] = cached
        return cached[0][:k], cached[1][:, :k]

    def _compute_eigenbasis(self, k):
        count = self.n_connected_components
        constants = self.constant_functions()[:, :k]
        n_rest = k - constants.shape[1]
        values = np.zeros(k)
        vectors = np.empty((self.n_vertices, k))
        vectors[:, :constants.shape[1]] = constants
        if n_rest:
            self._factor()
            dense = prefers_dense(self.n_vertices, k)
            if dense:
                # The largest of the dense L^+, as in _lambda_1.
                n = self.n_vertices
                inverse, rest = scipy.linalg.eigh(dense_pinv(self),
                                                  subset_by_index=[n - n_rest, n - 1])
                inverse, rest = inverse[::-1], rest[:, ::-1]
            else:
                inverse, rest = self._pinv_leading(n_rest)
            with np.errstate(divide="ignore"):
                rest_values = 1.0 / inverse
            if dense and not inverse[-1] * _SPREAD > inverse[0]:  # (or L^+ rounded to <= 0)
                # Through L^+ each eigenvalue is off by about eps times the largest
                # of L^+, 1 / lambda_1: relative to a large one, by eps lambda /
                # lambda_1. From L itself they are off by eps lambda_max instead.
                # Each is taken where it is the closer: from L past the geometric
                # mean of lambda_1 and lambda_max (bounded by L's largest absolute
                # row sum; L's eigenvalues there stand clear of its rounding).
                inv_sqrt = 1.0 / np.sqrt(self._mass)
                L = self._stiffness.toarray() * inv_sqrt[:, None] * inv_sqrt[None, :]
                direct, direct_vectors = scipy.linalg.eigh(
                    0.5 * (L + L.T), subset_by_index=[count, count + n_rest - 1])
                largest = np.abs(L).sum(axis=1).max()
                above = direct > np.sqrt(rest_values[0] * largest)
                rest_values[above] = direct[above]
                rest[:, above] = direct_vectors[:, above]
            values[count:] = rest_values
            vectors[:, count:] = rest / np.sqrt(self._mass)[:, None]
        return values, flip_signs(vectors.T).T

    # --- sharing and pickling -------------------------------------------------
    def __sklearn_clone__(self):
        return self

    def __getstate__(self):
        # The matrices, and what a subclass adds to the instance; never the cache.
        state = {key: value for key, value in self.__dict__.items()
                 if key not in ("_stiffness", "_mass", "_cache", "_lock")}
        state.update(stiffness=self._stiffness, mass=self._mass)
        return state

    def __setstate__(self, state):
        # Not type(self).__init__: a subclass may take other arguments.
        state = dict(state)
        Laplacian.__init__(self, state.pop("stiffness"), state.pop("mass"))
        self.__dict__.update(state)

    def __reduce_ex__(self, protocol):
        if type(self) is not Laplacian:
            return super().__reduce_ex__(protocol)  # a subclass pickles as it says
        # The matrices only; see _restore for what unpickling gives.
        return _restore, (self._stiffness, self._mass)

    def __copy__(self):
        # A new object without the cache (unpickling may give a shared one instead);
        # a subclass, as it pickles.
        if type(self) is not Laplacian:
            return pickle.loads(pickle.dumps(self, protocol=pickle.HIGHEST_PROTOCOL))
        return Laplacian(self._stiffness, self._mass)

    def __deepcopy__(self, memo):
        return self.__copy__()

    def __repr__(self):
        return (
            f"Laplacian(n_vertices={self.n_vertices}, nnz={self._stiffness.nnz}, "
            f"area={self._mass.sum():.6g})"
        )


# A lambda_1 whose quotient v^T W v / v^T v is below this many roundings of W's largest
# diagonal entry is W's rounding, not an eigenvalue (a path graph of 10 million vertices
# has about 220 of them).
_NULL_RTOL = 100.0


# Past this ratio of its largest to its smallest nonzero eigenvalue, a dense eigenbasis
# takes its large eigenvalues from L itself (through L^+ they lose digits as 1e-16 times
# the ratio: 1e-10 here).
_SPREAD = 1e6


# Laplacians unpickled in this process, by a digest of their matrices; in a worker
# process (started by multiprocessing, as joblib's and Dask's are) the last two are
# also kept alive between the tasks of a parallel search.
_RESTORED = weakref.WeakValueDictionary()
_RESTORED_KEPT = collections.deque(maxlen=2)
_RESTORED_LOCK = threading.Lock()

# Every Laplacian with a lock. A process forked while another thread holds one (filling
# a cache) would wait on it forever, that thread not being there: the child gives each
# a new lock, as the logging module does its handlers'. What the thread was computing is
# not in the cache yet, so the child computes it again where it needs it. By id, not
# by hash: a subclass may define __eq__.
_LOCKED = weakref.WeakValueDictionary()


def _new_locks_after_fork():
    global _RESTORED_LOCK
    _RESTORED_LOCK = threading.Lock()
    for laplacian in list(_LOCKED.values()):
        laplacian._lock = threading.RLock()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_new_locks_after_fork)


def _digest(stiffness, mass):
    digest = hashlib.blake2b(digest_size=16)
    digest.update(np.array(stiffness.shape, dtype=np.int64).tobytes())
    for array in (stiffness.indptr, stiffness.indices, stiffness.data, mass):
        digest.update(np.ascontiguousarray(array).view(np.uint8))
    return digest.digest()


def _restore(stiffness, mass):
    """Unpickle a :class:`Laplacian`: the one already unpickled in this process with
    the same matrices, if any, with what it has cached, as clones share one.

    Each task of ``GridSearchCV(..., n_jobs=2)`` gets its estimator pickled; without
    this every task would factor the operator again. Only a worker process keeps
    operators alive past their last reference (the last two); elsewhere one lives
    as long as what holds it.
    """
    key = _digest(stiffness, mass)
    with _RESTORED_LOCK:
        laplacian = _RESTORED.get(key)
        if laplacian is None:
            laplacian = Laplacian(stiffness, mass)
            _RESTORED[key] = laplacian
        if multiprocessing.parent_process() is not None:
            if laplacian in _RESTORED_KEPT:  # the last two operators, each once
                _RESTORED_KEPT.remove(laplacian)
            _RESTORED_KEPT.append(laplacian)
    return laplacian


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
