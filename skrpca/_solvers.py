"""Eigen solvers for the regularized PCA problem.

Everything here works in the symmetric frame ``q = A^(1/2) p``, where the
generalized problem ``A (C + t W^+) A p = sigma A p`` with ``P^T A P = I``
becomes the ordinary symmetric problem

    (G G^T + t L^+) q = sigma q,     Q^T Q = I,

with ``G = A^(1/2) Xc^T / sqrt(n_samples - 1)`` (so ``G G^T = A^(1/2) C
A^(1/2)``), ``L = A^(-1/2) W A^(-1/2)`` and ``L^+`` its Moore-Penrose
pseudo-inverse, which is zero on the null space of ``L`` (spanned by
``A^(1/2)`` times the locally constant functions) and the inverse of ``L`` on
its orthogonal complement.

Every solver returns the leading eigenpairs of that operator compressed to
the orthogonal complement of an optional *forced* subspace (orthonormal
columns ``F``), i.e. of ``Pi (G G^T + t L^+) Pi`` with ``Pi = I - F F^T``,
restricted to ``range(Pi)``. The estimator places the forced functions (the
constants, or the data span at ``mu = 0``) first and these after them.

``L^+`` is applied exactly, never formed densely past small problems: one
vertex per connected component is pinned (its row and column removed), which
leaves a symmetric positive definite matrix that is factored once and cached
on the :class:`~skrpca.Laplacian`. For a right-hand side that is
``A``-orthogonal to the constants, the pinned solution solves the singular
system exactly; projecting it back onto the complement of the constants gives
the pseudo-inverse.
"""

import contextlib
import functools
import threading

import numpy as np
import scipy.linalg
import scipy.sparse as sp
from scipy.sparse.linalg import ArpackNoConvergence, LinearOperator, eigsh, splu

__all__ = [
    "ConvergenceError",
    "DENSE_MAX_VERTICES",
    "apply_pinv",
    "smallest_nonzero_eigenvalue",
    "solve_dense",
    "solve_arpack",
    "solve_krylov",
]

# Past this many vertices the dense solver (O(n^3) time, O(n^2) memory) is
# never chosen by ``solver="auto"``.
DENSE_MAX_VERTICES = 1000


class ConvergenceError(RuntimeError):
    """An iterative eigensolver did not converge to the requested tolerance."""


@functools.lru_cache(maxsize=1)
def _blas_pools():
    """numpy's and scipy's BLAS libraries, when each ships its own (as the wheels do)."""
    try:
        from threadpoolctl import ThreadpoolController
    except ImportError:  # pragma: no cover - a dependency of scikit-learn
        return {}
    pools = {}
    for lib in ThreadpoolController().lib_controllers:
        if lib.user_api != "blas":
            continue
        for owner in ("numpy", "scipy"):
            if f"{owner}.libs" in lib.filepath or f"{owner}/.dylibs" in lib.filepath:
                pools.setdefault(owner, []).append((lib, lib.num_threads))
    return pools if len(pools) == 2 else {}


# Concurrent fits (threads) share one setting: the first to enter sets it, the last
# to leave restores it.
_POOL_LOCK = threading.Lock()
_POOL_STATE = {"depth": 0, "saved": []}


@contextlib.contextmanager
def _one_blas_pool(keep):
    """Run only the BLAS thread pool of ``keep`` ("numpy" or "scipy") multithreaded.

    numpy and scipy wheels each bundle an OpenBLAS with its own thread pool.
    An iteration that alternates between them (ARPACK's Fortran calls
    scipy's; the operator, written with numpy, calls numpy's) leaves the idle
    pool's threads spinning against the busy one's: on two cores that made
    ARPACK three to four times slower. The other pool is held at one thread
    for the duration.
    """
    with _POOL_LOCK:
        if _POOL_STATE["depth"] == 0:
            wanted = [(lib, threads if owner == keep else 1)
                      for owner, libs in _blas_pools().items() for lib, threads in libs]
            _POOL_STATE["saved"] = [(lib, lib.num_threads) for lib, _ in wanted]
            for lib, threads in wanted:
                lib.set_num_threads(threads)
        _POOL_STATE["depth"] += 1
    try:
        yield
    finally:
        with _POOL_LOCK:
            _POOL_STATE["depth"] -= 1
            if _POOL_STATE["depth"] == 0:
                for lib, threads in _POOL_STATE["saved"]:
                    lib.set_num_threads(threads)


