"""Operator pieces of the regularized PCA problem, in the symmetric frame.

The generalized problem ``A (C + t W^+) A p = sigma A p`` with ``P^T A P = I``
becomes, for ``q = A^(1/2) p``, the ordinary symmetric problem

    (G G^T + t L^+) q = sigma q,     Q^T Q = I,

with ``G = A^(1/2) Xc^T / sqrt(n_samples - 1)`` (so ``G G^T = A^(1/2) C
A^(1/2)``), ``L = A^(-1/2) W A^(-1/2)`` and ``L^+`` its Moore-Penrose
pseudo-inverse: zero on the null space of ``L`` (``A^(1/2)`` times the
locally constant functions) and the inverse of ``L`` on its orthogonal
complement.

``L^+`` is applied exactly and never formed densely past small problems: one
vertex per connected component is pinned (its row and column removed), which
leaves a symmetric positive definite matrix, factored once by CHOLMOD. For a
right-hand side that is ``A``-orthogonal to the constants, the pinned
solution solves the singular system; projecting it back onto the complement
of the constants gives the pseudo-inverse.

Nothing here keeps state beyond what it is built from.
"""

import contextlib
import functools
import numbers
import os
import threading

import numpy as np
from scipy.sparse.linalg import LinearOperator

__all__ = [
    "ConvergenceError",
    "DENSE_MAX_VERTICES",
    "PinnedFactor",
    "apply_pinv",
    "apply_pinv_into",
    "dense_pinv",
    "flip_signs",
    "in_sized_pools",
    "one_blas_pool",
    "prefers_dense",
    "project_out",
    "regularized_operator",
    "remove_span",
    "set_num_threads",
]

# Up to this many vertices dense linear algebra (O(n^3) time, O(n^2) memory) is
# used where a problem's shape allows it.
DENSE_MAX_VERTICES = 1000


def prefers_dense(n_vertices, n_components):
    """Whether dense linear algebra is the way to ``n_components`` pairs of this size."""
    return n_vertices <= DENSE_MAX_VERTICES or 3 * n_components >= n_vertices


class ConvergenceError(RuntimeError):
    """An iterative eigensolver did not converge to the requested tolerance."""


NOT_PSD = (
    "stiffness is not positive semidefinite with the locally constant functions as its "
    "only null space (one per connected component): the matrix left after pinning one "
    "vertex per component is not positive definite."
)


class PinnedFactor:
    """Cholesky factorization of ``W`` with one vertex per connected component pinned.

    The row and column of each pinned vertex are replaced by those of the
    identity, which leaves a positive definite matrix. ``solve(B)`` returns
    ``Z`` with ``W Z = B`` for every column of ``B`` that sums to zero on each
    connected component, and ``Z = 0`` at the pinned vertices.

    Parameters
    ----------
    stiffness : scipy.sparse.csr_matrix of shape (n_vertices, n_vertices)
    labels : ndarray of shape (n_vertices,)
        Connected component of each vertex, numbered from 0.
    """

    def __init__(self, stiffness, labels):
        from cholespy import CholeskySolverD, MatrixType

        n_vertices = stiffness.shape[0]
        count = int(labels.max()) + 1 if n_vertices else 0
        # Pin, in each component, its vertex of largest diagonal entry: the most
        # strongly coupled one, which keeps the reduced matrix well conditioned.
        diagonal = stiffness.diagonal()
        order = np.lexsort((-diagonal, labels))
        pinned = order[np.searchsorted(labels[order], np.arange(count))]
        keep = np.ones(n_vertices, dtype=bool)
        keep[pinned] = False
        self.pinned = pinned
        self._solver = None
        if keep.any():
            # The pinned rows and columns become those of the identity: the same
            # factor as the reduced matrix's, and a solve needs no gather or scatter.
            coo = stiffness.tocoo()
            inside = keep[coo.row] & keep[coo.col]
            row = np.concatenate([coo.row[inside], pinned])
            col = np.concatenate([coo.col[inside], pinned])
            data = np.concatenate([coo.data[inside], np.ones(len(pinned))])
            try:
                with one_blas_pool("numpy"):  # CHOLMOD's OpenMP pool at one thread
                    self._solver = CholeskySolverD(
                        n_vertices,
                        np.ascontiguousarray(row, dtype=np.int32),
                        np.ascontiguousarray(col, dtype=np.int32),
                        np.ascontiguousarray(data, dtype=np.float64),
                        MatrixType.COO,
                    )
            except ValueError:
                raise ValueError(NOT_PSD) from None
        # CHOLMOD's factor is not visible to Python; count the matrix twice.
        self.nbytes = 2 * 12 * (stiffness.nnz + n_vertices) + pinned.nbytes

    def solve_into(self, rhs, out):
        """:meth:`solve` of the C-contiguous float64 ``rhs`` (changed) into ``out``."""
        if self._solver is None:
            out.fill(0.0)
            return out
        rhs[self.pinned] = 0.0
        self._solver.solve(rhs, out)
        return out

    def solve(self, rhs):
        """``W^+``-type solve of the columns of ``rhs`` (see the class docstring)."""
        rhs = np.array(rhs, dtype=np.float64, order="C")  # a copy: the solve changes it
        return self.solve_into(rhs, np.empty_like(rhs))


