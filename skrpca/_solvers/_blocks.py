"""Block linear algebra shared by the two Krylov solvers (:mod:`.lanczos` and
:mod:`.krylov`): the operator applied to a block into reused buffers,
orthogonalization against a basis, Cholesky QR, the leading eigenpairs of a
dense symmetric matrix, the acceptance rule of a Ritz pair's residual bound,
and the probe for pairs a Krylov space missed.
"""

import numpy as np
import scipy.linalg
from scipy.linalg import lapack

from .._operators import (
    apply_pinv_into,
    inner,
    one_blas_pool,
    power_of_two,
    project_out,
    remove_span,
)


# The block width of "lanczos": a CHOLMOD solve with 4 right-hand sides costs about 0.4
# of 4 single solves, and for 100 pairs the Krylov space of 4-column blocks needs about
# as many vectors as ARPACK needs applications. 3-, 6- and 8-column blocks were slower
# at 40k and 164k vertices (benchmarks/solver.py --stages). Below 25 pairs one vector
# at a time is as fast, and faster for one pair.
LANCZOS_BLOCK = 4


# After a solve, this many Lanczos steps look for a missed pair. On a round sphere of
# 2,562 vertices (120 fits: 8 to 70 pairs, mu from 1e-3 to 1, four seeds) 6 steps found
# every missed pair; of the 60 fits of 8 to 40 pairs, 5 steps left 6 wrong and 3 or 4
# steps 12, all by pairs close to the last one.
_PROBE_STEPS = 6


def _passes_last(quotient, theta):
    """Whether a Rayleigh quotient found off the Ritz pairs ``theta`` passes the
    smallest of them beyond rounding: a proof that a leading pair was missed."""
    return quotient > theta[-1] + _allowed_residuals(theta, 1e-10)[-1]