# --- the pinned factorization ------------------------------------------------
_NOT_PSD = (
    "stiffness is not positive semidefinite with the locally constant functions as its "
    "only null space (one per connected component): the matrix left after pinning one "
    "vertex per component is not positive definite."
)

class _PinnedFactor:
    """Factorization of ``W`` with one vertex per connected component removed.

    ``solve(B)`` returns ``Z`` with ``W Z = B`` for every column of ``B`` that
    sums to zero on each connected component, and ``Z = 0`` at the pinned
    vertices.
    """

    def __init__(self, laplacian):
        stiffness = laplacian.stiffness
        n_vertices = laplacian.n_vertices
        count, labels = laplacian._components()
        # Pin, in each component, its vertex of largest diagonal entry: the
        # most strongly coupled one, which keeps the reduced matrix well
        # conditioned.
        diagonal = stiffness.diagonal()
        order = np.lexsort((-diagonal, labels))
        first = np.searchsorted(labels[order], np.arange(count))
        pinned = order[first]
        keep = np.ones(n_vertices, dtype=bool)
        keep[pinned] = False
        self.n_vertices = n_vertices
        self.keep = keep
        self.n_free = int(keep.sum())
        reduced = stiffness[keep][:, keep].tocsr()
        self.backend = None
        if self.n_free:
            self._factor(reduced)

    def _factor(self, reduced):
        try:
            from cholespy import CholeskySolverD, MatrixType
        except ImportError:
            CholeskySolverD = None
        if CholeskySolverD is not None:
            coo = reduced.tocoo()
            try:
                self._cholesky = CholeskySolverD(
                    reduced.shape[0],
                    np.ascontiguousarray(coo.row, dtype=np.int32),
                    np.ascontiguousarray(coo.col, dtype=np.int32),
                    np.ascontiguousarray(coo.data, dtype=np.float64),
                    MatrixType.COO,
                )
            except ValueError:
                raise ValueError(_NOT_PSD) from None
            self.backend = "cholmod"
            return
        self._lu = splu(sp.csc_matrix(reduced))
        self.backend = "superlu"

    def solve(self, rhs):
        rhs = np.asarray(rhs, dtype=np.float64)
        out = np.zeros_like(rhs)
        if not self.n_free:
            return out
        reduced_rhs = np.ascontiguousarray(rhs[self.keep])
        if self.backend == "cholmod":
            solution = np.empty_like(reduced_rhs)
            self._cholesky.solve(reduced_rhs, solution)
        else:
            solution = self._lu.solve(reduced_rhs)
        out[self.keep] = solution
        return out


def pinned_factor(laplacian):
    """The cached pinned factorization of ``laplacian``'s stiffness."""
    return laplacian._cached("pinned_factor", lambda: _PinnedFactor(laplacian))


def null_basis(laplacian):
    """Orthonormal basis of the null space of ``L`` in the symmetric frame."""

    def compute():
        return np.sqrt(laplacian.mass)[:, None] * laplacian.constant_functions()

    return laplacian._cached("null_basis", compute)


def _project_out(basis, vectors):
    """``vectors - basis (basis^T vectors)``: remove the span of orthonormal ``basis``."""
    if basis is None or basis.shape[1] == 0:
        return vectors
    return vectors - basis @ (basis.T @ vectors)


def apply_pinv(laplacian, vectors):
    """Apply ``L^+`` (symmetric frame) to the columns of ``vectors`` exactly.

    Parameters
    ----------
    laplacian : Laplacian
    vectors : ndarray of shape (n_vertices,) or (n_vertices, k)

    Returns
    -------
    ndarray of the same shape
    """
    null = null_basis(laplacian)
    sqrt_mass = np.sqrt(laplacian.mass)
    one_dim = vectors.ndim == 1
    y = vectors[:, None] if one_dim else vectors
    y = _project_out(null, y)
    z = pinned_factor(laplacian).solve(sqrt_mass[:, None] * y)
    x = _project_out(null, sqrt_mass[:, None] * z)
    return x[:, 0] if one_dim else x