def inner(basis, vectors):
    """``basis^T vectors`` for two tall arrays (one row per vertex).

    Computed as ``(vectors^T basis)^T`` where ``basis`` has more columns:
    OpenBLAS runs that form 1.3 to 1.5 times as fast (at 19,248 rows, one
    thread: 20 ms against 26 ms for 588 x 28 columns, 8.9 ms against 13 ms for
    588 x 4), and the same where the widths are equal.
    """
    if vectors.ndim == 2 and basis.shape[1] > vectors.shape[1]:
        return (vectors.T @ basis).T
    return basis.T @ vectors


def project_out(basis, vectors):
    """``vectors - basis (basis^T vectors)``: remove the span of orthonormal ``basis``."""
    if basis is None or basis.shape[1] == 0:
        return vectors
    return vectors - basis @ inner(basis, vectors)


def remove_span(basis, vectors, scratch):
    """``vectors -= basis (basis^T vectors)`` in place; returns ``basis^T vectors``.

    The in-place form of :func:`project_out`, for loops that reuse their
    buffers: ``scratch``, shaped like ``vectors``, takes the product.
    """
    coefficients = inner(basis, vectors)
    if basis.shape[1] == 1 and scratch.ndim == 2 and scratch.flags.f_contiguous:
        # An outer product: numpy's broadcast runs down whole columns here, where
        # matmul's rank-one path took ten times as long (13 us against 145 us for
        # 4 columns at 10k vertices).
        np.multiply(basis, coefficients, out=scratch)
    else:
        np.matmul(basis, coefficients, out=scratch)
    vectors -= scratch
    return coefficients


def apply_pinv(laplacian, vectors, *, orthogonal=False):
    """Apply ``L^+`` (symmetric frame) to the columns of ``vectors`` exactly.

    Parameters
    ----------
    laplacian : Laplacian
    vectors : ndarray of shape (n_vertices,) or (n_vertices, k)
    orthogonal : bool, default=False
        The columns are already orthogonal to the null space (skips one
        projection).

    Returns
    -------
    ndarray of the same shape
    """
    one_dim = vectors.ndim == 1
    y = vectors[:, None] if one_dim else vectors
    rhs, scratch, out = (np.empty(y.shape) for _ in range(3))
    apply_pinv_into(laplacian, y, out, rhs, scratch, orthogonal=orthogonal)
    return out[:, 0] if one_dim else out


def apply_pinv_into(laplacian, vectors, out, rhs, scratch, *, orthogonal=False):
    """:func:`apply_pinv` of the 2-D ``vectors`` into ``out``, through the buffers
    ``rhs`` and ``scratch``; all three C-contiguous float64 arrays shaped like
    ``vectors``, which a loop can reuse from call to call."""
    null = laplacian._null_basis()
    sqrt_mass = np.sqrt(laplacian.mass)[:, None]
    np.copyto(rhs, vectors)
    if not orthogonal:
        remove_span(null, rhs, scratch)
    rhs *= sqrt_mass
    laplacian._factor().solve_into(rhs, out)
    out *= sqrt_mass
    remove_span(null, out, scratch)
    return out


def dense_pinv(laplacian):
    """``L^+`` as a dense symmetric matrix, from ``n_vertices`` solves (small problems)."""
    pinv = apply_pinv(laplacian, np.eye(laplacian.n_vertices))
    return 0.5 * (pinv + pinv.T)