def _complement_top(laplacian, G, t, forced, deflate, block, rng, *, coupled=0):
    """The largest Rayleigh quotient of ``M`` found on the complement of the
    orthonormal columns ``deflate`` (and of ``forced``) by ``_PROBE_STEPS``
    steps of block Lanczos (``block`` columns, at least 4) from a random
    block: a lower bound of the largest eigenvalue of ``M`` there, and near it
    where that eigenvalue stands apart; 0 if the complement is empty.

    ``coupled`` trailing columns of ``deflate`` are where ``M`` maps the
    complement into its span, up to rounding (the last block of a Krylov
    basis of ``M``): removed first, they leave one pass over the rest.
    """
    n_vertices = deflate.shape[0]
    n_forced = 0 if forced is None else forced.shape[1]
    room = n_vertices - n_forced - deflate.shape[1]
    block = min(max(block, LANCZOS_BLOCK), room)
    if block <= 0:
        return 0.0
    operator = _BlockOperator(laplacian, G, t, forced, block)
    scratch = operator.scratch
    steps = max(1, min(_PROBE_STEPS, room // block))
    V = np.zeros((n_vertices, steps * block), order="F")
    T = np.zeros((steps * block, steps * block))
    with one_blas_pool("numpy"):
        Q = project_out(deflate, project_out(forced, rng.standard_normal((n_vertices, block))))
        V[:, :block] = np.linalg.qr(Q)[0]
        start, stop, previous = 0, block, 0
        scale = np.finfo(float).tiny
        while True:
            W = operator(V[:, start:stop])
            # The last block's remainder is not used, and its coefficients on V, which
            # is orthogonal to deflate, are the same without the projection.
            if stop < V.shape[1]:
                _orthogonalize(W, deflate, deflate.shape[1] - coupled, deflate.shape[1],
                               scratch)
            coefficients = _orthogonalize(W, V, previous, stop, scratch)
            T[:stop, start:stop] = coefficients
            scale = max(scale, np.abs(coefficients).max())
            if stop == V.shape[1]:
                break
            R = _cholesky_qr(W, V[:, stop:stop + block], scratch)
            if _qr_failed(R, scale):
                break  # the complement is exhausted
            T[stop:stop + block, start:stop] = R
            previous, start, stop = start, stop, stop + block
    T = T[:stop, :stop]
    return float(np.linalg.eigvalsh(0.5 * (T + T.T))[-1])


class _BlockOperator:
    """``Pi (t L^+ + G G^T) Q`` for blocks ``Q`` in ``range(Pi)``, into buffers reused
    from block to block: a new array per intermediate costs its page faults, together
    about a third of the sparse solve.

    The result (``out``) and ``scratch`` are column-major, like the basis: numpy's
    loops over a row-major block of 4 columns run 4 entries at a time (a rank-one
    update of one took 145 us at 10k vertices, against 13 us column-major). Only
    the sparse solve takes and gives row-major blocks, reached through transposed
    views.
    """

    def __init__(self, laplacian, G, t, forced, block):
        n_vertices = laplacian.n_vertices
        self.laplacian, self.G, self.t, self.forced = laplacian, G, t, forced
        shape = (n_vertices, block)
        # The solve's row-major buffers, and the column-major result and scratch.
        self.rhs, self.solved = (np.empty(shape), np.empty(shape)) if t > 0 else (None, None)
        self.out = np.empty(shape, order="F")
        self.scratch = np.empty(shape, order="F")
        # Where the forced span holds the constants (kept constants, lambda_1), the
        # projection at the end takes them out of the solve's result: L^+'s own copy and
        # projection of it can go. Its projection of the right-hand side stays, as the
        # pinned solve needs right-hand sides that sum to zero: a block off the constants
        # by rounding alone is off them by more once divided by a small R (3e-13 on a
        # 642-vertex sphere).
        null = laplacian._null_basis()
        self.in_range = t > 0 and forced is not None and null.shape[1] > 0 and (
            np.linalg.norm(project_out(forced, null)) <= 1e-10)
        if self.in_range:
            self.null = null
            self.sqrt_mass = np.sqrt(laplacian.mass)[None, :]  # a row, for transposed views
            self.scaled_sqrt_mass = t * self.sqrt_mass
        elif t > 0:
            self.row_scratch = np.empty(shape)

    def __call__(self, Q):
        out, scratch = self.out, self.scratch
        if self.in_range:
            rhs, solved = self.rhs, self.solved
            np.copyto(scratch, Q)
            remove_span(self.null, scratch, out)
            np.multiply(scratch.T, self.sqrt_mass, out=rhs.T)  # (Q - N N^T Q) sqrt(mass)
            self.laplacian._factor().solve_into(rhs, solved)
            np.multiply(solved.T, self.scaled_sqrt_mass, out=out.T)
        elif self.t > 0:
            solved = self.solved
            apply_pinv_into(self.laplacian, Q, solved, self.rhs, self.row_scratch)
            np.multiply(solved.T, self.t, out=out.T)
        else:
            out.fill(0.0)
        if self.G is not None:
            np.matmul(self.G, inner(self.G, Q), out=scratch)
            out += scratch
        if self.forced is not None:
            remove_span(self.forced, out, scratch)
        return out


def _orthogonalize(W, B, previous, stop, scratch):
    """Remove from ``W``, in place, the span of ``B[:, :stop]``: first its last two
    blocks (``B[:, previous:stop]``, where the Lanczos recurrence puts nearly all of
    it), then the whole basis, twice if once removed much. Returns the coefficients."""
    coefficients = np.zeros((stop, W.shape[1]))
    if previous < stop:
        coefficients[previous:stop] = remove_span(B[:, previous:stop], W, scratch)
    for _ in range(2):
        before = np.linalg.norm(W)
        coefficients += remove_span(B[:, :stop], W, scratch)
        if np.linalg.norm(W) > 0.5 * before:
            break
    return coefficients


# Cholesky QR makes one pass only on a block whose Gram matrix, scaled to a unit
# diagonal, is within this (Frobenius norm) of the identity.
_NEAR_ORTHOGONAL = 0.1


def _cholesky_qr(W, out, scratch, *, passes=2, gram=None):
    """``R`` of ``W = Q R`` by Cholesky QR, twice (one product per pass, where
    Householder QR of a tall block works column by column), ``Q`` into ``out``;
    None if ``W`` is too ill-conditioned for it. ``passes=1`` makes one pass;
    ``gram`` is ``W^T W`` where the caller has it.

    The second pass is skipped where the block is already near orthogonal up
    to the scale of its columns (its Gram matrix scaled to a unit diagonal
    within ``_NEAR_ORTHOGONAL`` of the identity): Cholesky QR loses
    orthogonality in proportion to the condition number of that scaled Gram
    matrix, below 1.25 there, so that one pass leaves ``Q`` orthonormal to
    rounding, as the second pass does for the near-orthonormal result of the
    first.
    """
    R = np.eye(W.shape[1])
    Q = W
    for remaining in range(passes, 0, -1):
        gram = Q.T @ Q if gram is None else gram
        try:
            upper = np.linalg.cholesky(gram).T
        except np.linalg.LinAlgError:
            return None
        diagonal = np.abs(np.diag(upper))
        if diagonal.min() <= 1e-6 * diagonal.max():
            return None
        last = remaining == 1 or _near_orthogonal(gram)
        target = out if last and out is not Q else scratch
        np.matmul(Q, np.linalg.inv(upper), out=target)
        R = upper @ R
        if last:
            if target is not out:  # W is out: through scratch
                np.copyto(out, target)
            return R
        Q, gram = target, None


def _near_orthogonal(gram):
    """Whether the Gram matrix ``gram``, scaled to a unit diagonal, is within
    ``_NEAR_ORTHOGONAL`` of the identity."""
    scale = 1.0 / np.sqrt(np.diag(gram))
    deviation = scale[:, None] * gram * scale[None, :]
    deviation[np.diag_indices_from(deviation)] -= 1.0
    return np.linalg.norm(deviation) <= _NEAR_ORTHOGONAL


def _qr_failed(R, scale):
    """Whether a block's Cholesky QR failed (None) or left a column below
    ``_DROP_RTOL * scale``, the largest coefficient so far: the block has lost rank."""
    return R is None or np.abs(np.diag(R)).min() <= _DROP_RTOL * scale


def _allowed_residuals(theta, tol):
    """What the residual bound of each Ritz pair may be: ``tol * |theta| + 1e-13 *
    |theta_max|`` (the Lanczos and Krylov solvers' acceptance rule)."""
    top = max(abs(theta[0]), np.finfo(float).tiny)
    return tol * np.abs(theta) + 1e-13 * top


# Columns of a new block whose pivoted-QR diagonal falls below this fraction of the
# block's largest column are dropped; what is dropped enters the residual bound.
_DROP_RTOL = 1e-10


def leading_eigh(H, k):
    """The ``k`` largest eigenpairs of the symmetric ``H`` (its lower half read).

    What ``scipy.linalg.eigh(H, subset_by_index=[m - k, m - 1])`` returns, in
    descending order. Where ``k`` is at least a tenth of ``m`` it is found in
    LAPACK's steps, with every eigenvalue of the tridiagonal form from
    ``dsterf`` in place of the bisection (``dstebz``) that ``dsyevr`` runs for
    a subset, and the same inverse iteration (``dstein``) for the vectors:
    the leading 100 pairs of a 588 x 588 matrix in 25 ms against 31 ms on
    one thread (``python benchmarks/dense_eigen.py``).

    Parameters
    ----------
    H : ndarray of shape (m, m)
        Symmetric and finite.
    k : int
        How many pairs, ``1 <= k <= m``.

    Returns
    -------
    values : ndarray of shape (k,), descending
    vectors : ndarray of shape (m, k), orthonormal columns
    """
    m = H.shape[0]
    if 10 * k < m or m < 2:
        # Bisection for a few values costs less than all of them
        # (python benchmarks/dense_eigen.py).
        return _bisection_eigh(H, k)
    return _tridiagonal_eigh(H, k)


def _tridiagonal_eigh(H, k):
    """:func:`leading_eigh` from every eigenvalue of the tridiagonal form."""
    m = H.shape[0]
    # In units where H's largest entry is near 1 (a power of two: exact), as dsyevr
    # scales: the split test's squares and dstein's iterations then neither overflow
    # nor underflow (at 1e145, dstein returned NaN vectors and no error).
    scale = power_of_two(float(np.max(np.abs(H), initial=0.0)))
    scaled = np.ldexp(H, scale)
    work, info = lapack.dsytrd_lwork(m, lower=1)
    reduced, d, e, tau, info = lapack.dsytrd(scaled, lower=1, lwork=int(work))
    # The tridiagonal splits where dstebz would split it; dstein solves each part.
    eps = np.finfo(float).eps
    splits = np.flatnonzero(e**2 <= np.abs(d[:-1] * d[1:]) * eps**2 + np.finfo(float).tiny)
    ends = np.append(splits + 1, m)
    values, parts = [], []
    for part, (start, stop) in enumerate(zip(np.append(0, ends[:-1]), ends), start=1):
        if stop - start == 1:
            values.append(d[start:stop])
        else:
            part_values, info = lapack.dsterf(d[start:stop], e[start:stop - 1])
            if info:
                return _bisection_eigh(H, k)
            values.append(part_values)
        parts.append(np.full(stop - start, part, dtype=np.int32))
    values, parts = np.concatenate(values), np.concatenate(parts)
    wanted = np.argsort(values, kind="stable")[m - k:]
    wanted = wanted[np.lexsort((values[wanted], parts[wanted]))]  # by part, ascending
    split_ends = np.zeros(m, dtype=np.int32)
    split_ends[:len(ends)] = ends
    iblock = np.zeros(m, dtype=np.int32)
    iblock[:k] = parts[wanted]
    vectors, info = lapack.dstein(d, e, values[wanted], iblock, split_ends)
    if info or not np.all(np.isfinite(vectors)):
        return _bisection_eigh(H, k)
    # Back to H's frame: H = Q T Q^T with Q the product of dsytrd's reflectors,
    # stored as a QR's below the subdiagonal (what dormtr does for the lower half).
    vectors = vectors[:, :k]
    vectors[1:], _, info = lapack.dormqr("L", "N", reduced[1:, :-1], tau, vectors[1:],
                                         lwork=max(1, 64 * k))
    order = np.argsort(-values[wanted], kind="stable")
    return np.ldexp(values[wanted][order], -scale), vectors[:, order]


def _bisection_eigh(H, k):
    """:func:`leading_eigh` by LAPACK's subset driver (bisection for the values)."""
    m = H.shape[0]
    values, vectors = scipy.linalg.eigh(H, subset_by_index=[m - k, m - 1], driver="evr",
                                        check_finite=False)
    return values[::-1], vectors[:, ::-1]