# --- dense spectrum (small problems) -------------------------------------------
def _dense_spectrum(laplacian):
    """Eigenvalues and the dense pseudo-inverse of ``L``, cached."""

    def compute():
        n_vertices = laplacian.n_vertices
        count = laplacian.n_connected_components
        inv_sqrt = 1.0 / np.sqrt(laplacian.mass)
        L = laplacian.stiffness.toarray() * inv_sqrt[:, None] * inv_sqrt[None, :]
        eigenvalues, eigenvectors = scipy.linalg.eigh(L)
        # The ``count`` smallest eigenvalues belong to the null space, which
        # is known exactly; the rest define the pseudo-inverse. A stiffness
        # that is indefinite, or has more null functions than components, is
        # refused here as the sparse path refuses it at its factorization.
        scale = max(abs(eigenvalues[-1]), np.finfo(float).tiny)
        if (count < n_vertices and eigenvalues[count] <= 1e-12 * scale) or (
            eigenvalues[0] < -1e-10 * scale
        ):
            raise ValueError(_NOT_PSD)
        values = eigenvalues[count:]
        vectors = eigenvectors[:, count:]
        pinv = (vectors / values) @ vectors.T
        null = null_basis(laplacian)
        pinv = _project_out(null, _project_out(null, pinv).T)
        pinv = 0.5 * (pinv + pinv.T)
        lambda_1 = float(values[0]) if count < n_vertices else None
        return lambda_1, pinv

    return laplacian._cached("dense_spectrum", compute)


def smallest_nonzero_eigenvalue(laplacian, *, dense=None):
    """Smallest nonzero eigenvalue of ``W v = lambda A v``, or None if W = 0.

    Cached on the Laplacian. ``dense`` forces (True) or forbids (False) the
    dense computation; by default it is used up to ``DENSE_MAX_VERTICES``.
    """
    if dense is None:
        dense = laplacian.n_vertices <= DENSE_MAX_VERTICES
    if laplacian.n_connected_components == laplacian.n_vertices:
        return None
    if dense or "dense_spectrum" in laplacian._cache:
        return _dense_spectrum(laplacian)[0]

    def compute():
        n_vertices = laplacian.n_vertices
        null = null_basis(laplacian)
        op = LinearOperator(
            (n_vertices, n_vertices),
            matvec=lambda v: apply_pinv(laplacian, v),
            matmat=lambda v: apply_pinv(laplacian, v),
            dtype=np.float64,
        )
        rng = np.random.default_rng(0)
        v0 = _project_out(null, rng.uniform(-1, 1, n_vertices)[:, None])[:, 0]
        try:
            with _one_blas_pool("scipy"):
                value = eigsh(op, k=1, which="LA", v0=v0, return_eigenvectors=False)[0]
        except ArpackNoConvergence as exc:
            raise ConvergenceError(
                "the smallest nonzero Laplacian eigenvalue did not converge"
            ) from exc
        return float(1.0 / value)

    return laplacian._cached("lambda_1", compute)


# --- solvers ---------------------------------------------------------------------
def max_components(laplacian, forced, solver):
    """The most eigenpairs ``solver`` can return on the complement of ``forced``."""
    dimension = laplacian.n_vertices - (0 if forced is None else forced.shape[1])
    return dimension if solver == "dense" else dimension - 1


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
    matrix = np.zeros((n_vertices, n_vertices))
    if t > 0:
        matrix += t * _dense_spectrum(laplacian)[1]
    if G is not None:
        matrix += G @ G.T
    n_forced = 0 if forced is None else forced.shape[1]
    if n_forced:
        full, _ = scipy.linalg.qr(forced, mode="full")
        basis = full[:, n_forced:]
        matrix = basis.T @ matrix @ basis
    size = matrix.shape[0]
    values, vectors = scipy.linalg.eigh(
        matrix, subset_by_index=[size - n_components, size - 1]
    )
    if n_forced:
        vectors = basis @ vectors
    return _descending(values, vectors)