def regularized_operator(laplacian, G, t, forced=None):
    """``Pi (G G^T + t L^+) Pi`` as a :class:`~scipy.sparse.linalg.LinearOperator`.

    ``Pi = I - F F^T`` removes the span of the orthonormal columns ``forced``;
    ``G`` may be None (no data) and ``t`` zero (no prior).
    """
    n_vertices = laplacian.n_vertices

    def apply(v):
        v = project_out(forced, v)
        out = t * apply_pinv(laplacian, v) if t > 0 else np.zeros_like(v)
        if G is not None:
            out += G @ (G.T @ v)
        return project_out(forced, out)

    return LinearOperator(
        (n_vertices, n_vertices),
        matvec=lambda v: apply(v.reshape(-1, 1))[:, 0],
        matmat=apply,
        dtype=np.float64,
    )


# --- BLAS thread pools ------------------------------------------------------------
@functools.lru_cache(maxsize=1)
def _blas_pools():
    """numpy's and scipy's BLAS libraries, when each ships its own (as the wheels do),
    and the OpenMP libraries."""
    try:
        from threadpoolctl import ThreadpoolController
    except ImportError:  # pragma: no cover - a dependency of scikit-learn
        return {}
    import cholespy  # noqa: F401 - loads its OpenMP library, to be found below

    pools = {}
    for lib in ThreadpoolController().lib_controllers:
        if lib.user_api == "openmp":
            pools.setdefault("openmp", []).append((lib, lib.num_threads))
            continue
        if lib.user_api != "blas":
            continue
        for owner in ("numpy", "scipy"):
            if f"{owner}.libs" in lib.filepath or f"{owner}/.dylibs" in lib.filepath:
                pools.setdefault(owner, []).append((lib, lib.num_threads))
    if not ("numpy" in pools and "scipy" in pools):
        pools.pop("numpy", None)
        pools.pop("scipy", None)
    return pools


# OpenBLAS's pool is the process's: concurrent fits (threads) share one setting, the
# first to enter sets it, the last to leave restores it. "threads" is what
# set_num_threads chose. OpenMP's setting is each thread's own (its solves run in the
# thread that calls them): each thread sets and restores its own, in _THREAD.
_POOL_LOCK = threading.Lock()
_POOL_STATE = {"depth": 0, "saved": [], "threads": 1}
_THREAD = threading.local()


def _set_shared(lib, threads):
    """Set the process-wide pool of ``lib`` from any thread.

    threadpoolctl lets only one thread at a time set an OpenBLAS pool (the
    first to set it, while it lives) and ignores the others: the thread
    that restores the sizes is often not the one that set them. The claim
    is dropped before and after, which leaves none behind.
    """
    clear = getattr(type(lib), "clear_controlling_thread", None)
    if clear is not None:
        clear(force=True)
    lib.set_num_threads(threads)
    if clear is not None:
        clear(force=True)


def _restore_after_fork():
    # The forking thread alone goes on in the child: the depth is its own. Where it was
    # in no fit, the sizes from before another thread's fit are what the child's next
    # fit restores (not restored here: threadpoolctl's lock may be held by a thread of
    # the parent, which the child does not have).
    global _POOL_LOCK
    _POOL_LOCK = threading.Lock()
    _POOL_STATE["depth"] = getattr(_THREAD, "depth", 0)
    if _POOL_STATE["depth"] == 0 and _POOL_STATE["saved"]:
        _POOL_STATE["inherited"], _POOL_STATE["saved"] = _POOL_STATE["saved"], []


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_restore_after_fork)


def set_num_threads(n_threads):
    """Set how many threads skrpca's linear algebra runs on; return the previous setting.

    During a fit or a search (and the factorization), skrpca sizes the pools
    of the BLAS libraries numpy and scipy bundle, and of OpenMP, with
    `threadpoolctl <https://github.com/joblib/threadpoolctl>`_: one pool
    works at a time and the others are held at one thread, and the working
    pool gets ``n_threads``. The pools go back to their own sizes after each
    call, so code outside skrpca is not affected.

    The default, 1, is as fast as the libraries' own sizes on two quiet
    cores and much faster beside busy processes: the products skrpca calls
    are small or bound by memory, and idle OpenBLAS threads spin, so that
    beside other busy processes a pool of several threads is much slower
    than one (see the user guide).

    Parameters
    ----------
    n_threads : int or None
        Threads of the working pool: a positive int; ``-1`` for one per
        processor (``os.cpu_count()``); ``None`` to leave its size to the
        library (for OpenBLAS, ``OPENBLAS_NUM_THREADS`` or one per
        processor).

    Returns
    -------
    previous : int or None
        The setting before the call, to restore it.

    Examples
    --------
    >>> import skrpca
    >>> previous = skrpca.set_num_threads(2)
    >>> previous
    1
    >>> skrpca.set_num_threads(previous)
    2
    """
    if n_threads is not None and (
            isinstance(n_threads, bool) or not isinstance(n_threads, numbers.Integral)
            or not (n_threads == -1 or n_threads >= 1)):
        raise ValueError(
            f"n_threads must be a positive int, -1 (one per processor) or None (the "
            f"libraries' own sizes), got {n_threads!r}.")
    with _POOL_LOCK:
        previous = _POOL_STATE["threads"]
        _POOL_STATE["threads"] = None if n_threads is None else int(n_threads)
    return previous


def _working_threads(own):
    """Threads of the working pool, whose own size is ``own``."""
    threads = _POOL_STATE["threads"]
    if threads is None:
        return own
    if threads == -1:
        return os.cpu_count() or 1
    return threads


@contextlib.contextmanager
def one_blas_pool(keep):
    """Run only the BLAS thread pool of ``keep`` ("numpy" or "scipy") multithreaded.

    numpy and scipy wheels each bundle an OpenBLAS with its own thread pool.
    An iteration that alternates between them (ARPACK's Fortran calls
    scipy's; the operator, written with numpy, calls numpy's) leaves the idle
    pool's threads spinning against the busy one's: on two cores that made
    ARPACK three to four times slower. The other pool is held at one thread
    for the duration, and so are the OpenMP pools: cholespy's CHOLMOD loads
    one whose threads spin after each solve, while its solves and
    factorizations run no faster with them (block Lanczos on 1,271 vertices
    took 1.96 s with them spinning, 0.03 s without). The kept pool runs on
    the threads :func:`set_num_threads` chose (one by default).
    """
    pools = _blas_pools()
    depth = getattr(_THREAD, "depth", 0)
    if depth == 0:
        _THREAD.openmp = [(lib, lib.num_threads) for lib, _ in pools.get("openmp", [])]
        for lib, _ in _THREAD.openmp:
            lib.set_num_threads(1)
    _THREAD.depth = depth + 1
    with _POOL_LOCK:
        if _POOL_STATE["depth"] == 0:
            wanted = [(lib, _working_threads(threads) if owner == keep else 1)
                      for owner, libs in pools.items() if owner != "openmp"
                      for lib, threads in libs]
            _POOL_STATE["saved"] = _POOL_STATE.pop("inherited", None) or [
                (lib, lib.num_threads) for lib, _ in wanted]
            for lib, threads in wanted:
                _set_shared(lib, threads)
        _POOL_STATE["depth"] += 1
    try:
        yield
    finally:
        with _POOL_LOCK:
            _POOL_STATE["depth"] -= 1
            if _POOL_STATE["depth"] == 0:
                for lib, threads in _POOL_STATE["saved"]:
                    _set_shared(lib, threads)
                _POOL_STATE["saved"] = []
        _THREAD.depth -= 1
        if _THREAD.depth == 0:
            for lib, threads in _THREAD.openmp:
                lib.set_num_threads(threads)


def in_sized_pools(method):
    """Run an estimator's ``method`` in :func:`one_blas_pool`: scipy's pool for
    ``solver="arpack"`` (its iteration), numpy's otherwise."""

    @functools.wraps(method)
    def sized(self, *args, **kwargs):
        with one_blas_pool("scipy" if getattr(self, "solver", None) == "arpack" else "numpy"):
            return method(self, *args, **kwargs)

    return sized


# Entries within this fraction of a row's largest magnitude count as tied for it.
SIGN_TIE_RTOL = 1e-6


def power_of_two(largest):
    """The ``k`` that brings ``2**k * largest`` (``max |X|``) into ``[0.5, 1)`` (0 for
    0).

    Multiplying by a power of two is exact, so a fit in these units gives the
    same basis bit for bit, and products of entries neither underflow nor
    overflow.
    """
    return -int(np.frexp(largest)[1]) if largest > 0 else 0


def flip_signs(rows):
    """Flip each row of ``rows`` (in place) so that its leading entry is positive.

    The leading entry is the first, in index order, of the entries whose
    magnitude is within ``SIGN_TIE_RTOL`` of the row's largest: the rule
    does not depend on rounding where entries tie in magnitude, as the
    mirror-image entries of an antisymmetric mode do.
    """
    if rows.size == 0:
        return rows
    magnitude = np.abs(rows)
    largest = magnitude.max(axis=1, keepdims=True)
    leading = np.argmax(magnitude >= (1 - SIGN_TIE_RTOL) * largest, axis=1)
    signs = np.sign(rows[np.arange(rows.shape[0]), leading])
    signs[signs == 0] = 1.0
    rows *= signs[:, None]
    return rows