def solve_arpack(laplacian, G, t, n_components, forced=None, *, tol=0.0, v0=None):
    """Leading eigenpairs by implicitly restarted Lanczos (ARPACK).

    The operator ``v -> Pi (G (G^T v) + t L^+ v)`` is applied matrix-free:
    one solve with the cached pinned factorization and two thin products
    per iteration. Same parameters and returns as :func:`solve_dense`, plus
    the ARPACK tolerance ``tol`` (0 means machine precision) and start
    vector ``v0``.

    Raises
    ------
    ConvergenceError
        If ARPACK does not converge.
    """
    n_vertices = laplacian.n_vertices
    n_forced = 0 if forced is None else forced.shape[1]
    if n_components >= n_vertices - n_forced:
        raise ValueError(
            f"solver='arpack' needs n_components < {n_vertices - n_forced} (the dimension of "
            f"the problem), got {n_components}; use solver='dense'."
        )
    if t > 0:
        pinned_factor(laplacian)  # factor before the iteration starts

    def apply(v):
        v = _project_out(forced, v)
        out = t * apply_pinv(laplacian, v) if t > 0 else np.zeros_like(v)
        if G is not None:
            out += G @ (G.T @ v)
        return _project_out(forced, out)

    op = LinearOperator(
        (n_vertices, n_vertices),
        matvec=lambda v: apply(v.reshape(-1, 1))[:, 0],
        matmat=apply,
        dtype=np.float64,
    )
    if v0 is not None:
        v0 = _project_out(forced, v0[:, None])[:, 0]
    ncv = min(n_vertices - n_forced, max(2 * n_components + 1, 20))
    try:
        with _one_blas_pool("scipy"):
            values, vectors = eigsh(op, k=n_components, which="LA", v0=v0, tol=tol, ncv=ncv)
    except ArpackNoConvergence as exc:
        raise ConvergenceError(
            f"ARPACK did not converge for {n_components} eigenpairs "
            f"({len(exc.eigenvalues)} converged); raise tol or use solver='dense'."
        ) from exc
    vectors = _project_out(forced, vectors)
    return _descending(values, vectors)


# --- the block Krylov space of the data, shared by every mu and every fold ----------
class _OutOfReach(Exception):
    """The data miss a connected component whose eigenpairs may be among those wanted."""


def _reaches_every_component(laplacian, start):
    """Whether the columns of ``start`` have weight on every component that ``L^+`` acts on.

    ``L^+`` is block diagonal over the connected components, so the Krylov space
    of data that vanish on one (a part that never moves, once centered) never
    reaches it, and its eigenpairs, those of ``t L^+`` there, are not in the space.
    """
    count, labels = laplacian._components()
    if count == 1:
        return True
    weight = np.bincount(labels, weights=np.einsum("ij,ij->i", start, start), minlength=count)
    size = np.bincount(labels, minlength=count)
    return bool(np.all((weight > 1e-16 * start.shape[1]) | (size < 2)))


class DataKrylov:
    """Block Krylov basis ``span{S, L^+ S, (L^+)^2 S, ...}`` of a data span ``S``.

    For ``M(t) = Pi (G G^T + t L^+) Pi`` with ``span G`` inside ``span S``,
    ``G G^T`` maps into ``span S`` and, by induction, the block Krylov space
    of ``M(t)`` started from ``G`` lies in that of ``L^+`` started from ``S``,
    with as many steps, for every ``t`` and every such ``G``. So one basis
    ``B`` (with ``L^+ B`` and ``B^T L^+ B`` kept) serves every ``mu`` on every
    data set inside ``S``: the folds of a cross-validation, when ``S`` spans
    the rows of all of them, and the refit on their union. The Rayleigh-Ritz
    pairs for given ``G`` and ``t`` cost a small dense eigenproblem; every
    product with ``M(t)`` is formed exactly from ``B``, ``L^+ B`` and ``G``,
    so the residuals checked are the true ones.

    ``forced`` must be None or the null basis (the constants), to which
    ``L^+`` maps orthogonally anyway.
    """

    def __init__(self, laplacian, span, forced, capacity):
        self.laplacian = laplacian
        self.forced = forced
        n_vertices = laplacian.n_vertices
        self.capacity = min(capacity, n_vertices - (0 if forced is None else forced.shape[1]))
        self.B = np.empty((n_vertices, self.capacity), order="F")
        self.LB = np.empty((n_vertices, self.capacity), order="F")
        self.size = 0
        self.last = 0  # width of the last block
        self.exhausted = False
        self.HL = np.zeros((0, 0))
        self.lock = threading.Lock()  # one thread grows or reads the basis at a time
        self._append(span)
        self.n_start = self.size
        self.reaches_all = _reaches_every_component(laplacian, self.B[:, :self.n_start])

    def serves(self, G, forced, capacity):
        """Whether this basis is for ``forced``, holds ``capacity`` vectors and spans ``G``."""
        if forced is not self.forced:
            return False
        n_forced = 0 if forced is None else forced.shape[1]
        if self.capacity < min(capacity, self.laplacian.n_vertices - n_forced):
            return False
        return _spans(self.B[:, :self.n_start], _project_out(self.forced, G))

    def _append(self, W):
        p, last = self.size, self.last
        basis = self.B[:, :p]
        scale = max(np.linalg.norm(W, axis=0).max(initial=0.0), 1e-300)
        # W = L^+ (last block) is, in exact arithmetic, orthogonal to every block but
        # the last two (the three-term recurrence): remove those first, then
        # reorthogonalize once against the whole basis.
        recent = self.B[:, max(0, p - 2 * last):p]
        W = W - recent @ (recent.T @ W)
        W = _project_out(self.forced, W - basis @ (basis.T @ W))
        # Pivoted, so that the columns kept span W whatever the order of its dependent ones.
        Q, R, _ = scipy.linalg.qr(W, mode="economic", pivoting=True)
        Q = Q[:, np.abs(np.diag(R)) > 1e-10 * scale]
        width = min(Q.shape[1], self.capacity - p)
        if width == 0:
            self.exhausted = True
            return
        Q = Q[:, :width]
        LQ = apply_pinv(self.laplacian, Q)  # orthogonal to the constants, hence to forced
        # B^T L^+ Q = (L^+ B)^T Q is block tridiagonal: only the last block couples.
        cross = np.zeros((p, width))
        cross[p - last:] = self.LB[:, p - last:p].T @ Q
        corner = Q.T @ LQ
        self.HL = np.block([[self.HL, cross], [cross.T, 0.5 * (corner + corner.T)]])
        self.B[:, p:p + width] = Q
        self.LB[:, p:p + width] = LQ
        self.size, self.last = p + width, width

    def extend(self, steps):
        for _ in range(steps):
            if self.exhausted:
                return
            self._append(self.LB[:, self.size - self.last:self.size].copy())

    def solve(self, G, t, n_components, tol):
        """Ritz pairs of ``M(t)`` for data ``G`` in the basis (None if not converged)."""
        p = self.size
        if p < n_components + 1:
            return None
        G = _project_out(self.forced, G)
        B, LB = self.B[:, :p], self.LB[:, :p]
        GB = G.T @ B
        H = t * self.HL + GB.T @ GB
        H = 0.5 * (H + H.T)
        theta, Y = scipy.linalg.eigh(H, subset_by_index=[p - n_components, p - 1])
        theta, Y = theta[::-1], Y[:, ::-1]
        if not self.reaches_all and t > 0:
            # A connected component the data do not reach is invisible to the space;
            # the eigenvalues of M(t) there are at most t / lambda_1.
            lambda_1 = smallest_nonzero_eigenvalue(self.laplacian, dense=False)
            if lambda_1 is not None and theta[-1] < t / lambda_1:
                raise _OutOfReach
        top = max(abs(theta[0]), np.finfo(float).tiny)
        bound = tol * np.abs(theta) + 1e-13 * top

        def residual_norms(columns):
            Yc = Y[:, columns]
            X = B @ Yc
            R = t * (LB @ Yc) + G @ (GB @ Yc) - X * theta[columns]
            return X, np.linalg.norm(R, axis=0)

        # The trailing pairs converge last: check them before all of them.
        tail = slice(max(0, n_components - 8), n_components)
        if np.any(residual_norms(tail)[1] > bound[tail]):
            return None
        X, norms = residual_norms(slice(0, n_components))
        if np.all(norms <= bound):
            return theta, X
        return None


# The data Krylov basis keeps B and L^+ B: at most this many bytes each time.
KRYLOV_MAX_BYTES = 256 << 20
# "auto" tries the basis only if it can take this many block steps of the data's
# width: the 19k-vertex horse's 24 samples took 23 for 100 pairs, and the 8k-vertex
# one's 105 samples did not converge in the 5 or 6 that fit in 600 vectors.
KRYLOV_MIN_STEPS = 12


def _krylov_capacity(laplacian, n_components):
    """The most vectors a data Krylov basis may hold for ``n_components`` pairs."""
    return min(laplacian.n_vertices - 1, max(6 * n_components, 600))


def _span(G, rtol=1e-10):
    """Orthonormal basis of the column span of ``G`` (numerically nonzero part)."""
    U, singular, _ = np.linalg.svd(G, full_matrices=False)
    if singular.size == 0 or singular[0] == 0:
        return U[:, :0]
    return U[:, singular > rtol * singular[0]]


# A data set counts as inside a span when its part outside is at most this fraction
# of it: the rows of one fold lie in the span of a union of folds to 1e-15 (measured
# on both horses), and a part as large as 1e-10 would keep the residuals of the
# basis built on that span from ever meeting their 1e-10 test.
SPAN_RTOL = 1e-13


def _spans(basis, G, rtol=SPAN_RTOL):
    """Whether the orthonormal columns ``basis`` span ``G`` (to ``rtol`` relative)."""
    if basis.shape[0] != G.shape[0]:
        return False
    rest = G - basis @ (basis.T @ G)
    return np.linalg.norm(rest) <= rtol * max(np.linalg.norm(G), np.finfo(float).tiny)


def _union_span(span, G):
    """Orthonormal basis of ``span + span G``, or of ``span G`` alone past twice its rank.

    The folds of a cross-validation share most of their rows, so the union of
    their spans is little wider than one; data sets that share nothing would
    widen it without end, and start over instead.
    """
    if span is not None and _spans(span, G):
        return span
    own = _span(G)
    if span is None or span.shape[0] != G.shape[0]:
        return own
    rest = own - span @ (span.T @ own)
    rest -= span @ (span.T @ rest)  # once more, for orthogonality to rounding
    # ``own`` is orthonormal, so the singular values of ``rest`` are the sines of the
    # angles between the spans: keep the directions numerically outside ``span``.
    U, sines, _ = np.linalg.svd(rest, full_matrices=False)
    union = np.hstack([span, U[:, sines > SPAN_RTOL]])
    return own if union.shape[1] > 2 * max(own.shape[1], 1) else union


def _krylov_fits(laplacian, G, n_components):
    """Whether a basis for ``n_components`` pairs fits in ``KRYLOV_MAX_BYTES``
    with room for ``KRYLOV_MIN_STEPS`` blocks as wide as ``G``."""
    capacity = _krylov_capacity(laplacian, n_components)
    return (2 * 8 * capacity * laplacian.n_vertices <= KRYLOV_MAX_BYTES
            and KRYLOV_MIN_STEPS * G.shape[1] <= capacity)


def record_sparse_solve(laplacian, G, n_components):
    """Record a sparse solve with data ``G`` on ``laplacian`` (read by :func:`krylov_pays`).

    Counts the solve and, if a data Krylov basis for it would fit, adds
    ``span G`` to the data span kept there, from which :func:`solve_krylov`
    builds its basis.
    """
    with laplacian._lock:
        cache = laplacian._cache
        cache["sparse_solves"] = cache.get("sparse_solves", 0) + 1
        if _krylov_fits(laplacian, G, n_components):
            cache["data_span"] = _union_span(cache.get("data_span"), G)


def krylov_pays(laplacian, G, n_components, forced):
    """Whether ``solver="auto"`` should try :func:`solve_krylov` for this solve.

    The basis costs about two ARPACK solves to build and then serves every
    ``mu`` on every data set in its span for a small dense eigenproblem each:
    worth it when the cached basis spans ``G``, or from the second sparse
    solve on the Laplacian (a grid search, a refit), when it fits in
    ``KRYLOV_MAX_BYTES`` with room for ``KRYLOV_MIN_STEPS`` blocks as wide
    as ``G``, and unless it already failed to converge on this Laplacian.
    """
    if forced is not None and forced is not null_basis(laplacian):
        return False
    if not _krylov_fits(laplacian, G, n_components):
        return False
    with laplacian._lock:
        cache = laplacian._cache
        basis = cache.get("data_krylov")
        capacity = _krylov_capacity(laplacian, n_components)
        if basis is not None and basis.serves(G, forced, capacity):
            return True
        if cache.get("krylov_failed", False):
            return False
        return cache.get("sparse_solves", 0) >= 1


def solve_krylov(laplacian, G, t, n_components, forced=None, *, tol=0.0):
    """Leading eigenpairs from the data's block Krylov space, cached on the Laplacian.

    Uses the :class:`DataKrylov` basis cached on the Laplacian if it spans
    ``G``; otherwise builds one from the data span recorded there by
    :func:`record_sparse_solve` (the union of the data seen), or from ``span
    G`` if that does not contain ``G`` or is too wide. Grows the basis until
    the Ritz pairs of ``M(t)`` meet ``||M q - sigma q|| <= tol * sigma``
    (``tol=0`` means ``1e-10``): each is then an eigenpair of ``M(t)`` to
    that relative accuracy. Returns None, for the caller to use ARPACK, if
    that has not happened within ``max(6 n_components, 600)`` basis vectors,
    if ``G`` is zero, or if the data miss a connected component on which
    ``M(t)`` may have eigenvalues above those found (see
    :func:`_reaches_every_component`).
    """
    if forced is not None and forced is not null_basis(laplacian):
        raise ValueError("solve_krylov takes forced=None or the null basis of the Laplacian.")
    tol = 1e-10 if tol == 0 else tol
    capacity = _krylov_capacity(laplacian, n_components)
    with laplacian._lock:
        cache = laplacian._cache
        basis = cache.get("data_krylov")
        if basis is None or not basis.serves(G, forced, capacity):
            span = cache.get("data_span")
            if (span is None or not _spans(span, G)
                    or KRYLOV_MIN_STEPS * span.shape[1] > capacity):
                span = _span(G)
            with _one_blas_pool("numpy"):
                basis = DataKrylov(laplacian, span, forced, capacity)
            if basis.n_start == 0:
                return None  # no data (off the constants): nothing to build on
            cache["data_krylov"] = basis
    with basis.lock, _one_blas_pool("numpy"):
        # Block Lanczos needs a basis of a few times n_components; check from 3x on.
        width = max(basis.last, 1)
        basis.extend(max(0, int(np.ceil((3 * n_components - basis.size) / width))))
        step = max(1, int(np.ceil(n_components / width / 3)))
        while True:
            try:
                result = basis.solve(G, t, n_components, tol)
            except _OutOfReach:
                return None
            if result is not None:
                return result
            if basis.exhausted or basis.size >= basis.capacity:
                # Data with (numerically) no component along some wanted
                # eigenfunctions, such as very smooth data, leave the space short of
                # them; "auto" stops trying on this Laplacian.
                with laplacian._lock:
                    cache["krylov_failed"] = True
                    if cache.get("data_krylov") is basis:
                        del cache["data_krylov"]
                return None
            basis.extend(step)
